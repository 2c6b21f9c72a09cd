"""The study's strategies (ablations) and their tuning with equal effort (leadthrough/study).

Each strategy's gains say what its name says; the tuned choice of ``tuned.json`` is what the
strategies run; the tuning's objective picks the right grid point on a hand-made table.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from leadthrough.gains import Gains
from leadthrough.study import tuning
from leadthrough.study.distributed import plan_files
from leadthrough.study.sampling import LINKS, draw
from leadthrough.study.simulate import run_one
from leadthrough.study.strategies import (
    HEADLINE,
    STRATEGIES,
    TUNED_FILE,
    PredictivePoint,
    RepulsivePoint,
    Tuned,
    current_tuned,
    load_tuned,
    repulsion_for,
    strategy_gains,
    strategy_repulsion,
    tuned_as,
)
from services.common.robot import kappa2

# name: (supervisors on, predictive rules on, safety layer on, repulsive force)
EXPECTED = {
    "baseline": (False, False, False, False),
    "layer": (False, False, True, False),
    "paper": (True, False, True, False),
    "paper-nolayer": (True, False, False, False),
    "predictive": (True, True, True, False),
    "predictive-nolayer": (True, True, False, False),
    "repulsive": (False, False, True, True),
}


def test_the_seven_strategies_in_order() -> None:
    assert tuple(EXPECTED) == STRATEGIES
    assert HEADLINE == ("baseline", "paper", "predictive", "repulsive")
    assert set(HEADLINE) <= set(STRATEGIES)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_each_strategy_runs_what_its_name_says(gains: Gains, name: str) -> None:
    sup, pred, layer, rep = EXPECTED[name]
    g = strategy_gains(name, gains)  # type: ignore[arg-type]
    assert g.impedance.supervisor_enabled is sup
    assert g.supervisor.predictive_on is pred
    assert g.impedance.safety.enabled is layer
    r = strategy_repulsion(name, g, LINKS)  # type: ignore[arg-type]
    assert (r is not None) is rep
    # everything else is the shipped gains'
    assert g.impedance.damping == gains.impedance.damping and g.position == gains.position
    assert g.supervisor.singularity == gains.supervisor.singularity


def test_the_nolayer_ablations_differ_from_their_parent_in_the_layer_only(gains: Gains) -> None:
    for parent in ("paper", "predictive"):
        a = strategy_gains(parent, gains)
        b = strategy_gains(f"{parent}-nolayer", gains)  # type: ignore[arg-type]
        assert a.supervisor == b.supervisor
        assert a.impedance.model_copy(update={"safety": b.impedance.safety}) == b.impedance


def test_unknown_names_raise(gains: Gains, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown strategy"):
        strategy_gains("nonsense", gains)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown strategy"):
        strategy_repulsion("paper-layer", gains, LINKS)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown strategy"):
        plan_files(draw(0, 0), "magic", tmp_path)  # type: ignore[arg-type]
    for name in ("layer", "paper-nolayer", "predictive-nolayer", "repulsive"):
        with pytest.raises(ValueError, match="study only"):
            plan_files(draw(0, 0), name, tmp_path)


# ---------------------------------------------------------------------- the tuned points


def test_a_predictive_point_changes_the_rules_as_it_says(gains: Gains) -> None:
    shipped = gains.with_predictive(True).supervisor.predictive
    assert shipped is not None
    with tuned_as(Tuned(PredictivePoint(0.5, (0.1, 0.35)), RepulsivePoint(80.0, 1.0))):
        p = strategy_gains("predictive", gains).supervisor.predictive
        assert strategy_gains("predictive-nolayer", gains).supervisor.predictive == p
        rep = strategy_repulsion("repulsive", gains, LINKS)
    assert p is not None and p.enabled
    assert p.singularity.gain == 0.5 * shipped.singularity.gain
    assert [j.gain for j in p.joints] == [0.5 * j.gain for j in shipped.joints]
    for rb in (p.singularity, *p.joints):
        assert rb.sets["soon"].points == [0.1, 0.35] and rb.sets["later"].points == [0.1, 0.35]
    assert rep is not None and (rep.force_max, rep.exponent) == (80.0, 1.0)
    # the shipped point changes nothing
    point = tuning.shipped_point(shipped)
    assert point == PredictivePoint(1.0, (0.15, 0.5))
    with tuned_as(Tuned(point)):
        assert strategy_gains("predictive", gains) == gains.with_predictive(True)


def test_a_point_that_outgrows_the_fallback_damping_is_refused(gains: Gains) -> None:
    # the fallback damping must cover the supervisors' largest outputs: scale 2 doubles B_c's
    with tuned_as(Tuned(PredictivePoint(2.0, (0.15, 0.5)))), pytest.raises(ValueError, match="fallback"):
        strategy_gains("predictive", gains)
    with pytest.raises(ValueError, match="soon < later"):
        PredictivePoint(1.0, (0.5, 0.15)).apply(gains.supervisor.predictive)  # type: ignore[arg-type]


def test_the_repulsion_exponent_shapes_the_rise(gains: Gains) -> None:
    quad = repulsion_for(gains, LINKS, 40.0, 2.0)
    lin = repulsion_for(gains, LINKS, 40.0, 1.0)
    assert quad == repulsion_for(gains, LINKS)  # the former fixed force: 40 N, quadratic
    half = (math.radians(100.0), math.radians(60.0))  # joint 1 half-way into its 90-110 deg zone
    assert math.hypot(*lin.force(half)) == pytest.approx(20.0)
    assert math.hypot(*quad.force(half)) == pytest.approx(10.0)
    end = (math.radians(110.0), math.radians(60.0))
    assert math.hypot(*lin.force(end)) == pytest.approx(math.hypot(*quad.force(end))) == pytest.approx(40.0)


def test_a_tuned_file_loads_and_its_choice_is_applied(gains: Gains, tmp_path: Path) -> None:
    doc = {"predictive": {"gain_scale": 0.75, "soon_later_s": [0.1, 0.35]}, "repulsive": {"force_max": 120.0}}
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps(doc))
    choice = load_tuned(path)
    assert choice == Tuned(PredictivePoint(0.75, (0.1, 0.35)), RepulsivePoint(120.0, 2.0))
    with tuned_as(choice):
        p = strategy_gains("predictive", gains).supervisor.predictive
        rep = strategy_repulsion("repulsive", gains, LINKS)
    assert p is not None and p.singularity.gain == 0.75 * 2000.0
    assert rep is not None and rep.force_max == 120.0
    assert load_tuned(tmp_path / "absent.json") == Tuned()


def test_the_committed_tuning_is_what_the_strategies_run(gains: Gains) -> None:
    doc = json.loads(TUNED_FILE.read_text())
    assert doc["tuning_seed"] == tuning.TUNING_SEED != 0 and doc["population"] == "main"
    pred, rep = PredictivePoint.from_dict(doc["predictive"]), RepulsivePoint.from_dict(doc["repulsive"])
    assert pred in tuning.PREDICTIVE_GRID and rep in tuning.REPULSIVE_GRID
    rows = doc["grid"]
    assert len(rows["predictive"]) == len(rows["repulsive"]) == len(tuning.PREDICTIVE_GRID)
    assert {r["runs"] for r in rows["predictive"]} == {r["runs"] for r in rows["repulsive"]} == {doc["operators"]}
    for kind in ("predictive", "repulsive"):  # the file's choice is the objective's on its own table
        chosen = rows[kind][tuning.choose(rows[kind])]["point"]
        assert {k: v for k, v in doc[kind].items() if k != "shipped"} == chosen
    assert current_tuned() == Tuned(pred, rep)
    assert strategy_gains("predictive", gains).supervisor.predictive == pred.apply(
        gains.with_predictive(True).supervisor.predictive  # type: ignore[arg-type]
    )
    r = strategy_repulsion("repulsive", gains, LINKS)
    assert r is not None and (r.force_max, r.exponent) == (rep.force_max, rep.exponent)
    assert doc["predictive"]["shipped"] is (pred == tuning.shipped_point(gains.supervisor.predictive))  # type: ignore[arg-type]


def test_both_grids_have_the_same_effort_and_hold_the_former_points(gains: Gains) -> None:
    assert len(tuning.PREDICTIVE_GRID) == len(tuning.REPULSIVE_GRID)
    assert len(set(tuning.PREDICTIVE_GRID)) == len(tuning.PREDICTIVE_GRID)
    assert len(set(tuning.REPULSIVE_GRID)) == len(tuning.REPULSIVE_GRID)
    assert gains.supervisor.predictive is not None
    shipped = tuning.shipped_point(gains.supervisor.predictive)
    assert shipped is not None and shipped in tuning.PREDICTIVE_GRID
    assert RepulsivePoint(40.0, 2.0) in tuning.REPULSIVE_GRID


# ---------------------------------------------------------------------- the objective


def _row(held: float, score: float) -> dict[str, float]:
    return {"held": held, "score": score}


def test_the_objective_gives_up_least_among_the_points_that_hold() -> None:
    rows = [_row(1.0, 0.34), _row(0.99, 0.31), _row(0.97, 0.20), _row(0.98, 0.33), _row(1.0, 0.31)]
    assert tuning.choose(rows) == 1  # 0.97 gives up less but does not hold; 0.31 tie: the earlier
    assert tuning.choose(rows, held_min=1.0) == 4
    assert tuning.choose(rows, held_min=0.95) == 2
    # none holds: the one that held most, then the smaller score
    assert tuning.choose([_row(0.9, 0.1), _row(0.95, 0.3), _row(0.95, 0.2)]) == 2
    with pytest.raises(ValueError):
        tuning.choose([])


def test_the_score_is_the_share_of_the_zone_given_up(gains: Gains) -> None:
    depths = tuning.zone_depths(gains)
    assert depths["joint1"] == 20.0 and depths["joint2"] == 25.0  # 90-110 deg, 105-130 deg
    # the singularity zone starts at kappa 0.12: the tool ~24 mm short of full reach
    assert 20.0 < depths["singularity"] < 26.0
    assert tuning.score(dict(depths), depths) == pytest.approx(1.0)
    assert tuning.score({"singularity": 0.0, "joint1": 10.0}, depths) == pytest.approx(0.25)
    q2 = math.radians(20.0)
    l1, l2 = LINKS
    closed = 1000.0 * (l1 + l2 - math.sqrt(l1 * l1 + l2 * l2 + 2 * l1 * l2 * math.cos(q2)))
    assert tuning.reach_mm_at_kappa(kappa2(q2, l1, l2)) == pytest.approx(closed, abs=1e-6)


def test_the_margin_of_a_run_is_its_closest_approach(gains: Gains) -> None:
    for experiment in ("singularity", "joint1"):
        s = next(x for x in (draw(tuning.TUNING_SEED, i) for i in range(40)) if x.experiment == experiment)
        o = run_one(s, "paper", gains=gains)
        m = tuning.margin(o)
        if experiment == "singularity":
            assert m == pytest.approx(tuning.reach_mm_at_kappa(o.min_kappa), abs=0.5)
        else:
            assert m == o.to_end_deg[0]
        assert 0.0 <= m < 60.0
