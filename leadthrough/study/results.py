"""Aggregating study runs into ``DIR/results.json``.

``{"strategies": {NAME: {"runs": n, "crossing_rate": x, "ci95": [lo, hi], "end_stop_rate": y,
"free_space_force_n": f, ...}}, ...}``. Rates are fractions of runs; ``ci95`` is the Wilson
score interval of the crossing rate (it stays inside [0, 1] and is not degenerate at 0 or n
crossings, unlike the normal approximation). Besides the whole set, each strategy has the same
figures for the reactive and the stubborn operators (``by_behaviour``) and per boundary
(``by_experiment``), the peak hand force's median and 95th percentile, and the crossing rate
per approach-speed bin (``by_speed``, what the figure plots).

The runs come in groups (:attr:`RunOutcome.group`): ``main`` (the push operators every
strategy runs on; all the figures above are of this group), ``approach`` (near-boundary tasks:
``nuisance``), ``heldout-seed`` and ``heldout-shifted`` (``heldout``) and
``sensitivity:<param>:<factor>`` (``sensitivity``). Every strategy of one group must have run on
the same operators (the pairing check). Besides the rates, each strategy has:

* ``outcomes``: median, p5 and p95 of the continuous outcomes (closest approach to full reach
  ``reach_mm`` [mm], to each joint's range end [deg], kappa min, time in a critical zone and past
  its end [s], the operator's work [J] and impulse [N s], peak and quasi-static force [N], task
  time [s], peak tool speed [m/s]) and ``reduced_speed_share``, the share of guiding time with
  the tool faster than the ISO 10218-1 reduced speed (0.25 m/s); also per behaviour and boundary;
* ``work_j``: the median work [J]; ``standards``: the peak (transient) and quasi-static force
  (ISO/TS 15066 terms) and the reduced-speed share;
* ``nuisance``: on the near-boundary tasks, paired with the baseline per operator, what the
  strategy costs on a task that was going to stop anyway (extra work, peak force and task time)
  and how often it warned (raised resistance) there.

Top level: ``paired`` (every pair of strategies on ``main``: exact McNemar on the crossings,
paired bootstrap 95 % intervals of the median differences of ``reach_mm``, ``work_j`` and
``peak_force``), ``logistic`` (crossing against approach speed, reactive operators),
``heldout`` (the headline figures on the main set, another seed and a shifted population, side
by side), ``sensitivity`` (the reactive crossing rate with each operator-model parameter scaled;
factor 1 is the main set's same operators), ``tuning`` (as given) and ``seeds``. Headline
medians of ``reach_mm`` are of the singularity pushes (the only ones whose boundary it measures).
Computed floats are rounded to 6 significant digits (non-finite ones become null), so the same
outcomes give byte-identical JSON.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import norm

from leadthrough.study import stats
from leadthrough.study.sampling import SPEED_RANGE
from leadthrough.study.simulate import RunOutcome

#: m/s, bin edges of by_speed: the drawn approach speeds, the last bin up to their top
SPEED_BINS = (0.02, 0.05, 0.08, 0.11, 0.14, 0.17, 0.20, SPEED_RANGE[1])
FloatArray = NDArray[np.float64]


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
        out["outcomes"] = outcome_figures(runs)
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


# ---------------------------------------------------------------------- continuous outcomes

MAIN = "main"
APPROACH = "approach"
HELDOUT_GROUPS = ("heldout-seed", "heldout-shifted")
SENSITIVITY_PREFIX = "sensitivity:"
#: the continuous outcomes paired between strategies (bootstrap intervals of their differences)
PAIRED_METRICS = ("reach_mm", "work_j", "peak_force")
N_BOOT = 2000  # resamples of every paired bootstrap interval
BOOT_SEED = 0  # the bootstrap's rng seed (fixed: the same runs give the same intervals)
SIGNIFICANT = 6  # significant digits of every computed float in results.json


def _metric(r: RunOutcome, name: str) -> float:
    """One continuous outcome of run ``r`` (a name of :data:`OUTCOME_METRICS`)."""
    if name == "to_end_deg_joint1":
        return float(r.to_end_deg[0])
    if name == "to_end_deg_joint2":
        return float(r.to_end_deg[1])
    return float(getattr(r, name))


#: the continuous outcomes of ``outcomes`` (units in the module docstring)
OUTCOME_METRICS = (
    "reach_mm",
    "to_end_deg_joint1",
    "to_end_deg_joint2",
    "min_kappa",
    "zone_time",
    "past_edge_time",
    "work_j",
    "impulse_ns",
    "peak_force",
    "quasi_static_force",
    "task_time",
    "peak_speed",
)


def _values(runs: Sequence[RunOutcome], name: str) -> FloatArray:
    """The finite values of outcome ``name`` over ``runs``."""
    a = np.array([_metric(r, name) for r in runs], dtype=float)
    finite: FloatArray = a[np.isfinite(a)]
    return finite


def _median(runs: Sequence[RunOutcome], name: str) -> float | None:
    v = _values(runs, name)
    return float(np.median(v)) if v.size else None


def reduced_speed_share(runs: Sequence[RunOutcome]) -> float | None:
    """Guiding time with the tool above the reduced speed over all guiding time of ``runs``."""
    guiding = sum(r.guiding_time for r in runs)
    over = sum(r.over_reduced_time for r in runs)
    return over / guiding if guiding > 0 else None


def outcome_figures(runs: Sequence[RunOutcome]) -> dict[str, Any]:
    """``{metric: {"median", "p5", "p95"} or None, ..., "reduced_speed_share": x}`` over ``runs``."""
    out: dict[str, Any] = {}
    for name in OUTCOME_METRICS:
        v = _values(runs, name)
        out[name] = stats.quantiles(v) if v.size else None
    out["reduced_speed_share"] = reduced_speed_share(runs)
    return out


def standards(runs: Sequence[RunOutcome]) -> dict[str, Any]:
    """The figures a standard names: peak (transient) and quasi-static hand force [N] (ISO/TS
    15066: median, p95, max over ``runs``) and the ISO 10218-1 reduced-speed share."""

    def spread(name: str) -> dict[str, float] | None:
        v = _values(runs, name)
        if not v.size:
            return None
        q = stats.quantiles(v)
        return {"median": q["median"], "p95": q["p95"], "max": float(v.max())}

    return {
        "peak_force_n": spread("peak_force"),
        "quasi_static_force_n": spread("quasi_static_force"),
        "reduced_speed_share": reduced_speed_share(runs),
    }


# ---------------------------------------------------------------------- groups and pairing


def group_of(r: RunOutcome) -> str:
    """The task set run ``r`` belongs to."""
    return r.group


def split_groups(runs: Iterable[RunOutcome]) -> dict[str, list[RunOutcome]]:
    """The runs per group, groups and runs in the order they come."""
    out: dict[str, list[RunOutcome]] = {}
    for r in runs:
        out.setdefault(group_of(r), []).append(r)
    return out


def by_index(runs: Sequence[RunOutcome], strategy: str) -> dict[int, RunOutcome]:
    """The runs of ``strategy`` keyed by operator index."""
    return {r.index: r for r in runs if r.strategy == strategy}


def check_paired(groups: dict[str, list[RunOutcome]]) -> None:
    """Raise ValueError unless, in every group, every strategy ran once on each of the same operators."""
    for g, runs in groups.items():
        ref: tuple[str, list[int]] | None = None
        for name in dict.fromkeys(r.strategy for r in runs):
            idx = sorted(r.index for r in runs if r.strategy == name)
            if len(set(idx)) != len(idx):
                raise ValueError(f"group {g!r}: strategy {name!r} ran some operator more than once")
            if ref is None:
                ref = (name, idx)
            elif idx != ref[1]:
                only = sorted(set(idx) ^ set(ref[1]))[:5]
                raise ValueError(
                    f"group {g!r} is not paired: {name!r} and {ref[0]!r} ran on different operators "
                    f"(e.g. index {', '.join(map(str, only))})"
                )


# ---------------------------------------------------------------------- nuisance (near-boundary tasks)


def _spread(x: FloatArray) -> dict[str, float] | None:
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95.0))} if x.size else None


def _paired_diff(a: dict[int, RunOutcome], b: dict[int, RunOutcome], name: str) -> FloatArray:
    """``a - b`` of outcome ``name`` per common operator (ascending index), finite pairs only."""
    keys = sorted(a.keys() & b.keys())
    d = np.array([_metric(a[k], name) - _metric(b[k], name) for k in keys], dtype=float)
    finite: FloatArray = d[np.isfinite(d)]
    return finite


def nuisance(approach: Sequence[RunOutcome], strategy: str) -> dict[str, Any] | None:
    """What ``strategy`` costs on the near-boundary tasks against the baseline on the same tasks:
    extra work [J] (median, p95, and as fractions of the baseline's median work), extra peak force
    [N], extra task time [s]; the share of tasks on which it warned; crossings on those tasks.
    ``extra_work_total_fraction``: the extra work summed over every task as a fraction of the
    baseline's summed work (the cost of a session of such tasks; the per-task median is often 0,
    as most tasks raise no warning). None without approach tasks of both ``strategy`` and the
    baseline."""
    mine, base = by_index(approach, strategy), by_index(approach, "baseline")
    if not mine or not base:
        return None
    runs = list(mine.values())
    extra_w = _paired_diff(mine, base, "work_j")
    base_w = _median(list(base.values()), "work_j")
    ew = _spread(extra_w)
    frac = None
    if ew is not None and base_w is not None and base_w > 0:
        frac = {"median": ew["median"] / base_w, "p95": ew["p95"] / base_w}
    warned = sum(r.warned for r in runs)
    common = sorted(mine.keys() & base.keys())
    base_work = np.array([base[k].work_j for k in common if math.isfinite(mine[k].work_j - base[k].work_j)])
    base_total = float(base_work.sum())
    return {
        "tasks": len(runs),
        "extra_work_j": ew,
        "extra_work_fraction": frac,
        "extra_work_total_fraction": float(np.sum(extra_w)) / base_total if base_total > 0 else None,
        "baseline_work_j_median": base_w,
        "extra_peak_force_n": _spread(_paired_diff(mine, base, "peak_force")),
        "extra_task_time_s": _spread(_paired_diff(mine, base, "task_time")),
        "warnings": warned,
        "warning_rate": warned / len(runs),
        "crossings": sum(r.crossed for r in runs),
    }


# ---------------------------------------------------------------------- paired statistics


def _mcnemar_of(a: dict[int, RunOutcome], b: dict[int, RunOutcome]) -> dict[str, Any]:
    """Discordant pairs [a crossed and b held, b crossed and a held] and the exact McNemar p."""
    keys = sorted(a.keys() & b.keys())
    bc = [sum(a[k].crossed and not b[k].crossed for k in keys), sum(b[k].crossed and not a[k].crossed for k in keys)]
    return {"n": len(keys), "discordant": bc, "mcnemar_p": stats.mcnemar(bc[0], bc[1])}


def paired(main: Sequence[RunOutcome], names: Sequence[str]) -> dict[str, Any]:
    """``{"A|B": ...}`` for every pair of ``names`` (A before B): McNemar on the crossings of all
    and of the reactive operators; median and bootstrap 95 % interval of the paired differences
    A - B of :data:`PAIRED_METRICS`."""
    runs = {n: by_index(main, n) for n in names}
    reactive = {n: {k: r for k, r in d.items() if r.behaviour == "reactive"} for n, d in runs.items()}
    out: dict[str, Any] = {}
    for a, b in itertools.combinations(names, 2):
        d = _mcnemar_of(runs[a], runs[b])
        d["reactive"] = _mcnemar_of(reactive[a], reactive[b])
        med: dict[str, float | None] = {}
        ci: dict[str, list[float] | None] = {}
        for m in PAIRED_METRICS:
            diff = _paired_diff(runs[a], runs[b], m)
            med[m] = float(np.median(diff)) if diff.size else None
            ci[m] = list(stats.paired_bootstrap_ci(diff, np.zeros_like(diff), N_BOOT, BOOT_SEED)) if diff.size else None
        d["diff_median"] = med
        d["diff_ci95"] = ci
        out[f"{a}|{b}"] = d
    return out


def logistic(main: Sequence[RunOutcome], names: Sequence[str]) -> dict[str, Any]:
    """Per strategy the logistic fit of crossing against approach speed [m/s], reactive operators."""
    out: dict[str, Any] = {}
    for n in names:
        sel = [r for r in main if r.strategy == n and r.behaviour == "reactive"]
        if not sel:
            continue
        fit = stats.logistic_fit([r.speed for r in sel], [float(r.crossed) for r in sel])
        out[n] = {
            "intercept": fit.intercept,
            "slope_per_mps": fit.slope,
            "n": len(sel),
            "crossings": sum(r.crossed for r in sel),
            "separated": fit.separated,
        }
    return out


# ---------------------------------------------------------------------- held-out sets, sensitivity


def headline(runs: Sequence[RunOutcome]) -> dict[str, Any]:
    """The headline figures of one strategy's ``runs``: the reactive operators' crossing rate
    (Wilson 95 %) and held share, end stops, median reach [mm] of the singularity pushes, median work [J]."""
    re_ = [r for r in runs if r.behaviour == "reactive"]
    k = sum(r.crossed for r in re_)
    lo, hi = wilson(k, len(re_))
    return {
        "runs": len(runs),
        "reactive_runs": len(re_),
        "reactive_crossings": k,
        "reactive_crossing_rate": k / len(re_) if re_ else None,
        "ci95": [lo, hi],
        "reactive_held_rate": 1.0 - k / len(re_) if re_ else None,
        "end_stops": sum(r.end_stop for r in runs),
        "reach_mm_median": _median([r for r in runs if r.experiment == "singularity"], "reach_mm"),
        "work_j_median": _median(runs, "work_j"),
    }


def heldout(groups: dict[str, list[RunOutcome]], tuning: dict[str, Any] | None) -> dict[str, Any]:
    """The headline figures of the strategies run on the held-out sets, on ``main`` and on each set."""
    present = [g for g in HELDOUT_GROUPS if g in groups]
    names = list(dict.fromkeys(r.strategy for g in present for r in groups[g]))
    sets: dict[str, Any] = {}
    for g in [MAIN, *present]:
        runs = groups.get(g, [])
        sets[g] = {n: headline([r for r in runs if r.strategy == n]) for n in names}
    return {"tuning_seed": (tuning or {}).get("tuning_seed"), "strategies": names, "sets": sets}


def _factor_key(f: float) -> str:
    return f"{f:g}"


def sensitivity(groups: dict[str, list[RunOutcome]]) -> dict[str, Any]:
    """``{param: {factor: {strategy: headline}}}`` of the ``sensitivity:<param>:<factor>`` groups;
    factor 1 is the main group's runs of the same operators (all its reactive ones when the
    sensitivity operators are not among them)."""
    parts: dict[str, dict[float, list[RunOutcome]]] = {}
    for g, runs in groups.items():
        if g.startswith(SENSITIVITY_PREFIX):
            param, factor = g[len(SENSITIVITY_PREFIX) :].rsplit(":", 1)
            parts.setdefault(param, {})[float(factor)] = runs
    main = groups.get(MAIN, [])
    out: dict[str, Any] = {}
    for param, by_f in parts.items():
        names = list(dict.fromkeys(r.strategy for runs in by_f.values() for r in runs))
        idx = {r.index for runs in by_f.values() for r in runs}
        ref = [r for r in main if r.index in idx] if idx <= {r.index for r in main} else main
        if 1.0 not in by_f and ref:
            by_f[1.0] = [r for r in ref if r.behaviour == "reactive"]
        out[param] = {
            _factor_key(f): {n: _sens_entry([r for r in by_f[f] if r.strategy == n]) for n in names}
            for f in sorted(by_f)
        }
    return out


def _sens_entry(runs: Sequence[RunOutcome]) -> dict[str, Any]:
    h = headline(runs)
    keep = ("reactive_runs", "reactive_crossings", "reactive_crossing_rate", "ci95", "reach_mm_median")
    return {k: h[k] for k in keep}


def seeds(meta: dict[str, Any] | None, tuning: dict[str, Any] | None) -> dict[str, Any]:
    """The seeds behind the document: the study's, each group's (``meta["design"]``, entries with
    a ``name`` and a ``seed``), all of them, and the tuning's."""
    meta = meta or {}
    by_group: dict[str, Any] = {}

    def walk(x: Any) -> None:
        if isinstance(x, dict):
            if "name" in x and "seed" in x:
                by_group[str(x["name"])] = x["seed"]
            for v in x.values():
                walk(v)
        elif isinstance(x, list | tuple):
            for v in x:
                walk(v)

    walk(meta.get("design"))
    every = {v for v in by_group.values() if isinstance(v, int)}
    if isinstance(meta.get("seed"), int):
        every.add(meta["seed"])
    return {
        "study": meta.get("seed"),
        "by_group": by_group,
        "all": sorted(every),
        "tuning": (tuning or {}).get("tuning_seed"),
    }


# ---------------------------------------------------------------------- the document


def rounded(x: Any, digits: int = SIGNIFICANT) -> Any:
    """``x`` with every float rounded to ``digits`` significant digits (non-finite ones None),
    through dicts, lists and tuples (tuples become lists, as in JSON)."""
    if isinstance(x, bool) or x is None or isinstance(x, int | str):
        return x
    if isinstance(x, float | np.floating):
        v = float(x)
        return float(f"{v:.{digits}g}") if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, dict):
        return {k: rounded(v, digits) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [rounded(v, digits) for v in x]
    raise TypeError(f"cannot put a {type(x).__name__} in results.json")


def _strategy(
    name: str, sel: list[RunOutcome], approach: list[RunOutcome], free_space: dict[str, float] | None
) -> dict[str, Any]:
    """One strategy's entry of ``strategies`` (``sel``: its main runs)."""
    d = rates(sel)
    base_fs = (free_space or {}).get("baseline")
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
    d["work_j"] = _median(sel, "work_j")
    d["standards"] = standards(sel)
    d["nuisance"] = nuisance(approach, name)
    return d


def summarise(
    outcomes: Iterable[RunOutcome],
    free_space: dict[str, float] | None = None,
    meta: dict[str, Any] | None = None,
    tuning: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``results.json`` document of the runs of every group (see the module docstring):
    ``free_space`` [N] per strategy (and its change against the baseline); ``meta`` (seed, n,
    design, timing) and ``tuning`` (the tuned parameters) copied in. Raises ValueError when a
    group is not paired (:func:`check_paired`)."""
    groups = split_groups(outcomes)
    check_paired(groups)
    main = groups.get(MAIN, [])
    approach = groups.get(APPROACH, [])
    names = list(dict.fromkeys(r.strategy for r in main))
    strategies = {n: _strategy(n, [r for r in main if r.strategy == n], approach, free_space) for n in names}
    computed = {
        "strategies": strategies,
        "paired": paired(main, names),
        "logistic": logistic(main, names),
        "heldout": heldout(groups, tuning),
        "sensitivity": sensitivity(groups),
        "groups": {
            g: {"runs": len(rs), "strategies": list(dict.fromkeys(r.strategy for r in rs))} for g, rs in groups.items()
        },
    }
    return {**(meta or {}), **rounded(computed), "tuning": tuning, "seeds": seeds(meta, tuning)}
