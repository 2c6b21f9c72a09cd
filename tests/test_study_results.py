"""The study's statistics and its results document, on hand-made runs (no simulation).

stats: exact McNemar against the binomial sum, the paired bootstrap's coverage and
reproducibility, the ridge logistic fit against a general-purpose minimiser and on separated
sets, the quantiles. results.summarise: the old and the new keys, the pairing check, McNemar on
a known discordance, the nuisance of a strategy identical to the baseline, determinism.
report.write_report: renders the tables and says whether the claims are met.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.optimize import minimize

from leadthrough.study import figures, report, results, stats
from leadthrough.study.simulate import RunOutcome

# ---------------------------------------------------------------------- stats


def _binomial_two_sided(b: int, c: int) -> float:
    n, k = b + c, min(b, c)
    return min(1.0, 2.0 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n)


def test_mcnemar_is_the_exact_binomial_sum() -> None:
    for b, c in [(10, 0), (0, 10), (58, 0), (17, 7), (7, 17), (3, 4), (1, 0), (25, 25)]:
        assert stats.mcnemar(b, c) == pytest.approx(_binomial_two_sided(b, c), rel=1e-9)
    assert stats.mcnemar(10, 0) == pytest.approx(2 / 1024)
    assert stats.mcnemar(0, 0) == 1.0
    assert stats.mcnemar(5, 5) == 1.0
    with pytest.raises(ValueError):
        stats.mcnemar(-1, 3)


def test_paired_bootstrap_covers_the_shift_and_is_reproducible() -> None:
    rng = np.random.default_rng(7)
    b = rng.normal(10.0, 3.0, 200)
    a = b + 1.5 + rng.normal(0.0, 0.5, 200)  # paired: the difference's median is 1.5
    lo, hi = stats.paired_bootstrap_ci(a, b, seed=3)
    assert lo < 1.5 < hi and hi - lo < 0.3
    assert stats.paired_bootstrap_ci(a, b, seed=3) == (lo, hi)
    assert stats.paired_bootstrap_ci(a, b, seed=4) != (lo, hi)
    # the pairing matters: the same samples unpaired (b shuffled) give a far wider interval
    lo_u, hi_u = stats.paired_bootstrap_ci(a, rng.permutation(b), seed=3)
    assert hi_u - lo_u > 3 * (hi - lo)
    with pytest.raises(ValueError):
        stats.paired_bootstrap_ci([], [])


def test_paired_bootstrap_interval_covers_about_95_percent() -> None:
    rng = np.random.default_rng(11)
    hits = 0
    reps = 300
    for i in range(reps):
        d = rng.normal(0.8, 1.0, 60)
        lo, hi = stats.paired_bootstrap_ci(d, np.zeros(60), n_boot=400, seed=i, stat=np.mean)
        hits += lo <= 0.8 <= hi
    assert 0.89 <= hits / reps <= 0.98


def _nll(beta: np.ndarray[Any, Any], x: np.ndarray[Any, Any], y: np.ndarray[Any, Any]) -> float:
    eta = beta[0] + beta[1] * x
    return float(np.sum(np.logaddexp(0.0, eta) - y * eta) + 0.5 * stats.RIDGE * beta @ beta)


def test_logistic_fit_is_the_minimum_of_the_penalised_likelihood() -> None:
    rng = np.random.default_rng(5)
    x = rng.uniform(0.02, 0.22, 400)
    y = (rng.random(400) < 1 / (1 + np.exp(-(-4.0 + 30.0 * x)))).astype(float)
    fit = stats.logistic_fit(x, y)
    ref = minimize(_nll, np.zeros(2), args=(x, y), method="BFGS", options={"gtol": 1e-9})
    assert fit.intercept == pytest.approx(ref.x[0], rel=1e-4)
    assert fit.slope == pytest.approx(ref.x[1], rel=1e-4)
    assert not fit.separated
    assert -6.0 < fit.intercept < -2.5 and 18.0 < fit.slope < 45.0  # near the true -4, 30


def test_logistic_fit_stays_finite_and_flags_separated_sets() -> None:
    x = np.linspace(0.02, 0.22, 50)
    for y in (np.zeros(50), np.ones(50), (x > 0.12).astype(float), (x < 0.1).astype(float)):
        fit = stats.logistic_fit(x, y)
        assert fit.separated and math.isfinite(fit.intercept) and math.isfinite(fit.slope)
        beta = np.array([fit.intercept, fit.slope])
        p = 1 / (1 + np.exp(-(fit.intercept + fit.slope * x)))
        assert np.all((p > 0.5) == (y > 0.5))  # the ridge fit still says which side crosses
        grad = np.array([np.sum(p - y), np.sum((p - y) * x)]) + stats.RIDGE * beta
        assert np.all(np.abs(grad) < 1e-9)  # at the penalised likelihood's minimum
        if y.min() == y.max():
            assert np.all(np.abs(p - y) < 1e-3)
    overlap = (x > 0.12).astype(float)
    overlap[[5, 45]] = 1.0 - overlap[[5, 45]]
    assert not stats.logistic_fit(x, overlap).separated
    with pytest.raises(ValueError):
        stats.logistic_fit(x, np.full(50, 0.5))


def test_quantiles() -> None:
    q = stats.quantiles(np.arange(101.0))
    assert q == {"median": 50.0, "p5": 5.0, "p95": 95.0}
    assert stats.quantiles([2.0]) == {"median": 2.0, "p5": 2.0, "p95": 2.0}
    with pytest.raises(ValueError):
        stats.quantiles([])


# ---------------------------------------------------------------------- hand-made runs

EXPERIMENTS = ("singularity", "joint1", "joint2")


def _run(index: int, strategy: str, group: str = "main", **kw: Any) -> RunOutcome:
    """A run of operator ``index``: every 5th operator stubborn, speeds 0.02-0.22 m/s."""
    speed = 0.02 + 0.2 * ((index * 37) % 100) / 100
    crossed = kw.pop("crossed", False)
    d: dict[str, Any] = {
        "index": index,
        "strategy": strategy,
        "experiment": EXPERIMENTS[index % 3],
        "behaviour": "stubborn" if index % 5 == 4 else "reactive",
        "speed": speed,
        "crossed": crossed,
        "crossed_kappa": crossed and index % 3 == 0,
        "crossed_joint": crossed and index % 3 != 0,
        "end_stop": False,
        "peak_force": 20.0 + 100 * speed,
        "min_kappa": 0.05,
        "max_abs_deg": (80.0, 100.0),
        "reacted": index % 5 != 4,
        "time": 3.0,
        "to_end_deg": (10.0 + index % 7, 5.0 + index % 4),
        "group": group,
        "reach_mm": 5.0 + index % 11,
        "work_j": 2.0 + 0.1 * index,
        "quasi_static_force": 15.0 + 50 * speed,
        "task_time": 1.5 + speed,
        "guiding_time": 2.0,
        "over_reduced_time": 0.1,
    }
    d.update(kw)
    return RunOutcome(**d)


def _study(n: int = 30) -> list[RunOutcome]:
    """Main: baseline crosses on the fast half, paper on the fastest quarter and once slow, predictive never, layer
    as baseline; approach: predictive costs 20 % more work and warns; held-out and sensitivity sets."""
    runs = []
    for i in range(n):
        fast = _run(i, "x").speed
        runs.append(_run(i, "baseline", crossed=fast > 0.12))
        runs.append(_run(i, "layer", crossed=fast > 0.12))
        runs.append(_run(i, "paper", crossed=fast > 0.17 or i == 1, reach_mm=3.0 + i % 11))
        runs.append(_run(i, "predictive", work_j=2.5 + 0.1 * i))
    for i in range(n // 3):
        runs.append(_run(i, "baseline", "approach", work_j=1.0 + 0.01 * i))
        runs.append(_run(i, "layer", "approach", work_j=1.0 + 0.01 * i))
        runs.append(_run(i, "predictive", "approach", work_j=1.2 + 0.012 * i, warned=i % 2 == 0))
    for g in ("heldout-seed", "heldout-shifted"):
        for i in range(n // 3):
            runs.append(_run(i, "baseline", g, crossed=i % 2 == 0))
            runs.append(_run(i, "predictive", g))
    for f in ("0.5", "1.5"):
        for i in range(4):
            runs.append(_run(i, "baseline", f"sensitivity:force_factor:{f}", crossed=f == "1.5"))
            runs.append(_run(i, "predictive", f"sensitivity:force_factor:{f}"))
    return runs


META = {
    "seed": 0,
    "operators": 30,
    "design": {"groups": [{"name": "main", "seed": 0}, {"name": "heldout-seed", "seed": 1}]},
}
TUNING = {"tuning_seed": 101, "population": "main", "predictive": {"gain": 1.0}}


def _doc(runs: list[RunOutcome] | None = None) -> dict[str, Any]:
    return results.summarise(
        runs if runs is not None else _study(), {"baseline": 12.5, "predictive": 12.5}, META, TUNING
    )


def test_summarise_keeps_the_old_keys_and_adds_the_new() -> None:
    doc = _doc()
    assert list(doc["strategies"]) == ["baseline", "layer", "paper", "predictive"]  # main group only
    old = {"runs", "crossings", "crossing_rate", "ci95", "end_stop_rate", "end_stops", "below_kappa_min"}
    old |= {"by_behaviour", "by_experiment", "by_speed", "by_speed_reactive", "peak_force_n", "min_kappa"}
    new = {"outcomes", "work_j", "nuisance", "standards"}
    for d in doc["strategies"].values():
        assert set(d) >= old | new and d["runs"] == 30
        assert set(d["outcomes"]) >= {"reach_mm", "to_end_deg_joint1", "work_j", "quasi_static_force", "task_time"}
        assert d["outcomes"]["reduced_speed_share"] == pytest.approx(0.05)
    assert doc["strategies"]["predictive"]["free_space_force_n"] == 12.5
    assert set(doc) >= {"paired", "logistic", "heldout", "sensitivity", "tuning", "seeds", "seed", "design"}
    assert doc["tuning"] == TUNING
    assert doc["seeds"] == {"study": 0, "by_group": {"main": 0, "heldout-seed": 1}, "all": [0, 1], "tuning": 101}
    assert list(doc["heldout"]["sets"]) == ["main", "heldout-seed", "heldout-shifted"]
    assert doc["heldout"]["tuning_seed"] == 101
    shifted = doc["heldout"]["sets"]["heldout-shifted"]
    assert shifted["predictive"]["reactive_held_rate"] == 1.0 and shifted["baseline"]["reactive_crossings"] > 0
    sens = doc["sensitivity"]["force_factor"]
    assert list(sens) == ["0.5", "1", "1.5"]  # factor 1: the main group's same operators
    assert sens["1"]["baseline"]["reactive_runs"] == 4 and sens["1.5"]["baseline"]["reactive_crossing_rate"] == 1.0
    assert doc["logistic"]["predictive"]["separated"] and not doc["logistic"]["paper"]["separated"]
    assert doc["logistic"]["baseline"]["slope_per_mps"] > 0
    json.dumps(doc, allow_nan=False)  # strict JSON: no inf or NaN


def test_summarise_is_deterministic_and_rounds_to_six_digits() -> None:
    a = json.dumps(_doc(), sort_keys=False)
    assert a == json.dumps(_doc(), sort_keys=False)
    assert results.rounded({"x": 1 / 3, "y": (math.inf, 2), "z": True}) == {"x": 0.333333, "y": [None, 2], "z": True}
    assert results.rounded(123456789.0) == 123457000.0


def test_summarise_raises_when_a_group_is_not_paired() -> None:
    runs = _study()
    broken = [r for r in runs if not (r.group == "approach" and r.strategy == "layer" and r.index == 3)]
    with pytest.raises(ValueError, match="approach"):
        _doc(broken)
    moved = [
        _run(r.index + 100, r.strategy, r.group) if r.group == "heldout-seed" and r.strategy == "predictive" else r
        for r in runs
    ]
    with pytest.raises(ValueError, match="heldout-seed"):
        _doc(moved)
    with pytest.raises(ValueError, match="more than once"):
        _doc([*runs, _run(0, "paper")])


def test_mcnemar_of_a_ten_to_nothing_discordance() -> None:
    runs = [_run(i, "paper", crossed=i < 10) for i in range(20)] + [_run(i, "predictive") for i in range(20)]
    d = _doc(runs)["paired"]["paper|predictive"]
    assert d["discordant"] == [10, 0] and d["n"] == 20
    assert d["mcnemar_p"] == pytest.approx(0.001953, abs=1e-6)
    assert d["reactive"]["discordant"][1] == 0 and d["reactive"]["discordant"][0] == sum(
        i < 10 and i % 5 != 4 for i in range(20)
    )


def test_paired_differences_of_the_continuous_outcomes() -> None:
    p = _doc()["paired"]
    names = ["baseline", "layer", "paper", "predictive"]
    assert list(p) == [f"{a}|{b}" for i, a in enumerate(names) for b in names[i + 1 :]]
    assert p["baseline|layer"]["discordant"] == [0, 0] and p["baseline|layer"]["mcnemar_p"] == 1.0
    assert p["baseline|layer"]["diff_ci95"]["work_j"] == [0.0, 0.0]
    assert p["paper|predictive"]["diff_median"]["work_j"] == pytest.approx(-0.5)  # predictive 0.5 J more each
    assert p["paper|predictive"]["diff_ci95"]["work_j"] == pytest.approx([-0.5, -0.5])
    assert p["baseline|paper"]["diff_median"]["reach_mm"] == pytest.approx(2.0)
    assert p["baseline|predictive"]["mcnemar_p"] < 0.01


def test_nuisance_of_a_strategy_identical_to_the_baseline_is_zero() -> None:
    s = _doc()["strategies"]
    same = s["layer"]["nuisance"]
    assert same["extra_work_j"] == {"median": 0.0, "p95": 0.0}
    assert same["extra_work_fraction"] == {"median": 0.0, "p95": 0.0} and same["extra_work_total_fraction"] == 0.0
    assert same["extra_peak_force_n"]["median"] == 0.0 and same["warning_rate"] == 0.0 and same["tasks"] == 10
    pred = s["predictive"]["nuisance"]
    assert pred["extra_work_fraction"]["median"] == pytest.approx(0.2, rel=0.05)  # 20 % more work
    assert pred["extra_work_total_fraction"] == pytest.approx(0.2, rel=0.05)
    assert pred["warnings"] == 5 and pred["warning_rate"] == 0.5
    assert s["paper"]["nuisance"] is None  # paper ran no approach tasks


def test_write_report_renders_the_tables_and_the_claims(tmp_path: Path) -> None:
    runs = _study()
    doc = _doc(runs)
    paths = figures.write_all(doc, runs, tmp_path)
    assert [p.name for p in paths] == list(figures.FIGURE_FILES.values())
    assert all(p.stat().st_size > 0 for p in paths)
    cmd = "leadthrough study --n 30 --seed 0 --out " + str(tmp_path)
    text = report.write_report(doc, tmp_path, cmd).read_text()
    assert cmd in text
    for heading in ("Ablations", "Paired statistics", "Nuisance", "Held-out sets", "Sensitivity", "Logistic"):
        assert f"## {heading}" in text
    assert "`paper` vs `predictive`" in text and "`heldout-shifted`" in text
    held = next(line for line in text.splitlines() if "on `heldout-shifted`" in line)
    assert ": met (" in held and "8 of 8 held" in held
    work = next(line for line in text.splitlines() if "nuisance extra work" in line)
    assert "NOT met" in work and "20.0 %" in work
    for name in figures.FIGURE_FILES.values():
        assert f"]({name})" in text
