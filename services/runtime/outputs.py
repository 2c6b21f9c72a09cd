"""A node's outputs: its publishers, declared once each, and how many messages each topic got."""

from __future__ import annotations

from collections import Counter

import zenoh

from contracts import Keys
from contracts.graph import TOPIC_BY_KEY, TOPICS
from services.common.config import ConfigError


class Outputs:
    """The publishers of service ``name`` on ``keys``' bus, on :attr:`session` once it is open.

    Only the topics the message graph declares ``name`` a publisher of can be published
    (:class:`ConfigError` otherwise); ``published`` counts the messages by topic key.
    """

    def __init__(self, name: str, keys: Keys, realtime: bool) -> None:
        self.name = name
        self.keys = keys
        self.realtime = realtime
        self.session: zenoh.Session | None = None
        self.published: Counter[str] = Counter()
        self._pubs: dict[str, zenoh.Publisher] = {}  # by full key
        self._by_topic: dict[str, zenoh.Publisher] = {}  # by topic key (put's lookup)

    def publisher(self, key: str) -> zenoh.Publisher:
        """A real-time-priority, express publisher for the full ``key`` (cached).

        Congestion control: BLOCK in lockstep (no message may be lost: the run is
        deterministic); DROP in realtime, so a subscriber that falls behind (the recorder,
        starved of CPU) loses messages instead of stalling the control loop.
        """
        pub = self._pubs.get(key)
        if pub is None:
            if self.session is None:
                raise RuntimeError("node is not open: use it in a `with` block")
            cc = zenoh.CongestionControl.DROP if self.realtime else zenoh.CongestionControl.BLOCK
            pub = self.session.declare_publisher(
                key, congestion_control=cc, priority=zenoh.Priority.REAL_TIME, express=True
            )
            self._pubs[key] = pub
        return pub

    def of_topic(self, topic_key: str) -> zenoh.Publisher:
        """The publisher of declared topic ``topic_key`` (this node's own stream of a per-service one)."""
        t = TOPIC_BY_KEY.get(topic_key)
        if t is None or self.name not in t.publishers:
            raise ConfigError(f"{self.name}: not a declared publisher of {topic_key!r} (contracts/graph.py)")
        pub = self._by_topic[topic_key] = self.publisher(self.keys.of(topic_key, self.name))
        return pub

    def declare_all(self) -> None:
        """Declare every publisher the node may need, now: declaring one costs milliseconds,
        which a first put in the loop (a first Event, the first LoopStats) would add to its cycle."""
        for t in TOPICS:
            if self.name in t.publishers:
                self.of_topic(t.key)

    def put(self, topic_key: str, payload: str) -> None:
        """Publish ``payload`` on declared topic ``topic_key`` and count it."""
        pub = self._by_topic.get(topic_key)
        if pub is None:
            pub = self.of_topic(topic_key)
        pub.put(payload)
        self.published[topic_key] += 1

    def close(self) -> None:
        """Undeclare every publisher."""
        for p in self._pubs.values():
            p.undeclare()
        self._pubs.clear()
        self._by_topic.clear()
