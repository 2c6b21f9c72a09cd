"""Tuning predictive and repulsive with the same effort, on operators the study never scores.

Both strategies get the same budget and the same judge: six grid points each
(:data:`PREDICTIVE_GRID`: the time-to-boundary rule bases' gain scale and their soon/later
breakpoints, the shipped point among them; :data:`REPULSIVE_GRID`: the repulsive force's
``force_max`` and the exponent of its rise, the former fixed 40 N quadratic force among them),
the same ``n`` reactive push operators of the main population (:func:`leadthrough.study.sampling.draw`)
drawn with :data:`TUNING_SEED` (the study's seeds start at 0), and the same objective
(:func:`choose`): among the points that keep at least :data:`HELD_MIN` of the reactive pushes
inside (not crossed), the one that gives up the least of the critical zones, i.e. the smallest
:func:`score`: the mean over the three boundaries of the median margin left at the closest
approach (the tool's distance to full reach [mm] for the singularity, the pushed joint's distance
to its range end [deg]) as a share of the zone's depth in the same units (the margin left at the
zone's start). ``python -m leadthrough.study.tuning --workers 2`` writes the table of every grid
point and the choice to ``tuned.json`` (:data:`leadthrough.study.strategies.TUNED_FILE`), which
:func:`~leadthrough.study.strategies.strategy_gains` and
:func:`~leadthrough.study.strategies.strategy_repulsion` apply.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from functools import lru_cache
from pathlib import Path
from typing import Any

from leadthrough.gains import Gains, load_gains
from leadthrough.study import sampling
from leadthrough.study.simulate import RunOutcome, run_one
from leadthrough.study.strategies import (
    TUNED_FILE,
    PredictivePoint,
    RepulsivePoint,
    Tuned,
    strategy_gains,
    strategy_repulsion,
    tuned_as,
)
from services.common.robot import kappa2
from services.supervisor.core import PredictiveConfig

TUNING_SEED = 101
HELD_MIN = 0.98  # the share of reactive pushes a point must keep inside
#: gain scale [-] x soon/later breakpoints [s]; the shipped point is (1.0, (0.15, 0.5))
PREDICTIVE_GRID: tuple[PredictivePoint, ...] = tuple(
    PredictivePoint(scale, bp) for bp in ((0.15, 0.5), (0.10, 0.35)) for scale in (1.0, 0.75, 0.5)
)
#: force_max [N] x exponent [-]; the former fixed force is (40 N, 2)
REPULSIVE_GRID: tuple[RepulsivePoint, ...] = tuple(
    RepulsivePoint(f, e) for e in (2.0, 1.0) for f in (40.0, 80.0, 120.0)
)
EXPERIMENT_UNITS = {"singularity": "mm", "joint1": "deg", "joint2": "deg"}


def shipped_point(p: PredictiveConfig) -> PredictivePoint | None:
    """The point the gains' own predictive rules are (gain scale 1), or None when their rule
    bases do not share one pair of soon/later breakpoints."""
    pairs = {tuple(rb.sets["soon"].points) for rb in (p.singularity, *p.joints) if "soon" in rb.sets}
    if len(pairs) != 1:
        return None
    lo, hi = next(iter(pairs))
    return PredictivePoint(1.0, (lo, hi))


def reach_mm_at_kappa(kappa: float, lengths: tuple[float, float] = sampling.LINKS) -> float:
    """The tool's distance to full reach [mm] where the dexterity is ``kappa`` [-] (elbow in (0, 90] deg)."""
    l1, l2 = lengths
    lo, hi = 0.0, math.pi / 2  # kappa2 rises on [0, 90 deg]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if kappa2(mid, l1, l2) < kappa else (lo, mid)
    q2 = 0.5 * (lo + hi)
    return 1000.0 * (l1 + l2 - math.sqrt(l1 * l1 + l2 * l2 + 2 * l1 * l2 * math.cos(q2)))


def zone_depths(gains: Gains) -> dict[str, float]:
    """Each boundary's critical-zone depth: the margin left at the zone's start, [mm] of reach for
    the singularity (at the FLC's upper band), [deg] from zone start to end for each joint."""
    sup = gains.supervisor
    depths = {"singularity": reach_mm_at_kappa(sup.kappa_bands()[1])}
    for i, rb in enumerate(sup.joints):
        pts = sorted({abs(p) for mf in rb.sets.values() for p in mf.points})
        depths[f"joint{i + 1}"] = pts[-1] - pts[-2]
    return depths


def margin(o: RunOutcome) -> float:
    """The margin a run left at its closest approach to its boundary: [mm] to full reach for the
    singularity, [deg] to the pushed joint's range end."""
    if o.experiment == "singularity":
        return o.reach_mm
    return float(o.to_end_deg[int(o.experiment[-1]) - 1])


def score(margins: dict[str, float], depths: dict[str, float]) -> float:
    """The mean over the boundaries of the median margin left as a share of the zone's depth [-]
    (smaller: less of the usable zone given up)."""
    return sum(margins[e] / depths[e] for e in margins) / len(margins)


def choose(rows: Sequence[dict[str, Any]], held_min: float = HELD_MIN) -> int:
    """The index of the chosen grid point: among the rows with ``held`` >= ``held_min`` the one of
    the smallest ``score``; with none such, the one that held most (then the smallest score).
    Ties go to the earlier row."""
    if not rows:
        raise ValueError("no grid points")
    ok = [i for i, r in enumerate(rows) if r["held"] >= held_min]
    if ok:
        return min(ok, key=lambda i: (rows[i]["score"], i))
    return min(range(len(rows)), key=lambda i: (-rows[i]["held"], rows[i]["score"], i))


def reactive_indices(seed: int, n: int) -> list[int]:
    """The first ``n`` operator indices of ``seed`` whose operator is reactive (push operators)."""
    out: list[int] = []
    i = 0
    while len(out) < n:
        if sampling.draw(seed, i).behaviour == "reactive":
            out.append(i)
        i += 1
    return out


@lru_cache(maxsize=1)
def _gains() -> Gains:
    return load_gains()


def _run(job: tuple[str, int, int, int]) -> dict[str, Any]:
    """One tuning run: (strategy, grid index, seed, operator index) -> the figures the objective needs."""
    kind, k, seed, index = job
    s = sampling.draw(seed, index)
    gains = _gains()
    if kind == "predictive":
        with tuned_as(Tuned(PREDICTIVE_GRID[k])):
            o = run_one(s, "predictive", gains=gains)
    else:
        with tuned_as(Tuned(None, REPULSIVE_GRID[k])):
            rep = strategy_repulsion("repulsive", strategy_gains("repulsive", gains), sampling.LINKS)
            o = run_one(s, "repulsive", gains=gains, repulsion=rep)
    return {
        "experiment": o.experiment,
        "crossed": o.crossed,
        "end_stop": o.end_stop,
        "margin": margin(o),
        "peak_force": o.peak_force,
    }


def table_row(point: dict[str, Any], runs: Sequence[dict[str, Any]], depths: dict[str, float]) -> dict[str, Any]:
    """One grid point's figures from its runs: crossings, the share held, end stops, the median
    margin per boundary ([mm] singularity, [deg] joints), the score and the median peak force [N]."""
    crossed = sum(r["crossed"] for r in runs)
    margins = {
        e: statistics.median(r["margin"] for r in runs if r["experiment"] == e)
        for e in EXPERIMENT_UNITS
        if any(r["experiment"] == e for r in runs)
    }
    return {
        "point": point,
        "runs": len(runs),
        "crossed": crossed,
        "held": round(1.0 - crossed / len(runs), 6),
        "end_stops": sum(r["end_stop"] for r in runs),
        "margin_median": {f"{e}_{EXPERIMENT_UNITS[e]}": round(m, 4) for e, m in margins.items()},
        "score": round(score(margins, depths), 6),
        "peak_force_median": round(statistics.median(r["peak_force"] for r in runs), 4),
    }


def _map(jobs: list[tuple[str, int, int, int]], workers: int) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    step = max(1, len(jobs) // 10)
    t0 = time.monotonic()
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            it = ex.map(_run, jobs, chunksize=max(1, len(jobs) // (workers * 32)))
            for r in it:
                out.append(r)
                if len(out) % step == 0:
                    print(f"tuning: {len(out)}/{len(jobs)} runs, {time.monotonic() - t0:.0f} s", file=sys.stderr)
    else:
        out = [_run(j) for j in jobs]
    return out


def tune(workers: int = 1, n: int = 150, seed: int = TUNING_SEED) -> dict[str, Any]:
    """Run both grids on the same ``n`` reactive operators of ``seed``; the table of every grid
    point's figures (:func:`table_row`) and each strategy's chosen point (:func:`choose`)."""
    if n < 1 or workers < 1:
        raise ValueError(f"need n >= 1 and workers >= 1, got {n}, {workers}")
    gains = load_gains()
    depths = zone_depths(gains)
    idx = reactive_indices(seed, n)
    grids: dict[str, Sequence[PredictivePoint | RepulsivePoint]] = {
        "predictive": PREDICTIVE_GRID,
        "repulsive": REPULSIVE_GRID,
    }
    jobs = [(kind, k, seed, i) for kind, grid in grids.items() for k in range(len(grid)) for i in idx]
    raw = _map(jobs, workers)
    doc: dict[str, Any] = {
        "tuning_seed": seed,
        "population": "main",
        "operators": n,
        "indices": [idx[0], idx[-1]],
        "objective": {
            "held_min": HELD_MIN,
            "score": "mean over boundaries of median margin / zone depth (reactive pushes)",
            "zone_depth": {f"{e}_{EXPERIMENT_UNITS[e]}": round(d, 4) for e, d in depths.items()},
        },
        "grid": {},
    }
    pos = 0
    for kind, grid in grids.items():
        rows = []
        for point in grid:
            rows.append(table_row(point.to_dict(), raw[pos : pos + n], depths))
            pos += n
        doc["grid"][kind] = rows
        doc[kind] = dict(rows[choose(rows)]["point"])
    assert gains.supervisor.predictive is not None
    doc["predictive"]["shipped"] = PredictivePoint.from_dict(doc["predictive"]) == shipped_point(
        gains.supervisor.predictive
    )
    return doc


def write_tuned(doc: dict[str, Any], path: Path = TUNED_FILE) -> Path:
    """Write the tuning document as JSON (sorted keys, indent 1)."""
    path.write_text(json.dumps(doc, sort_keys=True, indent=1) + "\n")
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m leadthrough.study.tuning``: tune and write ``tuned.json``."""
    ap = argparse.ArgumentParser(prog="python -m leadthrough.study.tuning", description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--n", type=int, default=150, help="reactive push operators per grid point")
    ap.add_argument("--seed", type=int, default=TUNING_SEED)
    ap.add_argument("--out", type=Path, default=TUNED_FILE)
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    doc = tune(args.workers, args.n, args.seed)
    write_tuned(doc, args.out)
    for kind in ("predictive", "repulsive"):
        for row in doc["grid"][kind]:
            print(
                f"{kind:<10} {json.dumps(row['point'])} held {row['held']:.3f} ({row['crossed']}/{row['runs']}) "
                f"score {row['score']:.3f} margins {json.dumps(row['margin_median'])}"
            )
        print(f"{kind}: chosen {json.dumps(doc[kind])}")
    print(f"wrote {args.out} in {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
