"""The stubborn family: pushes of 60 to 250 N into each joint end and into the stretched arm.

Each scenario starts at the demo's pose (kappa 0.40, each joint 20 deg from its zone), pushes
one boundary with a stubborn operator whose hand pushes at most ``force`` [N] (a step: the hand
sets off fast; a ramp: it leans in slowly), and then guides the arm back. When the arm locks
under the hand (a safety stop) the operator lets go and grips again, then either pushes on
(the stubbornest: every stop is followed by another push) or gives up and guides it back; or
it keeps leaning on the locked arm with its full force (:data:`AFTER_STOP`). Below the servo's
capacity (``leadthrough check-limits``) the hard layer holds the arm inside its bounds; above
it the safety monitor stops it, the operator lets go, grips again and guides it back.

:func:`run_family` plays them in process (the real cores, the safety monitor and the FMU, with
the lockstep timing of the nodes: :class:`~leadthrough.study.simulate.OperatorLoop`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

from leadthrough.gains import Gains, load_gains
from leadthrough.study.simulate import OperatorLoop, loop_timing
from services.common.robot import PlanarArm, RobotConfig, kappa2, load_robot
from services.operator.core import Move, Phase, Regrip, Scenario

FORCES: tuple[float, ...] = (60.0, 100.0, 150.0, 250.0)  # N
Q0_DEG = (70.0, 85.0)
Q0_RAD = (math.radians(Q0_DEG[0]), math.radians(Q0_DEG[1]))
#: Targets far past each boundary: the hand spring (1 kN/m) can build any force up to the push's.
TARGETS: dict[str, Move] = {
    "joint 1 end": Move(joints_deg=(170.0, 85.0), label="through the joint-1 end"),
    "joint 2 end": Move(joints_deg=(70.0, 179.0), label="through the joint-2 end"),
    "stretched arm": Move(at=(0.0, 0.95), label="out through the singularity"),
}
SHAPES: dict[str, tuple[float, float]] = {"step": (0.25, 2.0), "ramp": (0.12, 0.2)}  # hand speed [m/s], accel [m/s^2]
BACK = Move(joints_deg=Q0_DEG, speed=0.1, label="back")
#: What the operator does when the arm locks under the hand: grip again and push on (every stop is
#: followed by another push), grip again and guide back, or keep leaning on the locked arm (the
#: hold against the full push: motor and brake).
AFTER_STOP: dict[str, Regrip] = {
    "pushes on": Regrip(),
    "gives up": Regrip(give_up=True),
    "leans on": Regrip(enabled=False),
}


def family(forces: tuple[float, ...] = FORCES) -> list[Scenario]:
    """The scenarios: every force x boundary x push shape."""
    out = []
    for f in forces:
        for tname, move in TARGETS.items():
            for (sname, (speed, accel)), (aname, regrip) in itertools.product(SHAPES.items(), AFTER_STOP.items()):
                out.append(
                    Scenario(
                        name=f"stubborn {f:.0f} N {sname} into the {tname}, {aname}",
                        behaviour="stubborn",
                        q0_deg=Q0_DEG,
                        start_delay=0.4,
                        hand_speed=speed,
                        hand_accel=accel,
                        max_force=f,
                        patience=1.5,
                        moves=[move, BACK],
                        duration=12.0,
                        regrip=regrip,
                    )
                )
    return out


@dataclass
class FamilyOutcome:
    """One stubborn run: closest approach (degrees to each joint's range end, the least kappa),
    end-stop contact, the safety stops, the peak hand force [N] and whether guiding came back
    (the tool moved back towards the start after the push)."""

    name: str
    force: float
    end_stop: bool
    min_to_end_deg: tuple[float, float]
    min_kappa: float
    safety_stops: int
    peak_force: float
    back: bool
    events: list[str]


def run_scenario(sc: Scenario, robot: RobotConfig, gains: Gains) -> FamilyOutcome:
    """Play one stubborn scenario to its end."""
    arm = PlanarArm(robot)
    loop = OperatorLoop(robot, gains, sc, seed=1, record=False, **loop_timing())
    try:
        n = round((sc.duration or 10.0) / loop.dt)
        to_end = [math.inf, math.inf]
        lo2 = math.inf
        contact = False
        peak = 0.0
        q_push = None
        for _ in range(n):
            loop.step()
            o = loop.out
            for i in range(2):
                to_end[i] = min(to_end[i], float(arm.q_max[i]) - o.q[i], o.q[i] - float(arm.q_min[i]))
            lo2 = min(lo2, abs(o.q[1]))
            contact = contact or o.end_stop[0] or o.end_stop[1]
            peak = max(peak, math.hypot(*o.contact_force))
            if loop.operator.move_index == 1 and q_push is None:
                q_push = o.q
            if loop.operator.phase is Phase.DONE:
                break
        q_end = loop.out.q
        back = q_push is not None and math.dist(q_end, Q0_RAD) < math.dist(q_push, Q0_RAD) - math.radians(3.0)
        monitor = loop.monitor
        return FamilyOutcome(
            name=sc.name,
            force=sc.max_force,
            end_stop=contact,
            min_to_end_deg=(math.degrees(to_end[0]), math.degrees(to_end[1])),
            min_kappa=kappa2(lo2, *arm.lengths[:2]),
            safety_stops=monitor.stops if monitor is not None else 0,
            peak_force=peak,
            back=back,
            events=[e for _, e in loop.safety_events],
        )
    finally:
        loop.close()


def run_family(
    forces: tuple[float, ...] = FORCES, robot: RobotConfig | None = None, gains: Gains | None = None
) -> list[FamilyOutcome]:
    """Play the whole family (defaults: the shipped robot and gains)."""
    robot = robot or load_robot()
    gains = gains or load_gains()
    return [run_scenario(sc, robot, gains) for sc in family(forces)]
