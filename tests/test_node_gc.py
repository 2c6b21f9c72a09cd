"""GcWatch: start-up objects frozen out of later collections, every pause timed."""

from __future__ import annotations

import gc

from services.runtime.gcwatch import GcWatch


def test_settle_freezes_startup_and_pauses_are_timed() -> None:
    w = GcWatch()
    try:
        junk = [[i] for i in range(10_000)]  # start-up objects that survive
        w.settle()
        assert gc.get_freeze_count() >= len(junk)
        assert w.window() == {"gc_max_ms": 0.0, "gc_count": 0.0}  # the settling collection is not counted
        for _ in range(3):
            a: list[object] = []
            a.append(a)  # a cycle only the collector frees
            del a
            gc.collect()
        fig = w.window()
        assert fig["gc_count"] == 3.0
        assert 0.0 < fig["gc_max_ms"] < 25.0  # the frozen start-up is not walked again
        assert w.window()["gc_count"] == 0.0  # per window
        assert w.collections == 3 and w.longest > 0.0
    finally:
        w.close()
        w.close()  # idempotent
        gc.unfreeze()
    assert w._on_gc not in gc.callbacks
