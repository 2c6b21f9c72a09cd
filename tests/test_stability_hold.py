"""The stability check's hold/resume block: closed-loop FMU runs of the link watchdog under the operator's hand.

``leadthrough check-stability`` runs the real cores against the FMU with the position side's
``GuidingLatch`` and the sensor's ``engaged`` rule (``leadthrough/stability/closed_loop.py``),
stalls the hand chain while the hand guides steadily, and grades the resume
(``deploy/requirements.yaml`` ``hold_resume``). With the shipped files every enforced row
passes. Two mutants of the rules that make the resume safe each fail it:

* the sensor's ``engaged`` ignores ``applied.holding``: the impedance does not re-anchor while
  the arm is held, its setpoint runs on with the hand, guiding cannot resume from it and the
  hold ends in a brake (the stall-outcome row);
* the latch resumes from a setpoint computed before the hold (its source-time rule dropped):
  at fine-positioning speed the setpoint a process stall held back lies within the resume
  tolerance, and guiding resumes from a sample that never saw the hold (the source row).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import pytest
import yaml

from leadthrough.gains import load_gains
from leadthrough.stability.check import HOLD, Row, hold_resume, stall_outcomes
from leadthrough.stability.cli import check_files
from leadthrough.stability.closed_loop import ClosedLoop, HoldRun, Stall
from leadthrough.stability.report import as_dict, table
from leadthrough.stability.requirements import HoldResume, Requirements, load_requirements
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy
from services.common.robot import load_robot
from services.position.core import Gate, GuidingLatch


def _rows(req: Requirements | None = None) -> tuple[dict[str, Row], list[HoldRun]]:
    """The hold/resume rows (by metric) and runs for the shipped robot, gains and deploy file."""
    loaded = load_deploy()
    robot, gains = load_robot(loaded.robot_path), load_gains(loaded.gains_path)
    rows, runs = hold_resume(robot, gains, loaded.deploy, req or load_requirements())
    return {r.metric: r for r in rows}, runs


def _failing(rows: dict[str, Row]) -> set[str]:
    return {m for m, r in rows.items() if not (r.passed or r.advisory or r.info)}


def test_shipped_files_pass_the_hold_resume_rows() -> None:
    rows, runs = _rows()
    hr = load_requirements().hold_resume
    assert hr is not None
    op = load_requirements().operator
    hands = sum(1 for k in (op.stiffness.low, (op.stiffness.low + op.stiffness.high) / 2, op.stiffness.high) if k > 0)
    assert len(runs) == len(hr.speeds) * len(hr.stalls) * len(hr.kinds) * hands
    assert _failing(rows) == set(), table_of(rows)
    assert all(r.resumed and not r.braked and not r.safety_stop and r.held_source for r in runs)
    assert rows["reference jump at resume"].value <= hr.jump_max
    # the figures are there, in SI units
    assert 0.0 < rows["hold duration"].value < load_gains().position.brake_after
    assert rows["hand force overshoot"].info and rows["servo target step at resume"].info
    speed = rows["tool speed after resume"]
    assert speed.required == hr.speed_max and speed.advisory == ("speed" in hr.advisory)
    # the runs guided at their speeds before the stall
    for r in runs:
        assert r.speed_steady == pytest.approx(r.speed, rel=0.1, abs=0.002), r


def table_of(rows: dict[str, Row]) -> str:
    return "\n".join(f"{r.metric}: {r.value:.4g} ({r.worst_case})" for r in rows.values())


def test_the_check_carries_the_rows(capsys: pytest.CaptureFixture[str]) -> None:
    report = check_files()
    assert report.passed
    hold = [r for r in report.rows if r.loop == HOLD]
    assert {r.metric for r in hold} >= {"stall outcome", "resumed from the held pose", "reference jump at resume"}
    assert len(report.hold_runs) > 0
    text = table(report)
    assert "hold and resume" in text and "hold/resume runs" in text and "FAIL" not in text
    data = as_dict(report)
    assert data["hold_resume_runs"] == len(report.hold_runs)
    assert any(r["loop"] == HOLD and r["unit"] == "m" for r in data["rows"])


def test_mutant_sensor_ignoring_the_hold_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    """Engaged = enabled and not braked, the plant's ``applied.holding`` ignored: no re-anchoring."""

    def engaged(self: ClosedLoop) -> bool:
        enable, brake, _holding = self._applied
        return enable and not brake

    monkeypatch.setattr(ClosedLoop, "engaged", engaged)
    rows, runs = _rows()
    assert "stall outcome" in _failing(rows)
    braked = [r for r in runs if r.braked]
    assert braked and all(r.kind == "link" or r.speed >= 0.2 for r in braked)
    assert rows["stall outcome"].value >= len([r for r in runs if r.kind == "link" and r.speed >= 0.05])


def test_mutant_latch_resuming_from_a_setpoint_before_the_hold_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    """The latch's rule "computed from a measurement taken during the hold" dropped."""
    guiding = GuidingLatch._guiding

    def any_source(self: GuidingLatch, t: float, q: Sequence[float], q_des: Sequence[float], sp_time: float) -> Gate:
        return guiding(self, t, q, q_des, math.inf)

    monkeypatch.setattr(GuidingLatch, "_guiding", any_source)
    rows, runs = _rows()
    assert "resumed from the held pose" in _failing(rows)
    early = [r for r in runs if r.resumed and not r.held_source]
    assert early and all(r.kind == "process" for r in early)


def test_tiers_say_which_stalls_hold_and_which_brake() -> None:
    """The expected outcome follows the deploy file's chain period, never an assumed 200 Hz."""
    tiers = load_gains().position.tiers()
    deploy = load_deploy().deploy
    for every in (5, 10):
        rates = deploy.rates.model_copy(update={"chain": deploy.rates.plant / every})
        d = deploy.model_copy(update={"rates": rates})
        t_c = d.rates.chain_period
        assert stall_outcomes(tiers.hold_after - t_c, "link", d, tiers) == {"ride"}
        for stall in (0.04, 0.06, 0.09):
            assert stall_outcomes(stall, "link", d, tiers) == {"resume"}
        assert stall_outcomes(tiers.brake_after, "link", d, tiers) == {"resume", "brake"}


def test_a_stall_past_the_lost_tier_brakes_and_a_short_one_rides_through() -> None:
    """The same runs see the lost tier: a 150 ms stall brakes, a 20 ms one never holds."""
    req = load_requirements()
    hr = HoldResume(speeds=[0.05], stalls=[0.02, 0.15], kinds=["link"], jump_max=0.001, speed_max=0.25)
    op = req.operator.model_copy(update={"stiffness_points": 2})
    rows, runs = _rows(req.model_copy(update={"hold_resume": hr, "operator": op}))
    short, long = sorted(runs, key=lambda r: r.stall)
    assert not short.braked and short.hold == 0.0 and not short.resumed
    assert long.braked and not long.resumed
    assert rows["stall outcome"].passed, rows["stall outcome"]


def test_the_watchdog_option_leaves_the_plain_loop_alone() -> None:
    """A stall needs ``watchdog``; without it the loop is the one the model validation uses."""
    robot, gains = load_robot(), load_gains()
    with ClosedLoop(robot, gains, (0.3, 1.2), record=False) as cl:
        assert not cl.watchdog and not hasattr(cl, "latch")
    with pytest.raises(ValueError, match="servo_delay"):
        ClosedLoop(robot, gains, (0.3, 1.2), watchdog=True, servo_delay=0.001)
    with ClosedLoop(robot, gains, (0.3, 1.2), record=False, watchdog=True) as cl:
        cl.tare()
        assert cl.latch.phase == "ready"  # idle setpoints while nobody holds the handle
        snap = cl.snapshot()
        cl.stall = Stall(cl.k * cl.dt, 0.05)
        for _ in range(50):
            cl.step()
        q = cl.out.q_true
        cl.restore(snap)
        assert cl.stall is None
        cl.stall = Stall(cl.k * cl.dt, 0.05)
        for _ in range(50):
            cl.step()
        assert cl.out.q_true == q  # restored bit for bit


def test_requirements_schema_refuses_nonsense(tmp_path: Path) -> None:
    r = yaml.safe_load((DEPLOY_DIR / "requirements.yaml").read_text())
    r["hold_resume"]["kinds"] = ["network"]
    (tmp_path / "req.yaml").write_text(yaml.safe_dump(r))
    with pytest.raises(Exception, match="hold_resume"):
        load_requirements(tmp_path / "req.yaml")
