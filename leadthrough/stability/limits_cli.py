"""``leadthrough check-limits``: the safety margins derived from the robot and gains files.

Prints, per joint and for the elbow's floor above ``kappa_min``, the protected bound, the
setpoint bound the hard layer keeps, the monitored bound where the safety monitor stops the
arm, and the forces behind them: the push the servo holds without giving way past the margin,
the push motor and brake hold together after a safety stop, and what happens above that.

Exit status: 0 the margins fit; 1 no margin fits inside a joint range (one line says which);
2 unreadable or invalid input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from leadthrough.gains import load_gains, safety_limits
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.common.limits import NoMarginError, SafetyLimits
from services.common.robot import load_robot


def load(deploy: Path | str | None, gains: Path | str | None, robot: Path | str | None) -> SafetyLimits:
    """The derived limits for the files (``None``: the deploy file's robot and gains)."""
    loaded = load_deploy(deploy if deploy is not None else DEFAULT_DEPLOY)
    g = load_gains(Path(gains).resolve() if gains is not None else loaded.gains_path)
    r = load_robot(Path(robot).resolve() if robot is not None else loaded.robot_path)
    return safety_limits(r, g, loaded.deploy.rates.plant)


def as_dict(lim: SafetyLimits) -> dict[str, object]:
    """The figures as JSON-ready numbers (degrees, N*m, N)."""
    deg = math.degrees
    joints = []
    for j, prot, setp, mon, lever in zip(
        lim.joints, lim.protected, lim.setpoint, lim.monitored, lim.lever, strict=True
    ):
        joints.append(
            {
                "joint": j.joint + 1,
                "protected_deg": [deg(prot[0]), deg(prot[1])],
                "setpoint_deg": [deg(setp[0]), deg(setp[1])],
                "monitored_deg": [deg(mon[0]), deg(mon[1])],
                "margin_deg": deg(j.margin),
                "deflection_deg": deg(j.deflection),
                "stop_travel_deg": deg(j.stop_travel),
                "servo_capacity_Nm": j.servo_capacity,
                "hold_capacity_Nm": j.hold_capacity,
                "servo_capacity_N_at_lever": j.servo_capacity / lever,
                "hold_capacity_N_at_lever": j.hold_capacity / lever,
                "lever_m": lever,
                "inertia_kgm2": list(j.inertia),
            }
        )
    return {
        "joints": joints,
        "kappa_min": lim.kappa_min,
        "elbow_floor_deg": {
            "protected": deg(lim.q2_kappa_min),
            "setpoint": deg(lim.setpoint_floor),
            "monitored": deg(lim.monitored_floor),
        },
    }


def table(lim: SafetyLimits) -> str:
    """The human-readable report."""
    deg = math.degrees
    lines = [
        "Safety limits (derived: services/common/limits.py)",
        f"{'bound':<22}{'protected':>11}{'monitored':>11}{'setpoint':>10}{'margin':>8}"
        f"{'servo holds':>17}{'motor+brake hold':>22}",
    ]
    for j, prot, setp, mon, lever in zip(
        lim.joints, lim.protected, lim.setpoint, lim.monitored, lim.lever, strict=True
    ):
        cap = f"{j.servo_capacity:.1f} N*m ({j.servo_capacity / lever:.0f} N)"
        hold = f"{j.hold_capacity:.1f} N*m ({j.hold_capacity / lever:.0f} N)"
        for side, i in (("+", 1), ("-", 0)):
            lines.append(
                f"{f'joint {j.joint + 1} {side}end':<22}{deg(prot[i]):>10.2f}°{deg(mon[i]):>10.2f}°"
                f"{deg(setp[i]):>9.2f}°{deg(j.margin):>7.2f}°{cap:>17}{hold:>22}"
            )
    j2 = lim.joints[1]
    cap2 = f"{j2.servo_capacity:.1f} N*m ({j2.servo_capacity / lim.lever[1]:.0f} N)"
    hold2 = f"{j2.hold_capacity:.1f} N*m ({j2.hold_capacity / lim.lever[1]:.0f} N)"
    lines.append(
        f"{f'|q2| >= kappa {lim.kappa_min:g}':<22}{deg(lim.q2_kappa_min):>10.2f}°{deg(lim.monitored_floor):>10.2f}°"
        f"{deg(lim.setpoint_floor):>9.2f}°{deg(j2.margin):>7.2f}°{cap2:>17}{hold2:>22}"
    )
    lines.append("")
    for j in lim.joints:
        lines.append(
            f"joint {j.joint + 1}: the servo gives way at most {deg(j.deflection):.2f}° past its setpoint under a push "
            f"up to {j.servo_capacity:.1f} N*m (torque peak {j.peak_u:.2f} x the push, inertia "
            f"{j.inertia[0]:.3f}-{j.inertia[1]:.3f} kg*m^2); a larger push trips a safety stop, and the arm "
            f"comes to rest within {deg(j.stop_travel):.2f}° of the setpoint bound while motor and brake hold "
            f"pushes up to {j.hold_capacity:.1f} N*m."
        )
    lines.append(
        "Above the holding capacity (motor torque_max + brake_torque) nothing the controller commands holds the "
        "arm: the brakes slip; the end stop's offset is the last reserve. Forces in N are on the longest lever."
    )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """The subcommand."""
    try:
        lim = load(args.deploy, args.gains, args.robot)
    except NoMarginError as exc:
        print(f"check-limits: refused: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(as_dict(lim), indent=2) if args.json else table(lim))
    return 0
