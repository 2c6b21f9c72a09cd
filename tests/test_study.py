"""The operator study (leadthrough/study): sampling, strategies, one run, aggregation, the engines.

The runs are the real cores, the operator core and the ScaraPlant FMU in one process; the
small studies here check that the engines (one process, a process pool, a Dask cluster) give
the same outcomes for the same seed, and that the strategies differ where the physics says.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from leadthrough.cli import main
from leadthrough.gains import Gains
from leadthrough.study import results
from leadthrough.study.sampling import (
    GRIP_DAMPING_RANGE,
    GRIP_STIFFNESS_RANGE,
    LINKS,
    REACTION_RANGE,
    SPEED_RANGE,
    draw,
    draw_many,
    push_move,
    scenario,
)
from leadthrough.study.simulate import RunOutcome, free_space_force, run_one
from leadthrough.study.strategies import STRATEGIES, repulsion_for, strategy_gains
from services.common.robot import fk2, kappa2
from services.supervisor.core import Supervisor

# ---------------------------------------------------------------------- Wilson interval


def test_wilson_matches_the_closed_form() -> None:
    # Wilson (1927) for 0 of 10 and 5 of 10 at z = 1.959964 (textbook values)
    lo, hi = results.wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.27753, abs=1e-5)
    lo, hi = results.wilson(5, 10)
    assert lo == pytest.approx(0.23659, abs=1e-5) and hi == pytest.approx(0.76341, abs=1e-5)
    lo, hi = results.wilson(95, 100)
    assert lo == pytest.approx(0.88825, abs=1e-4) and hi == pytest.approx(0.97846, abs=1e-4)


def test_wilson_is_symmetric_and_contains_the_rate() -> None:
    for n in (1, 7, 50):
        for k in range(n + 1):
            lo, hi = results.wilson(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0
            lo2, hi2 = results.wilson(n - k, n)
            assert lo == pytest.approx(1 - hi2) and hi == pytest.approx(1 - lo2)
    assert results.wilson(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        results.wilson(3, 2)


# ---------------------------------------------------------------------- sampling


def test_draws_are_reproducible_and_independent_of_order() -> None:
    a = draw_many(11, 5)
    assert a == [draw(11, i) for i in range(5)]
    assert draw_many(11, 2, start=3) == a[3:]
    assert draw(11, 0) != draw(12, 0)
    with pytest.raises(ValueError):
        draw(-1, 0)


def test_draws_lie_in_the_issue_ranges_and_start_outside_every_zone(gains: Gains) -> None:
    sup = Supervisor(gains.supervisor, LINKS)
    seen = set()
    for s in draw_many(5, 300):
        seen.add((s.experiment, s.behaviour))
        assert SPEED_RANGE[0] <= s.speed <= SPEED_RANGE[1]
        assert REACTION_RANGE[0] <= s.reaction_time <= REACTION_RANGE[1]
        assert GRIP_STIFFNESS_RANGE[0] <= s.grip_stiffness <= GRIP_STIFFNESS_RANGE[1]
        assert GRIP_DAMPING_RANGE[0] <= s.grip_damping <= GRIP_DAMPING_RANGE[1]
        q = (math.radians(s.q0_deg[0]), math.radians(s.q0_deg[1]))
        out = Supervisor(gains.supervisor, LINKS).step(q)
        assert out.b_c == 0.0 and out.b_j == (0.0, 0.0), s  # no supervisor acts at the start
        sc = scenario(s)
        assert sc.behaviour == s.behaviour and sc.hand_speed == s.speed
        assert sc.reaction.force_dwell == sc.reaction.lag_dwell == s.reaction_time
    assert len(seen) == 6  # every boundary, reactive and stubborn
    del sup


def test_operators_push_no_faster_than_the_admittance_follows(gains: Gains) -> None:
    # a hand faster than the speed cap turns back on the cap's force, before any boundary
    assert SPEED_RANGE[1] == gains.impedance.max_speed, (
        "the study draws hand speeds up to the admittance's speed cap: set the top of "
        "leadthrough.study.sampling.SPEED_RANGE to impedance.max_speed"
    )
    assert results.SPEED_BINS[-1] == SPEED_RANGE[1]


def test_singularity_push_goes_out_of_reach() -> None:
    s = next(x for x in draw_many(2, 50) if x.experiment == "singularity")
    m = push_move(s)
    assert m.at is not None and math.hypot(*m.at) > sum(LINKS)
    q = (math.radians(s.q0_deg[0]), math.radians(s.q0_deg[1]))
    assert kappa2(q[1], *LINKS) > 0.12 and math.hypot(*fk2(q[0], q[1], *LINKS)) >= 0.38 - 1e-9


# ---------------------------------------------------------------------- strategies


def test_strategy_gains(gains: Gains) -> None:
    assert not strategy_gains("baseline", gains).impedance.supervisor_enabled
    assert not strategy_gains("baseline", gains).impedance.safety.enabled
    paper = strategy_gains("paper", gains)
    assert paper.impedance.supervisor_enabled and not paper.supervisor.predictive_on
    assert strategy_gains("predictive", gains).supervisor.predictive_on
    rep = strategy_gains("repulsive", gains)
    assert not rep.impedance.supervisor_enabled and rep.impedance.safety.enabled
    with pytest.raises(ValueError):
        strategy_gains("nonsense", gains)  # type: ignore[arg-type]


def test_repulsion_is_zero_in_free_space_and_pushes_out_of_the_zones(gains: Gains) -> None:
    rep = repulsion_for(gains, LINKS)
    assert rep.force((0.3, math.radians(80.0))) == (0.0, 0.0)
    # near the stretched arm (elbow 15 deg, kappa 0.054): towards the base (larger kappa)
    q = (0.0, math.radians(15.0))
    f = rep.force(q)
    x = fk2(*q, *LINKS)
    radial = (f[0] * x[0] + f[1] * x[1]) / math.hypot(*x)
    assert radial < -0.9 * math.hypot(*f) and 10.0 < math.hypot(*f) <= rep.force_max
    # deeper in: larger
    assert math.hypot(*rep.force((0.0, math.radians(12.0)))) > math.hypot(*f)
    # joint 1 at +100 deg: the force turns joint 1 back (negative joint-1 power)
    q = (math.radians(100.0), math.radians(60.0))
    f = rep.force(q)
    from services.common.robot import jac2

    j11, _, j21, _ = jac2(q[0], q[1], *LINKS)
    assert j11 * f[0] + j21 * f[1] < 0.0  # the torque J^T F on joint 1 points back to the middle
    assert rep((0.0, math.radians(80.0)), (1.5, -2.0)) == (1.5, -2.0)


# ---------------------------------------------------------------------- runs


def _fast_reactive_singularity(n: int, seed: int = 0) -> list:  # type: ignore[type-arg]
    return [
        s
        for s in draw_many(seed, 200)
        if s.experiment == "singularity" and s.behaviour == "reactive" and s.speed >= 0.15
    ][:n]


def test_fast_reactive_pushes_cross_without_supervisor_but_not_with_the_predictive_one() -> None:
    ops = _fast_reactive_singularity(3)
    assert len(ops) == 3
    for s in ops:
        base = run_one(s, "baseline")
        pred = run_one(s, "predictive")
        assert base.crossed_kappa and base.min_kappa < 0.02, (s, base)
        assert not pred.crossed and not pred.end_stop and pred.min_kappa > 0.04, (s, pred)
        assert pred.reacted  # the operator felt it and turned back


def test_a_stubborn_operator_hits_the_end_stop_without_the_safety_layer_only() -> None:
    s = next(x for x in draw_many(0, 200) if x.experiment == "joint1" and x.behaviour == "stubborn")
    assert run_one(s, "baseline").end_stop
    paper = run_one(s, "paper")
    assert not paper.end_stop and paper.max_abs_deg[0] < 110.5  # the end stop is 0.5 deg past the range


def test_free_space_cost_is_the_impedance_damping_for_every_strategy() -> None:
    f = {st: free_space_force(st) for st in ("baseline", "predictive")}
    # B_d v = 12.5 N at 0.1 m/s; a warning must not change it (<= 5 %)
    assert f["baseline"] == pytest.approx(12.5, rel=0.05)
    assert f["predictive"] == pytest.approx(f["baseline"], rel=0.05)


# ---------------------------------------------------------------------- the study, its engines


def _key(o: RunOutcome) -> tuple:  # type: ignore[type-arg]
    return (o.index, o.strategy)


def test_small_study_is_the_same_on_one_process_and_on_a_pool(tmp_path: Path) -> None:
    from leadthrough.study.runner import run_study, write_study

    a = run_study(4, seed=3, strategies=["baseline", "predictive"], extra=False)
    b = run_study(4, seed=3, strategies=["baseline", "predictive"], workers=2, extra=False)
    assert [o.to_dict() for o in a.outcomes] == [o.to_dict() for o in b.outcomes]
    assert [_key(o) for o in a.outcomes] == [(i, s) for i in range(4) for s in ("baseline", "predictive")]
    paths = write_study(a, tmp_path, 3)
    doc = json.loads((tmp_path / "results.json").read_text())
    for name in ("baseline", "predictive"):
        d = doc["strategies"][name]
        assert d["runs"] == 4
        assert 0.0 <= d["ci95"][0] <= d["crossing_rate"] <= d["ci95"][1] <= 1.0
        assert set(d) >= {"crossing_rate", "ci95", "end_stop_rate", "free_space_force_n", "by_speed", "by_behaviour"}
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)
    assert len((tmp_path / "runs.jsonl").read_text().splitlines()) == 8


def test_the_same_study_on_a_dask_cluster() -> None:
    distributed = pytest.importorskip("distributed")
    from leadthrough.study.runner import run_study, without_timing

    serial = run_study(3, seed=9, strategies=["paper", "repulsive"])  # every task set
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as lc:
        remote = run_study(3, seed=9, strategies=["paper", "repulsive"], cluster=lc.scheduler_address)
    assert remote.results["engine"] == "dask"
    assert {o.group for o in serial.outcomes} >= {"main", "approach", "heldout-seed", "heldout-shifted"}
    assert [o.to_dict() for o in remote.outcomes] == [o.to_dict() for o in serial.outcomes]
    assert remote.free_space == serial.free_space
    assert without_timing(remote.results) == without_timing(serial.results)


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "--n", "2", "--out", str(tmp_path), "--strategies", "paper", "--seed", "4"]) == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert list(doc["strategies"]) == ["paper"] and doc["seed"] == 4 and doc["operators"] == 2
    assert "paper" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["study", "--n", "0", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        main(["study", "--n", "2", "--out", str(tmp_path), "--strategies", "magic"])


def test_strategies_listed() -> None:
    assert STRATEGIES == (
        "baseline",
        "layer",
        "paper",
        "paper-nolayer",
        "predictive",
        "predictive-nolayer",
        "repulsive",
    )
