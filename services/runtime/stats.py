"""A node's loop statistics: when its next LoopStats is due, and the figures of the window."""

from __future__ import annotations

import time
from typing import Any

from contracts import LoopStats

#: Wall time [s] between two LoopStats of a node.
STATS_INTERVAL = 1.0
#: Shortest window [s] a rate is computed over: the last window, closed at shutdown, may be
#: arbitrarily short.
MIN_WINDOW = 1e-3


class StatsWindow:
    """The current statistics window of a node: when it began (wall and CPU time [s]), the
    node's cycle count then, and the seq of the last LoopStats."""

    def __init__(self) -> None:
        self.wall = time.monotonic()
        self.cpu = time.process_time()
        self.cycles = 0
        self.seq = 0

    def due(self, now: float) -> bool:
        """Whether the window is over at wall time ``now`` [s, ``time.monotonic``]."""
        return now - self.wall >= STATS_INTERVAL

    def close(self, now: float, cycles: int, **fields: Any) -> LoopStats:
        """The LoopStats of the window ending at ``now`` [s], the node having counted ``cycles``
        in all (``fields``: the rest of the message); the next window begins."""
        window = max(now - self.wall, MIN_WINDOW)
        cpu = time.process_time()
        n = cycles - self.cycles
        self.seq += 1
        stats = LoopStats(
            seq=self.seq,
            window_s=window,
            rate_hz=n / window,
            cycles=n,
            cpu_percent=100.0 * (cpu - self.cpu) / window,
            **fields,
        )
        self.wall, self.cpu, self.cycles = now, cpu, cycles
        return stats
