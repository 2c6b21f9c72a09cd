"""A node's subscriptions and the queues they fill: bounded, counted, drained by the node's thread.

A decoded input's samples come through a Zenoh callback (on Zenoh's thread) into one queue for
all of them, bounded in messages (:data:`INBOX_LIMIT`) and payload bytes (:data:`INBOX_BYTES`);
what exceeds a bound is dropped and counted by input pattern, never blocks Zenoh. A raw input
declared once the node has a :class:`~services.runtime.inputs.RawInbox` is a Zenoh channel of
:data:`RAW_CHANNEL` samples instead, which the node's thread moves into that inbox.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import Counter
from typing import Any

import zenoh

from contracts.messages import MAX_PAYLOAD_BYTES
from services.runtime.inputs import Input, RawInbox, RawInput
from services.runtime.shutdown import Running

#: Messages an inbox holds at most (about 2 s of every input at 1 kHz); more are dropped and counted.
INBOX_LIMIT = 20_000
#: Payload bytes an inbox holds at most (20 000 messages of ~400 bytes are 8 MB); more are dropped and counted.
INBOX_BYTES = 32 * 1024 * 1024
#: s between two looks at an empty :class:`RawInbox` (its messages wake nobody: no cost per message).
RAW_POLL = 0.02
#: Samples a raw input's Zenoh channel holds until the node moves them into its RawInbox: what
#: comes while the node's thread is away (a garbage collection, a preempted thread holding the
#: GIL; Zenoh's threads push into the channel without the GIL), about 20 s of the recorder's inputs.
RAW_CHANNEL = 20_000

#: One queued message: (input index, full key, payload, arrival wall time [s, ``time.monotonic``]).
Item = tuple[int, str, bytes, float]


class Inbox:
    """The subscriptions of a node's inputs (by input index) and what they delivered.

    ``root`` is the robot's key root; ``overflow`` counts, by input pattern, the messages
    dropped because a bound was reached. :attr:`raw` is the node's :class:`RawInbox`, if it
    made one. Declared and drained from the node's thread only.
    """

    def __init__(self, root: str, overflow: Counter[str]) -> None:
        self.root = root
        self.overflow = overflow
        self.raw: RawInbox | None = None
        self.subs: dict[int, zenoh.Subscriber[Any]] = {}  # by input index (a paused input has none)
        self._queue: queue.SimpleQueue[Item] = queue.SimpleQueue()
        self._raw_keys: dict[int, str | None] = {}  # input index -> its full key (None: a wildcard)
        self._held = [0]  # payload bytes queued (changed under _lock)
        self._lock = threading.Lock()

    def subscribe(self, session: zenoh.Session, index: int, inp: Input[Any] | RawInput) -> None:
        """Subscribe input number ``index``: into :attr:`raw` for a raw input once there is one,
        else into the queue."""
        if isinstance(inp, RawInput) and self.raw is not None:
            self._subscribe_raw(session, index, inp)
            return
        inbox = self._queue
        overflow = self.overflow
        pattern = inp.pattern
        key = f"{self.root}/{pattern}"
        held, lock = self._held, self._lock

        def _cb(sample: zenoh.Sample) -> None:
            # an over-long payload keeps only its first MAX_PAYLOAD_BYTES + 1 bytes: enough for
            # decode to reject, count and report it, and the inbox stays bounded in bytes
            data = sample.payload.to_bytes()[: MAX_PAYLOAD_BYTES + 1]
            with lock:  # a starved node or a flood: bounded memory, the loss is counted
                if inbox.qsize() >= INBOX_LIMIT or held[0] + len(data) > INBOX_BYTES:
                    overflow[pattern] += 1
                    return
                held[0] += len(data)
            inbox.put((index, str(sample.key_expr), data, time.monotonic()))

        self.subs[index] = session.declare_subscriber(key, _cb)

    def _subscribe_raw(self, session: zenoh.Session, index: int, inp: RawInput) -> None:
        # a key without a wildcard is the sample's key: no string made per message
        self._raw_keys[index] = None if "*" in inp.pattern else f"{self.root}/{inp.pattern}"
        key = f"{self.root}/{inp.pattern}"
        self.subs[index] = session.declare_subscriber(key, zenoh.handlers.FifoChannel(RAW_CHANNEL))

    def unsubscribe(self, index: int) -> None:
        """Undeclare input number ``index``'s subscription, if it has one."""
        sub = self.subs.pop(index, None)
        if sub is not None:
            sub.undeclare()

    def get(self, timeout: float, flag: Running) -> Item | None:
        """The next queued message, waiting up to ``timeout`` [s] in slices of at most 0.1 s
        while ``flag.running``; None if none came."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            try:
                item = self._queue.get(timeout=min(left, 0.1)) if left > 0 else self._queue.get_nowait()
                with self._lock:
                    self._held[0] -= len(item[2])
                return item
            except queue.Empty:
                if left <= 0.1 or not flag.running:
                    return None

    def empty(self) -> bool:
        """Whether the queue is empty (the raw inbox aside)."""
        return self._queue.empty()

    def depth(self) -> int:
        """Messages waiting: in the queue and in the raw inbox."""
        return self._queue.qsize() + (len(self.raw.items) if self.raw is not None else 0)

    def _pull_raw(self, box: RawInbox, inputs: list[Input[Any] | RawInput]) -> None:
        """Move every sample waiting in the raw inputs' channels into ``box``."""
        for index, fixed in self._raw_keys.items():
            sub = self.subs.get(index)  # None: paused
            if sub is None:
                continue
            inp = inputs[index]
            assert isinstance(inp, RawInput)
            while (sample := sub.try_recv()) is not None:
                # an over-long payload keeps only its first MAX_PAYLOAD_BYTES + 1 bytes: enough for
                # decode to reject, count and report it, and the inbox stays bounded in bytes
                box.put(inp, fixed or str(sample.key_expr), sample.payload.to_bytes()[: MAX_PAYLOAD_BYTES + 1])

    def take_raw(
        self, box: RawInbox, inputs: list[Input[Any] | RawInput], timeout: float, limit: int
    ) -> list[tuple[RawInput, str, bytes]]:
        """Up to ``limit`` messages of ``box``, oldest first, waiting up to ``timeout`` [s] (in
        steps of RAW_POLL) for the first; ``inputs``: the node's, by index."""
        deadline = time.monotonic() + timeout
        self._pull_raw(box, inputs)
        while not box.items:
            left = deadline - time.monotonic()
            if left <= 0:
                return []
            time.sleep(min(left, RAW_POLL))
            self._pull_raw(box, inputs)
        return box.take(limit)

    def close(self) -> None:
        """Undeclare every subscription."""
        for s in self.subs.values():
            s.undeclare()
        self.subs.clear()
