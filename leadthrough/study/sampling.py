"""Simulated operators for the study: one random draw per run, reproducible from (seed, index).

Each operator pushes once towards one boundary of the FUM SCARA's workspace and then, if
reactive, stops and turns back when the arm resists (the operator core's ``reactive``
behaviour), or, if stubborn, keeps pushing until it gives up. What is drawn:

* the boundary (``experiment``): the stretched-arm singularity, the joint-1 end or the joint-2 end;
* approach speed of the hand 0.02 m/s up to the admittance's speed cap (uniform,
  :data:`SPEED_RANGE`), with an acceleration that reaches it within 40 mm (at least the
  scenarios' 0.25 m/s^2). A hand faster than the cap outruns the arm in free space: its grip
  stretches until the force makes a reactive operator turn back before any boundary, so such a
  push measures the cap, under every strategy, and not the boundary;
* reaction time 0.1-0.35 s (uniform): how long the resistance must last before the operator
  reacts (the force and the lag dwell of the operator core);
* grip stiffness 500-2500 N/m and damping 10-30 N*s/m (the hand spring-damper in the FMU;
  human arms 200-2000 N/m, the stability check covers 0-3000 N/m and 10-30 N*s/m);
* start pose and push direction: the start lies 20-60 mm (along the push) before the
  critical zone, plus what the hand covers while it sets the arm in motion (when an operator
  does not react yet); for the singularity at a polar angle -30..50 deg (tool radius at least
  0.38 m), pushing 0.4 m along the radial direction turned by -30..30 deg; for joint i on
  either side, pushing along the joint-space arc to 15 deg beyond the range end (a stubborn
  operator 40 deg: far enough for its hand spring to reach its force);
* behaviour: reactive (80 %) or stubborn (20 %; pushes with up to 30-250 N, patience 0.6 s;
  when the arm locks under it, a safety stop, it lets go, grips again and gives the push up:
  the family in ``leadthrough/study/stubborn.py`` has the operator who pushes on).

The draw of run ``index`` depends on ``(seed, index)`` only (numpy's SeedSequence), so a run
gives the same operator on one worker, in a process pool, on a Dask cluster or alone on the
distributed system. The FMU's sensor-noise seed is derived from it the same way.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

from services.common.robot import fk2
from services.operator.core import Move, Reaction, Regrip, Scenario

Experiment = Literal["singularity", "joint1", "joint2"]
Behaviour = Literal["reactive", "stubborn"]
EXPERIMENTS: tuple[Experiment, ...] = ("singularity", "joint1", "joint2")

#: m/s, hand approach speed: up to the admittance's speed cap (deploy/gains.yaml
#: ``impedance.max_speed``; keep the two equal when the cap changes)
SPEED_RANGE = (0.02, 0.22)
REACTION_RANGE = (0.10, 0.35)  # s, human reaction time
GRIP_STIFFNESS_RANGE = (500.0, 2500.0)  # N/m
GRIP_DAMPING_RANGE = (10.0, 30.0)  # N*s/m
STUBBORN_FRACTION = 0.2
#: N: a stubborn operator's push, from a firm one to beyond what the motors hold (FUM SCARA:
#: 61 N on joint 1's longest lever, 85 N on joint 2's; leadthrough check-limits)
STUBBORN_FORCE_RANGE = (30.0, 250.0)
START_DELAY = 0.3  # s: grip after the force sensor has tared (0.2 s)
RAMP_DISTANCE = 0.04  # m within which the hand reaches its cruise speed
SETTLE = 0.4  # s after the ramp before resistance counts: 2 M_d / B_d, the decay time of the arm's
# lag behind the hand through the grip (the hand-arm mode's real part is B_d / 2 M_d at any grip)
R_ZONE = 0.5755  # m, tool radius where the singularity zone starts (kappa 0.12, elbow 33 deg)
R_MIN = 0.38  # m, the smallest start radius (elbow 102 deg, short of joint 2's zone)
B_D = 125.0  # N*s/m, the impedance damping the operator is used to (deploy/gains.yaml)
LINKS = (0.325, 0.275)  # m, deploy/robots/fum_scara.yaml


@dataclass(frozen=True)
class OperatorSample:
    """One simulated operator and its push (SI units; angles in degrees where named ``_deg``).

    ``direction``: for the singularity the push direction's offset from the radial [deg]; for a
    joint the side (+1 or -1) of the range end it pushes towards.
    """

    seed: int
    index: int
    experiment: Experiment
    behaviour: Behaviour
    speed: float  # m/s
    accel: float  # m/s^2
    reaction_time: float  # s
    grip_stiffness: float  # N/m
    grip_damping: float  # N*s/m
    q0_deg: tuple[float, float]
    direction: float
    max_force: float  # N
    fmu_seed: int

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        d = asdict(self)
        d["q0_deg"] = list(self.q0_deg)
        return d


def _u(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def grace(speed: float, accel: float) -> float:
    """Time [s] into a push before resistance counts: the hand's ramp plus :data:`SETTLE` (the arm
    lags the hand while it is set in motion, through the grip's spring and the impedance's mass)."""
    return speed / accel + SETTLE


def draw(seed: int, index: int) -> OperatorSample:
    """The operator of run ``index`` of the study seeded ``seed`` (both integers >= 0)."""
    if seed < 0 or index < 0:
        raise ValueError(f"seed and index must be >= 0, got {seed}, {index}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    experiment = EXPERIMENTS[int(rng.integers(len(EXPERIMENTS)))]
    behaviour: Behaviour = "stubborn" if rng.random() < STUBBORN_FRACTION else "reactive"
    speed = _u(rng, SPEED_RANGE)
    reaction = _u(rng, REACTION_RANGE)
    k_h = _u(rng, GRIP_STIFFNESS_RANGE)
    b_h = _u(rng, GRIP_DAMPING_RANGE)
    side = 1.0 if rng.random() < 0.5 else -1.0
    accel = max(0.25, speed * speed / (2 * RAMP_DISTANCE))
    # distance to the critical zone's start along the push: what the hand covers while setting
    # the arm in motion (no reaction yet), plus 20-60 mm at cruise speed
    lead = speed * speed / (2 * accel) + speed * SETTLE + _u(rng, (0.02, 0.06))
    l1, l2 = LINKS
    if experiment == "singularity":
        phi = math.radians(_u(rng, (-30.0, 50.0)))
        direction = _u(rng, (-30.0, 30.0))
        r0 = max(R_MIN, R_ZONE - lead * math.cos(math.radians(direction)))
        q2 = math.acos((r0 * r0 - l1 * l1 - l2 * l2) / (2 * l1 * l2))
        q1 = phi - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
        q0 = (math.degrees(q1), math.degrees(q2))
    elif experiment == "joint1":
        q2 = _u(rng, (40.0, 90.0)) * (1.0 if rng.random() < 0.5 else -1.0)
        r = math.hypot(*fk2(0.0, math.radians(q2), l1, l2))
        q1 = side * (90.0 - min(math.degrees(lead / r), 60.0))
        q0, direction = (q1, q2), side
    else:
        q1 = _u(rng, (-30.0, 30.0))
        q2 = side * (105.0 - min(math.degrees(lead / l2), 60.0))
        q0, direction = (q1, q2), side
    max_force = _u(rng, STUBBORN_FORCE_RANGE) if behaviour == "stubborn" else 80.0
    fmu_seed = int(rng.integers(2**31))
    return OperatorSample(
        seed,
        index,
        experiment,
        behaviour,
        speed,
        accel,
        reaction,
        k_h,
        b_h,
        (round(q0[0], 6), round(q0[1], 6)),
        direction,
        max_force,
        fmu_seed,
    )


def draw_many(seed: int, n: int, start: int = 0) -> list[OperatorSample]:
    """Operators ``start .. start + n - 1`` of the study seeded ``seed``."""
    return [draw(seed, i) for i in range(start, start + n)]


def push_move(s: OperatorSample) -> Move:
    """The push of operator ``s``: towards (and beyond) its boundary."""
    if s.experiment == "singularity":
        q1, q2 = (math.radians(a) for a in s.q0_deg)
        x0 = fk2(q1, q2, *LINKS)
        a = math.atan2(x0[1], x0[0]) + math.radians(s.direction)
        return Move(at=(x0[0] + 0.4 * math.cos(a), x0[1] + 0.4 * math.sin(a)), label="push: singularity")
    beyond = 40.0 if s.behaviour == "stubborn" else 15.0
    if s.experiment == "joint1":
        return Move(joints_deg=(s.direction * (110.0 + beyond), s.q0_deg[1]), label="push: joint 1 end")
    return Move(joints_deg=(s.q0_deg[0], s.direction * (130.0 + beyond)), label="push: joint 2 end")


def scenario(s: OperatorSample) -> Scenario:
    """The operator core's scenario for operator ``s``: the push, then back to the start (not reacting).

    A reactive operator reacts to a felt force 1.5 x what moving at its speed against ``B_D``
    takes (at least 5 N), or to the arm falling below 3/4 of its speed, each for its reaction
    time, after the time it takes to set the arm in motion (its ramp plus 0.3 s).
    """
    q1, q2 = (math.radians(a) for a in s.q0_deg)
    home = fk2(q1, q2, *LINKS)
    reaction = Reaction(
        force_threshold=max(5.0, 1.5 * B_D * s.speed),
        force_dwell=s.reaction_time,
        lag_ratio=0.75,
        lag_dwell=s.reaction_time,
        grace=grace(s.speed, s.accel),
        back_off=0.02,
        back_off_speed=0.3,
        back_off_accel=3.0,
        pause=0.3,
    )
    return Scenario(
        name=f"study-{s.seed}-{s.index}",
        description=f"study operator {s.index} (seed {s.seed}): {s.behaviour} push, {s.experiment}",
        behaviour=s.behaviour,
        start_delay=START_DELAY,
        hand_speed=s.speed,
        hand_accel=s.accel,
        max_force=s.max_force,
        patience=0.6,
        hold=0.2,
        moves=[push_move(s), Move(at=home, speed=0.15, react=False, label="home")],
        reaction=reaction,
        regrip=Regrip(give_up=s.behaviour == "stubborn"),
        q0_deg=s.q0_deg,
        duration=duration(s),
    )


def duration(s: OperatorSample) -> float:
    """Plant time [s] the run lasts at most: the grip, the push out to the boundary and beyond
    at the operator's speed, a stubborn operator's patience, the back-off and the pause."""
    return round(START_DELAY + 0.45 / s.speed + 3.0, 3)
