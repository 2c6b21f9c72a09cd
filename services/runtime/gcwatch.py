"""Keep the garbage collector's pauses out of a node's loop, and measure them."""

from __future__ import annotations

import gc
import time

#: s: a garbage-collector pause longer than this is said when the node closes
GC_SAY_ABOVE = 0.002


class GcWatch:
    """Keeps the garbage collector's pauses out of the loop, and measures them.

    A full (generation 2) collection walks every tracked object, and with Zenoh, pydantic,
    numpy and the contracts imported those are tens of thousands: a pause of tens of
    milliseconds, longer than the heartbeat and many servo cycles. So :meth:`settle` collects
    once when start-up is over and freezes what survived (``gc.freeze``: moved to a permanent
    generation that later collections skip); a later full collection then walks only what the
    loop made since. Call :meth:`settle` once start-up is over and before the loop's first
    cycle; allocate nothing long-lived in the loop after it.

    Each collection's pause is timed (``gc.callbacks``); LoopStats carry the window's longest
    as ``extra["gc_max_ms"]`` and the number as ``extra["gc_count"]``. A node whose
    ``gc_max_ms`` is a sizeable part of its cycle keeps objects alive across cycles: find what
    survives and drop it, rather than turn the collector off.
    """

    def __init__(self) -> None:
        self.collections = 0
        self.longest = 0.0  # s, over the node's life
        self._window_max = 0.0
        self._window_n = 0
        self._t0 = 0.0
        self._settled = False
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        pause = time.perf_counter() - self._t0
        self.collections += 1
        self._window_n += 1
        self.longest = max(self.longest, pause)
        self._window_max = max(self._window_max, pause)

    def settle(self) -> None:
        """Collect once and freeze the survivors (once per process)."""
        if not self._settled:
            self._settled = True
            gc.collect()
            gc.freeze()
            # the settling collection is not the loop's
            self._window_max, self._window_n, self.longest, self.collections = 0.0, 0, 0.0, 0

    def window(self) -> dict[str, float]:
        """The figures since the last call, for LoopStats: longest pause [ms] and count."""
        out = {"gc_max_ms": self._window_max * 1e3, "gc_count": float(self._window_n)}
        self._window_max, self._window_n = 0.0, 0
        return out

    def close(self) -> None:
        """Stop timing (idempotent)."""
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
