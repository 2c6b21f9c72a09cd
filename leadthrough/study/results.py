"""Aggregating study runs into ``DIR/results.json``.

``{"strategies": {NAME: {"runs": n, "crossing_rate": x, "ci95": [lo, hi], "end_stop_rate": y,
"free_space_force_n": f, ...}}, ...}``. Rates are fractions of runs; ``ci95`` is the Wilson
score interval of the crossing rate (it stays inside [0, 1] and is not degenerate at 0 or n
crossings, unlike the normal approximation). Besides the whole set, each strategy has the same
figures for the reactive and the stubborn operators (``by_behaviour``) and per boundary
(``by_experiment``), the peak hand force's median and 95th percentile, and the crossing rate
per approach-speed bin (``by_speed``, what the figure plots).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from scipy.stats import norm

from leadthrough.study.sampling import SPEED_RANGE
from leadthrough.study.simulate import RunOutcome

#: m/s, bin edges of by_speed: the drawn approach speeds, the last bin up to their top
SPEED_BINS = (0.02, 0.05, 0.08, 0.11, 0.14, 0.17, 0.20, SPEED_RANGE[1])


def wilson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for ``k`` successes in ``n`` trials ((0, 1) when n = 0)."""
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 0.0, 1.0
    z = float(norm.ppf(0.5 + confidence / 2))
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact at the ends (rounding leaves ~1e-17)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def rates(runs: Sequence[RunOutcome]) -> dict[str, Any]:
    """Crossing rate with its Wilson interval, end-stop rate and peak-force figures of ``runs``."""
    n = len(runs)
    k = sum(r.crossed for r in runs)
    lo, hi = wilson(k, n)
    peaks = np.array([r.peak_force for r in runs], dtype=float)
    out: dict[str, Any] = {
        "runs": n,
        "crossings": k,
        "crossing_rate": round(k / n, 6) if n else None,
        "ci95": [round(lo, 6), round(hi, 6)],
        "end_stop_rate": round(sum(r.end_stop for r in runs) / n, 6) if n else None,
        "end_stops": sum(r.end_stop for r in runs),
        "below_kappa_min": sum(r.below_kappa_min for r in runs),
        "below_kappa_band": sum(r.crossed_kappa for r in runs),
        "safety_stops": sum(r.safety_stops for r in runs),
        "runs_with_safety_stop": sum(r.safety_stops > 0 for r in runs),
        "unprompted_reactions": sum(r.unprompted for r in runs),
    }
    if n:
        ends = np.array([r.to_end_deg for r in runs], dtype=float)
        kap = np.array([r.min_kappa for r in runs], dtype=float)
        out["closest_to_range_end_deg"] = [round(float(ends[:, i].min()), 4) for i in range(2)]
        out["min_kappa"] = round(float(kap.min()), 6)
    if n:
        out["peak_force_n"] = {
            "median": round(float(np.median(peaks)), 3),
            "p95": round(float(np.percentile(peaks, 95)), 3),
            "max": round(float(peaks.max()), 3),
        }
    return out


def by_speed(runs: Sequence[RunOutcome], edges: Sequence[float] = SPEED_BINS) -> list[dict[str, Any]]:
    """Crossing rate per approach-speed bin ``[edges[i], edges[i+1])`` (the last bin closed)."""
    out = []
    for i, (a, b) in enumerate(itertools.pairwise(edges)):
        last = i == len(edges) - 2
        sel = [r for r in runs if a <= r.speed < b or (last and r.speed == b)]
        k = sum(r.crossed for r in sel)
        lo, hi = wilson(k, len(sel))
        out.append(
            {
                "speed": [a, b],
                "runs": len(sel),
                "crossing_rate": round(k / len(sel), 6) if sel else None,
                "ci95": [round(lo, 6), round(hi, 6)],
            }
        )
    return out


def summarise(
    outcomes: Iterable[RunOutcome], free_space: dict[str, float] | None = None, meta: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The ``results.json`` document: per strategy the figures above; ``free_space`` [N] per
    strategy (and its change against the baseline); ``meta`` (seed, n, timing) copied in."""
    runs = list(outcomes)
    names = list(dict.fromkeys(r.strategy for r in runs))
    strategies: dict[str, Any] = {}
    base_fs = (free_space or {}).get("baseline")
    for name in names:
        sel = [r for r in runs if r.strategy == name]
        d = rates(sel)
        if free_space is not None and name in free_space:
            d["free_space_force_n"] = round(free_space[name], 4)
            if base_fs:
                d["free_space_change"] = round(free_space[name] / base_fs - 1.0, 6)
        d["by_behaviour"] = {b: rates([r for r in sel if r.behaviour == b]) for b in ("reactive", "stubborn")}
        d["by_experiment"] = {
            e: rates([r for r in sel if r.experiment == e]) for e in dict.fromkeys(r.experiment for r in sel)
        }
        d["by_speed"] = by_speed(sel)
        d["by_speed_reactive"] = by_speed([r for r in sel if r.behaviour == "reactive"])
        strategies[name] = d
    return {**(meta or {}), "strategies": strategies}
