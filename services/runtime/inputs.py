"""A node's declared inputs: which topics a key pattern names, and the buffers that hold what came.

:class:`Input` keeps the recent decoded messages of a topic by ``seq``, so a node joins its
inputs to a cycle with :meth:`Input.get` instead of buffers of its own; :class:`RawInput` and
:class:`RawInbox` hold undecoded payloads (the recorder's, the pendant's). The subscriptions
that fill them are :mod:`services.runtime.inbox`'s.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable, Sequence
from typing import Generic, TypeVar

from contracts import InputStats, Message
from contracts.graph import TOPICS, Topic

M = TypeVar("M", bound=Message)

#: Bytes a :class:`RawInbox` (the recorder's) holds at most, each message counted as its payload
#: plus RAW_ITEM_BYTES: about four minutes of a 1 kHz plant with a 200 Hz chain (~1.1 MB/s).
RAW_INBOX_BYTES = 256 * 1024 * 1024
#: Bytes of Python objects a queued raw message costs besides its payload (tuple, key, bytes header).
RAW_ITEM_BYTES = 128


def matching(pattern: str) -> list[Topic]:
    """Declared topics a key pattern below the root matches (``*``: any one chunk)."""
    parts = pattern.split("/")
    out = []
    for t in TOPICS:
        tp = t.key.split("/")
        if len(tp) == len(parts) and all(p in ("*", q) or q == "{service}" for p, q in zip(parts, tp, strict=True)):
            out.append(t)
    return out


def _percentiles(xs: Sequence[float]) -> tuple[float, float, float]:
    """Median, 99th percentile and maximum of ``xs`` (zeros if it is empty)."""
    if not xs:
        return (0.0, 0.0, 0.0)
    s = sorted(xs)
    return (s[len(s) // 2], s[min(len(s) - 1, int(0.99 * len(s)))], s[-1])


class Input(Generic[M]):
    """One declared input of a node: the recent messages of a topic pattern, by ``seq``.

    ``keep`` bounds how many seqs it remembers; ``prefer(new, old)`` decides whether a second
    message for the same seq replaces the first (default: yes); ``on_put`` sees every message
    as it arrives. Messages not yet taken by :meth:`Node.next` wait in arrival order.
    """

    def __init__(
        self,
        pattern: str,
        model: type[M],
        keep: int,
        prefer: Callable[[M, M], bool] | None = None,
        on_put: Callable[[M], None] | None = None,
    ) -> None:
        self.pattern = pattern
        self.model = model
        self.keep = keep
        self.prefer = prefer
        self.on_put = on_put
        self._by_seq: dict[int, M] = {}
        self._arrival: dict[int, float] = {}  # seq -> wall time [s] it arrived (this node's clock)
        self._fresh: deque[M] = deque()
        self.newest: M | None = None
        self.received = 0
        self.skipped = 0  # arrived but passed over for a newer one (realtime catching up)
        self.stale = 0  # counted by the node's own rules (e.g. a setpoint too old to use)
        self._ages: list[float] = []

    def _put(self, msg: M, age: float, wall: float = 0.0) -> None:
        self.received += 1
        if self.on_put is not None:
            self.on_put(msg)
        self._ages.append(age)
        old = self._by_seq.get(msg.seq)
        if old is None or self.prefer is None or self.prefer(msg, old):
            self._by_seq[msg.seq] = msg
            self._arrival[msg.seq] = wall
            # the oldest cycles go first, not the first arrivals: a source that lags (in lockstep
            # nothing waits for the impedance while a replay drives) must not push out the newer
            # cycles of another, or which came first would change a deterministic run
            while len(self._by_seq) > self.keep:
                gone = min(self._by_seq)
                del self._by_seq[gone]
                self._arrival.pop(gone, None)
        if self.newest is None or msg.seq >= self.newest.seq:
            self.newest = self._by_seq.get(msg.seq, msg)
        self._fresh.append(msg)
        if len(self._fresh) > 4 * self.keep:
            self._fresh.popleft()
            self.skipped += 1

    def arrived(self, seq: int) -> float | None:
        """Wall time [s, ``time.monotonic``] the kept message of cycle ``seq`` arrived, or None."""
        return self._arrival.get(seq)

    def clear(self) -> None:
        """Forget every message (a new run began: the old run's messages mean nothing now)."""
        self._arrival.clear()
        self._by_seq.clear()
        self._fresh.clear()
        self.newest = None

    def get(self, seq: int) -> M | None:
        """The message of cycle ``seq`` (the preferred one, if several came), or None."""
        return self._by_seq.get(seq)

    def newest_due(self, t: float, admits: Callable[[M], bool] | None = None) -> M | None:
        """The newest message (by seq) whose time has come (``<= t`` [s]) and that ``admits``
        lets through: what applies now, when messages say the time they are for."""
        for s in sorted(self._by_seq, reverse=True):
            m = self._by_seq[s]
            if m.time <= t + 1e-9 and (admits is None or admits(m)):
                return m
        return None

    def seqs(self) -> list[int]:
        """The seqs remembered, in ascending order."""
        return sorted(self._by_seq)

    def items(self) -> list[tuple[int, M]]:
        """(seq, message) of every seq remembered, in ascending seq order."""
        return sorted(self._by_seq.items())

    def take(self, latest: bool) -> M | None:
        """The next message not yet taken (``latest``: the newest, passing over the rest)."""
        if not self._fresh:
            return None
        if latest and len(self._fresh) > 1:
            self.skipped += len(self._fresh) - 1
            m = self._fresh[-1]
            self._fresh.clear()
            return m
        return self._fresh.popleft()

    def window_stats(self) -> InputStats:
        """Statistics since the last call (then reset)."""
        p = _percentiles(self._ages)
        out = InputStats(
            received=len(self._ages),
            age_ms=(p[0] * 1e3, p[1] * 1e3, p[2] * 1e3),
            stale=self.stale,
            skipped=self.skipped,
        )
        self._ages = []
        self.stale = self.skipped = 0
        return out


class RawInput:
    """A raw input (the recorder's, the pendant's): (key, payload) pairs in arrival order.

    Through the node's inbox (:meth:`Node.pump` appends to ``items``, bounded like every
    input), or, declared once the node has a :class:`RawInbox` (:meth:`Node.use_raw_inbox`),
    into that one (``items`` stays empty).
    """

    def __init__(self, pattern: str) -> None:
        self.pattern = pattern
        self.items: deque[tuple[str, bytes]] = deque()
        self.received = 0
        self._counted = 0

    def window_stats(self) -> InputStats:
        """Messages received since the last call (no ages: the payloads are not decoded here)."""
        n, self._counted = self.received - self._counted, self.received
        return InputStats(received=n)


class RawInbox:
    """Raw messages of several inputs in arrival order, bounded in bytes only: the recorder's.

    Its inputs' samples skip the node's inbox: Zenoh's threads push them into a channel per
    subscription (no Python callback, so no wait for the GIL, which a collecting or preempted
    node thread holds), and the node's thread moves them here (:meth:`Node.take_raw`, a few
    microseconds each) before it takes them in batches. The bound is ``limit`` bytes (payload
    + RAW_ITEM_BYTES each), not a number of messages, so a recorder behind the run keeps
    minutes of it queued; what exceeds the bound is dropped and counted in ``overflow`` by
    input pattern (the node's: its LoopStats ``dropped`` and its closing line say it). Used by
    the node's thread only.
    """

    def __init__(self, overflow: Counter[str], limit: int = RAW_INBOX_BYTES) -> None:
        self.limit = limit
        self.overflow = overflow
        self.items: deque[tuple[RawInput, str, bytes]] = deque()
        self.held = 0  # bytes queued (payload + RAW_ITEM_BYTES each)

    def put(self, inp: RawInput, key: str, data: bytes) -> None:
        """Queue one message, or drop and count it if the bound is reached."""
        size = len(data) + RAW_ITEM_BYTES
        if self.held + size > self.limit:
            self.overflow[inp.pattern] += 1
            return
        self.held += size
        self.items.append((inp, key, data))

    def take(self, limit: int) -> list[tuple[RawInput, str, bytes]]:
        """Up to ``limit`` queued messages, oldest first (each input's ``received`` counts them)."""
        out: list[tuple[RawInput, str, bytes]] = []
        items, size = self.items, 0
        while items and len(out) < limit:
            item = items.popleft()
            item[0].received += 1
            size += len(item[2]) + RAW_ITEM_BYTES
            out.append(item)
        self.held -= size
        return out
