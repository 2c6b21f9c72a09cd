"""The safety monitor's per-cycle check decides exactly as the bound-by-bound rule it shortcuts.

``SafetyMonitor.check`` skips the walk over the bounds when no bound is in recovery and the arm
is inside every monitored bound (the usual cycle). Here a reference written from the module's
rules (each bound's ``outward`` coordinate against its monitored value or recovery limit, then
the sensor's range, then the servo's capacity) decides random readings near and past every
bound, with and without recoveries, guiding or not, and both must say the same.
"""

from __future__ import annotations

import math
import random

from leadthrough.gains import load_gains, safety_limits
from services.common.robot import load_robot
from services.plant.safety import RECOVERY_PUSH, REST_SPEED, SafetyMonitor, calm_force


def _reference(
    mon: SafetyMonitor, q: tuple[float, float], f: tuple[float, float], qd: tuple[float, float], guiding: bool
) -> tuple[str, float | None]:
    if not all(math.isfinite(a) for a in (*q, *qd, *f)):
        return "measurement not finite", None
    slack = math.radians(5.0)
    if not all(lo - slack <= a <= hi + slack for a, (lo, hi) in zip(q, mon.limits.protected, strict=True)):
        return f"joint angles {q} rad: not a plausible reading (beyond the ranges and end stops)", None
    tau = mon.push_torque(q, f)
    for b, rec in zip(mon.bounds, mon.recovery, strict=True):
        if b.sign == 0 and not guiding:
            continue
        s = b.outward(q)
        if rec is None:
            if s > b.monitored:
                where = f"joint {b.joint + 1} at {math.degrees(q[b.joint]):.2f} deg"
                return f"{b.name}: {where}, past its monitored bound", math.degrees(q[b.joint])
            continue
        d = b.direction(q)
        push = tau[b.joint] * d
        if push > RECOVERY_PUSH * mon.capacity[b.joint]:
            return f"{b.name}: push of {push:.1f} N*m outwards while past the bound (recovery: only back in)", push
        if s > rec and qd[b.joint] * d > REST_SPEED:
            return (
                f"{b.name}: joint {b.joint + 1} moving out past where it rested (recovery: only back in)",
                math.degrees(q[b.joint]),
            )
    fx, fy = f
    if max(abs(fx), abs(fy)) >= mon.force_range:
        return f"handle force beyond the sensor's range ({max(abs(fx), abs(fy)):.0f} N)", math.hypot(fx, fy)
    for i in range(2):
        if abs(tau[i]) > mon.capacity[i]:
            return (
                f"push of {abs(tau[i]):.1f} N*m on joint {i + 1} ({math.hypot(fx, fy):.0f} N at the handle) "
                f"exceeds what its servo holds ({mon.capacity[i]:.1f} N*m)",
                abs(tau[i]),
            )
    return "", None


def test_check_matches_the_bound_by_bound_rule() -> None:
    robot = load_robot()
    mon = SafetyMonitor.for_robot(safety_limits(robot, load_gains()), robot)
    rng = random.Random(7)
    # angles around every bound edge (monitored, setpoint, protected) and well inside
    edges = [0.3, 1.0]
    for (mlo, mhi), (slo, shi), (plo, phi) in zip(
        mon.limits.monitored, mon.limits.setpoint, mon.limits.protected, strict=True
    ):
        edges += [mlo, mhi, slo, shi, plo, phi]
    edges += [mon.limits.monitored_floor, -mon.limits.monitored_floor, mon.limits.setpoint_floor]
    decided = {"": 0, "stop": 0}
    for k in range(20_000):
        q = (rng.choice(edges) + rng.uniform(-0.05, 0.05), rng.choice(edges) + rng.uniform(-0.05, 0.05))
        f = (rng.uniform(-120.0, 120.0), rng.uniform(-120.0, 120.0))
        qd = (rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1))
        if k % 500 == 0:  # now and then: a bound in recovery, or none
            mon.recovery = [
                (b.outward(q) + rng.uniform(-0.01, 0.01)) if rng.random() < 0.3 else None for b in mon.bounds
            ]
        if k % 997 == 0:
            q = (math.nan, q[1])
        guiding = rng.random() < 0.7
        got = mon.check(q, f, qd, guiding)
        assert got == _reference(mon, q, f, qd, guiding), (q, f, qd, guiding, mon.recovery)
        decided["" if not got[0] else "stop"] += 1
    assert min(decided.values()) > 1000  # both outcomes well covered


def test_calm_pushes_decide_as_the_full_rule() -> None:
    """Pushes of a size around the calm force (:func:`calm_force`, below which ``check`` skips the
    joint torques), at every pose inside the bounds and along every direction: the same decision
    as the reference, and the calm force is below what the weakest servo holds on its lever."""
    robot = load_robot()
    mon = SafetyMonitor.for_robot(safety_limits(robot, load_gains()), robot)
    lengths = (robot.links[0].length, robot.links[1].length)
    calm = calm_force(lengths, mon.capacity)
    assert 0.0 < calm < min(mon.capacity[0] / sum(lengths), mon.capacity[1] / lengths[1])
    rng = random.Random(11)
    (lo1, hi1), (_, hi2) = mon.limits.monitored
    stops = 0
    for _ in range(20_000):
        q = (rng.uniform(lo1, hi1), rng.choice((1.0, -1.0)) * rng.uniform(mon.limits.monitored_floor, hi2))
        size, a = calm * rng.uniform(0.9, 1.1), rng.uniform(-math.pi, math.pi)
        f = (size * math.cos(a), size * math.sin(a))
        qd = (rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1))
        guiding = rng.random() < 0.7
        got = mon.check(q, f, qd, guiding)
        assert got == _reference(mon, q, f, qd, guiding), (q, f, qd, guiding)
        stops += bool(got[0])
    assert stops > 0  # the pushes above the calm force reach a capacity at some poses
