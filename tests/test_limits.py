"""The derived safety margins (services/common/limits.py, ``leadthrough check-limits``)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pytest
import yaml

from leadthrough.gains import load_gains, safety_limits
from leadthrough.stability import limits_cli
from services.common.config import DEPLOY_DIR
from services.common.limits import NoMarginError, derive_joint
from services.common.robot import load_robot


def test_the_bounds_nest_inside_each_range() -> None:
    robot, gains = load_robot(), load_gains()
    lim = safety_limits(robot, gains)
    for j, (plo, phi), (slo, shi), (mlo, mhi) in zip(
        lim.joints, lim.protected, lim.setpoint, lim.monitored, strict=True
    ):
        assert plo < mlo < slo < shi < mhi < phi
        assert slo - plo == pytest.approx(j.margin) and phi - shi == pytest.approx(j.margin)
        # the servo's own give under the largest push it holds, and a stop's travel, fit in the margin
        assert j.deflection < j.margin and j.stop_travel < j.margin
        assert 0 < j.servo_capacity < j.torque_max < j.hold_capacity
    assert lim.q2_kappa_min < lim.monitored_floor < lim.setpoint_floor
    # the floor stays below the singularity FLC's lower band: the warning comes first
    assert lim.setpoint_floor < load_robot_q2(gains.supervisor.kappa_bands()[0])


def load_robot_q2(kappa: float) -> float:
    from services.common.robot import PlanarArm

    return PlanarArm(load_robot()).q2_at_kappa(kappa)


def test_the_margin_follows_the_servo() -> None:
    """A softer servo gives way further: the derived margin grows with it (it is not a constant)."""
    robot, gains = load_robot(), load_gains()
    g = gains.position.joints[1]
    stiff = derive_joint(robot, 1, (g.kp, g.ki, g.kd, g.tau_d), 1000.0, 10.0, math.radians(0.25))
    soft = derive_joint(robot, 1, (g.kp / 2, g.ki / 2, g.kd / 2, g.tau_d), 1000.0, 10.0, math.radians(0.25))
    assert soft.deflection > 1.5 * stiff.deflection
    assert soft.margin > stiff.margin


def test_no_room_is_refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A robot whose joint-1 motor cannot even brake the setpoint leaves no margin: refused."""
    robot = yaml.safe_load((DEPLOY_DIR / "robots" / "fum_scara.yaml").read_text())
    robot["joints"][0]["motor"]["torque_max"] = 5.0  # less than I_max * brake_decel (13 N*m)
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "weak.yaml").write_text(yaml.safe_dump(robot))
    deploy = yaml.safe_load((DEPLOY_DIR / "single-host.yaml").read_text())
    deploy["robot"] = "robots/weak.yaml"
    deploy["gains"] = str(DEPLOY_DIR / "gains.yaml")
    (tmp_path / "d.yaml").write_text(yaml.safe_dump(deploy))
    with pytest.raises(NoMarginError):
        limits_cli.load(tmp_path / "d.yaml", None, None)
    args = argparse.Namespace(deploy=str(tmp_path / "d.yaml"), gains=None, robot=None, json=False)
    assert limits_cli.run(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "joint 1" in err[0] and "brake_decel" in err[0]


def test_check_limits_prints_every_bound(capsys: pytest.CaptureFixture[str]) -> None:
    args = argparse.Namespace(deploy=None, gains=None, robot=None, json=False)
    assert limits_cli.run(args) == 0
    out = capsys.readouterr().out
    for needle in ("joint 1 +end", "joint 2 -end", "kappa 0.025", "servo holds", "motor+brake hold", "brakes slip"):
        assert needle in out
