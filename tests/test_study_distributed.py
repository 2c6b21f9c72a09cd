"""Study runs repeated on the distributed system: the same operator, seed and strategy, every
service its own process over Zenoh (lockstep), must give the same outcome as the in-process run.

Two operators of the study seeded 0: the first fast reactive push towards the singularity
(under the baseline, the paper's and the predictive supervisor) and the first reactive push
towards the joint-1 end (predictive). Same seeds, same outcome: crossing and end-stop contact
equal; the peak hand force, the least kappa and the largest joint angles to within what the
process boundary may change (the runs agree to ~1e-4 N in practice).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from leadthrough.experiments import analysis
from leadthrough.gains import load_gains
from leadthrough.study.distributed import outcome_from_recording, plan_files, run_distributed
from leadthrough.study.sampling import OperatorSample, draw_many
from leadthrough.study.simulate import run_one
from leadthrough.study.strategies import Strategy
from services.common.robot import load_robot

pytestmark = pytest.mark.slow


def _first(experiment: str, min_speed: float) -> OperatorSample:
    return next(
        s
        for s in draw_many(0, 200)
        if s.experiment == experiment and s.behaviour == "reactive" and s.speed >= min_speed
    )


CASES: list[tuple[str, float, Strategy]] = [
    ("singularity", 0.15, "baseline"),
    ("singularity", 0.15, "paper"),
    ("singularity", 0.15, "predictive"),
    ("joint1", 0.10, "predictive"),
]


@pytest.mark.parametrize(("experiment", "min_speed", "strategy"), CASES)
def test_study_run_agrees_with_the_distributed_system(
    tmp_path: Path, experiment: str, min_speed: float, strategy: Strategy
) -> None:
    s = _first(experiment, min_speed)
    mine = run_one(s, strategy)
    res = run_distributed(s, strategy, tmp_path, duration=mine.time + 0.2)
    g = load_gains()
    rec = analysis.load_recording(res.run.mcap)
    ends = tuple(j.range_deg[1] for j in load_robot().joints)
    theirs = outcome_from_recording(
        rec,
        s,
        strategy,
        mine.time,
        g.supervisor.kappa_bands()[0],
        g.supervisor.zone_ends_deg(),
        g.impedance.safety.kappa_min,
        (ends[0], ends[1]),
    )
    assert theirs.time == pytest.approx(mine.time, abs=2e-3)
    assert (theirs.crossed, theirs.crossed_kappa, theirs.crossed_joint, theirs.end_stop) == (
        mine.crossed,
        mine.crossed_kappa,
        mine.crossed_joint,
        mine.end_stop,
    )
    assert theirs.peak_force == pytest.approx(mine.peak_force, rel=0.01, abs=0.05)
    assert theirs.min_kappa == pytest.approx(mine.min_kappa, abs=1e-3)
    for a, b in zip(theirs.max_abs_deg, mine.max_abs_deg, strict=True):
        assert a == pytest.approx(b, abs=0.05)
    if strategy == "predictive":  # the services ran the predictive rules: the gains copy says so
        assert load_gains(tmp_path / "gains.yaml").supervisor.predictive_on
    assert not math.isnan(theirs.peak_force)


def test_repulsive_is_refused_on_the_distributed_system(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="study only"):
        plan_files(_first("singularity", 0.15), "repulsive", tmp_path)


def test_study_cli_verifies_a_sample_on_the_distributed_system(tmp_path: Path) -> None:
    import json

    from leadthrough.cli import main

    args = ["study", "--n", "2", "--out", str(tmp_path), "--strategies", "paper", "repulsive", "--verify", "1"]
    assert main(args) == 0
    check = json.loads((tmp_path / "results.json").read_text())["distributed_check"]
    assert check["runs"] == 1 and check["agree"] == 1
    assert check["cases"][0]["strategy"] == "paper"  # repulsive has no service: never picked
