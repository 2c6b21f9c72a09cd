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

These ranges are the :data:`MAIN` :class:`Population`. :data:`SHIFTED` is a held-out one
(hands 0.25-0.40 m/s, faster than the admittance follows, reactions 0.35-0.60 s, reactive pushes
capped at 80-150 N); :func:`sensitivity_population` varies one parameter of the operator model
(the reaction thresholds, the push cap, the grip) on MAIN's draws. An operator faster than the
speed cap slows to the arm's pace, as a person does (:func:`scenario`).

:func:`draw_task` draws a near-boundary task instead of a push: a reactive operator who moves
its hand to a target 2-20 mm (tool radius) short of the singularity zone's start or 1-10 deg
short of a joint's zone start, from 40-120 mm before it, holds still there 0.5 s and is done;
what a strategy costs such an operator (warnings, work, time) is its nuisance.

The draw of run ``index`` depends on ``(seed, index)`` only (numpy's SeedSequence), so a run
gives the same operator on one worker, in a process pool, on a Dask cluster or alone on the
distributed system. The FMU's sensor-noise seed is derived from it the same way. Approach
tasks and populations with a ``stream`` of their own draw from streams keyed by
``(seed, index, 1)`` and ``(seed, index[, 1], stream)``, so MAIN's pushes do not change.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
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


#: deg of |theta| where each joint's critical zone starts (deploy/gains.yaml, the joint FLCs' M set)
JOINT_ZONE_START_DEG = (90.0, 105.0)
#: The grip stretches at most this many times what pulling the arm at the admittance's speed cap
#: against ``B_D`` takes, for an operator faster than the cap (it follows the arm's pace)
PACE_LEAD = 1.25
APPROACH_GAP_MM = (2.0, 20.0)  # mm of tool radius short of the singularity zone's start
APPROACH_GAP_DEG = (1.0, 10.0)  # deg short of a joint's zone start
APPROACH_START = (0.04, 0.12)  # m from the start to the target (along the path)
APPROACH_PAUSE = 0.5  # s the operator holds still at the target


@dataclass(frozen=True)
class Population:
    """The ranges operators are drawn from (SI units: m/s, s, N, N/m).

    ``force_factor``: a reactive operator reacts to a felt force above ``force_factor * B_D * v``
    (v its hand speed); ``lag_margin``: or to the arm falling below ``1 - lag_margin`` of its speed
    (of the intended hand speed, or for an operator faster than the speed cap of the arm's pace);
    ``reactive_force``: a reactive operator's push cap [N]; ``stream``: 0 draws from the main
    random stream of ``(seed, index)``, another value from a stream of its own.
    """

    name: str = "main"
    speed: tuple[float, float] = SPEED_RANGE
    reaction: tuple[float, float] = REACTION_RANGE
    reactive_force: tuple[float, float] = (80.0, 80.0)
    stubborn_force: tuple[float, float] = STUBBORN_FORCE_RANGE
    grip_stiffness: tuple[float, float] = GRIP_STIFFNESS_RANGE
    force_factor: float = 1.5
    lag_margin: float = 0.25
    stubborn_fraction: float = STUBBORN_FRACTION
    stream: int = 0


MAIN = Population()
#: faster hands (beyond the admittance's speed cap), slower reactions, harder pushes
SHIFTED = Population(name="shifted", speed=(0.25, 0.40), reaction=(0.35, 0.60), reactive_force=(80.0, 150.0), stream=2)
SENSITIVITY_PARAMS = ("force_factor", "lag_margin", "reactive_force", "grip_stiffness")
SENSITIVITY_FACTORS = (0.5, 1.5)


def sensitivity_population(param: str, factor: float) -> Population:
    """:data:`MAIN` with one operator-model parameter scaled by ``factor`` (named
    ``sensitivity:<param>:<factor>``): the reaction thresholds ``force_factor`` and ``lag_margin``,
    the reactive push cap ``reactive_force`` or the drawn ``grip_stiffness`` range. Every operator
    is reactive; the draws are MAIN's (same random stream), so run ``i`` is MAIN's operator ``i``
    with the one parameter changed."""
    if param not in SENSITIVITY_PARAMS:
        raise ValueError(f"unknown parameter {param!r}; parameters are {', '.join(SENSITIVITY_PARAMS)}")
    if not (factor > 0 and math.isfinite(factor)):
        raise ValueError(f"factor must be > 0, got {factor}")
    name = f"sensitivity:{param}:{factor:g}"
    if param == "force_factor":
        return replace(MAIN, name=name, force_factor=MAIN.force_factor * factor, stubborn_fraction=0.0)
    if param == "lag_margin":
        return replace(MAIN, name=name, lag_margin=min(MAIN.lag_margin * factor, 1.0), stubborn_fraction=0.0)
    if param == "reactive_force":
        lo, hi = MAIN.reactive_force
        return replace(MAIN, name=name, reactive_force=(lo * factor, hi * factor), stubborn_fraction=0.0)
    lo, hi = MAIN.grip_stiffness
    return replace(MAIN, name=name, grip_stiffness=(lo * factor, hi * factor), stubborn_fraction=0.0)


def population_named(name: str) -> Population:
    """The population called ``name``: ``main``, ``shifted`` or ``sensitivity:<param>:<factor>``."""
    if name == MAIN.name:
        return MAIN
    if name == SHIFTED.name:
        return SHIFTED
    parts = name.split(":")
    if len(parts) == 3 and parts[0] == "sensitivity":
        return sensitivity_population(parts[1], float(parts[2]))
    raise ValueError(f"unknown population {name!r}")


@dataclass(frozen=True)
class OperatorSample:
    """One simulated operator and its push or approach (SI units; angles in degrees where named ``_deg``).

    ``direction``: for the singularity the push direction's offset from the radial [deg]; for a
    joint the side (+1 or -1) of the range end it pushes towards. ``task``: ``push`` (towards and
    beyond the boundary) or ``approach`` (to a target short of the critical zone, then a hold);
    ``target_gap``: an approach target's distance to the zone's start (m of tool radius for the
    singularity, deg for a joint; 0 for a push); ``population``: the name of the
    :class:`Population` it was drawn from.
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
    task: Literal["push", "approach"] = "push"
    population: str = "main"
    target_gap: float = 0.0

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


def _rng(seed: int, index: int, population: Population, task: int) -> np.random.Generator:
    if seed < 0 or index < 0:
        raise ValueError(f"seed and index must be >= 0, got {seed}, {index}")
    key = [seed, index] + ([task] if task else []) + ([population.stream] if population.stream else [])
    return np.random.default_rng(np.random.SeedSequence(key))


def _elbow_pose(r: float, phi: float) -> tuple[float, float]:
    """Joint angles [deg] (elbow positive) putting the tool at radius ``r`` [m], polar angle ``phi`` [rad]."""
    l1, l2 = LINKS
    q2 = math.acos((r * r - l1 * l1 - l2 * l2) / (2 * l1 * l2))
    q1 = phi - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    return math.degrees(q1), math.degrees(q2)


def draw(seed: int, index: int, population: Population = MAIN) -> OperatorSample:
    """The operator of run ``index`` of the study seeded ``seed`` (both integers >= 0), drawn from
    ``population`` (:data:`MAIN` by default)."""
    pop = population
    rng = _rng(seed, index, pop, 0)
    experiment = EXPERIMENTS[int(rng.integers(len(EXPERIMENTS)))]
    behaviour: Behaviour = "stubborn" if rng.random() < pop.stubborn_fraction else "reactive"
    speed = _u(rng, pop.speed)
    reaction = _u(rng, pop.reaction)
    k_h = _u(rng, pop.grip_stiffness)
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
        q0 = _elbow_pose(max(R_MIN, R_ZONE - lead * math.cos(math.radians(direction))), phi)
    elif experiment == "joint1":
        q2 = _u(rng, (40.0, 90.0)) * (1.0 if rng.random() < 0.5 else -1.0)
        r = math.hypot(*fk2(0.0, math.radians(q2), l1, l2))
        q1 = side * (90.0 - min(math.degrees(lead / r), 60.0))
        q0, direction = (q1, q2), side
    else:
        q1 = _u(rng, (-30.0, 30.0))
        q2 = side * (105.0 - min(math.degrees(lead / l2), 60.0))
        q0, direction = (q1, q2), side
    if behaviour == "stubborn":
        max_force = _u(rng, pop.stubborn_force)
    else:  # a fixed cap draws nothing (MAIN's draws stay those of a fixed 80 N)
        lo, hi = pop.reactive_force
        max_force = lo if lo == hi else _u(rng, (lo, hi))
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
        population=pop.name,
    )


def draw_task(seed: int, index: int, population: Population = MAIN) -> OperatorSample:
    """Near-boundary task ``index`` of the study seeded ``seed``: a reactive operator who moves
    its hand to a target inside the usable workspace, :data:`APPROACH_GAP_MM` (tool radius) short
    of the singularity zone's start or :data:`APPROACH_GAP_DEG` short of a joint's, from a start
    :data:`APPROACH_START` before it along the path, and holds still there
    :data:`APPROACH_PAUSE`. Boundary, speed, reaction and grip as for the pushes; its own random
    stream (the pushes' draws do not change)."""
    pop = population
    rng = _rng(seed, index, pop, 1)
    experiment = EXPERIMENTS[int(rng.integers(len(EXPERIMENTS)))]
    speed = _u(rng, pop.speed)
    reaction = _u(rng, pop.reaction)
    k_h = _u(rng, pop.grip_stiffness)
    b_h = _u(rng, GRIP_DAMPING_RANGE)
    side = 1.0 if rng.random() < 0.5 else -1.0
    accel = max(0.25, speed * speed / (2 * RAMP_DISTANCE))
    d = _u(rng, APPROACH_START)
    l1, l2 = LINKS
    if experiment == "singularity":
        gap = _u(rng, APPROACH_GAP_MM) / 1000.0
        phi = math.radians(_u(rng, (-30.0, 50.0)))
        direction = _u(rng, (-30.0, 30.0))
        # the start radius r0 from which the ray at `direction` off the radial meets radius r_t after d
        r_t, a = R_ZONE - gap, math.radians(direction)
        r0 = -d * math.cos(a) + math.sqrt(r_t * r_t - (d * math.sin(a)) ** 2)
        q0 = _elbow_pose(r0, phi)
    elif experiment == "joint1":
        gap = _u(rng, APPROACH_GAP_DEG)
        q2 = _u(rng, (40.0, 90.0)) * (1.0 if rng.random() < 0.5 else -1.0)
        r = math.hypot(*fk2(0.0, math.radians(q2), l1, l2))
        q0, direction = (side * (JOINT_ZONE_START_DEG[0] - gap - math.degrees(d / r)), q2), side
    else:
        gap = _u(rng, APPROACH_GAP_DEG)
        q1 = _u(rng, (-30.0, 30.0))
        q0, direction = (q1, side * (JOINT_ZONE_START_DEG[1] - gap - math.degrees(d / l2))), side
    lo, hi = pop.reactive_force
    max_force = lo if lo == hi else _u(rng, (lo, hi))
    fmu_seed = int(rng.integers(2**31))
    return OperatorSample(
        seed,
        index,
        experiment,
        "reactive",
        speed,
        accel,
        reaction,
        k_h,
        b_h,
        (round(q0[0], 6), round(q0[1], 6)),
        direction,
        max_force,
        fmu_seed,
        task="approach",
        population=pop.name,
        target_gap=gap,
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


def approach_move(s: OperatorSample) -> Move:
    """The move of an approach task: to its target, :data:`APPROACH_PAUSE` at rest there."""
    if s.experiment == "singularity":
        q1, q2 = (math.radians(a) for a in s.q0_deg)
        x0 = fk2(q1, q2, *LINKS)
        a = math.atan2(x0[1], x0[0]) + math.radians(s.direction)
        u = (math.cos(a), math.sin(a))
        # along the ray from x0 to the target radius: |x0 + lam u| = R_ZONE - gap
        b = x0[0] * u[0] + x0[1] * u[1]
        r_t = R_ZONE - s.target_gap
        lam = -b + math.sqrt(b * b - (x0[0] ** 2 + x0[1] ** 2 - r_t * r_t))
        at = (x0[0] + lam * u[0], x0[1] + lam * u[1])
        return Move(at=at, pause=APPROACH_PAUSE, label="approach: singularity")
    if s.experiment == "joint1":
        q = (s.direction * (JOINT_ZONE_START_DEG[0] - s.target_gap), s.q0_deg[1])
        return Move(joints_deg=q, pause=APPROACH_PAUSE, label="approach: joint 1")
    q = (s.q0_deg[0], s.direction * (JOINT_ZONE_START_DEG[1] - s.target_gap))
    return Move(joints_deg=q, pause=APPROACH_PAUSE, label="approach: joint 2")


def reaction(s: OperatorSample) -> Reaction:
    """What operator ``s`` reacts to (see :func:`scenario`)."""
    pop = population_named(s.population)
    fast = s.speed > SPEED_RANGE[1] and s.behaviour == "reactive"
    return Reaction(
        force_threshold=max(5.0, pop.force_factor * B_D * s.speed),
        force_dwell=s.reaction_time,
        lag_ratio=1.0 - pop.lag_margin,
        lag_dwell=s.reaction_time,
        grace=grace(s.speed, s.accel),
        back_off=0.02,
        back_off_speed=0.3,
        back_off_accel=3.0,
        pause=0.3,
        follow_pace=fast,
        lead_max=PACE_LEAD * B_D * SPEED_RANGE[1] / s.grip_stiffness if fast else 0.0,
    )


def scenario(s: OperatorSample) -> Scenario:
    """The operator core's scenario for operator ``s``: the push (or the approach), then back to
    the start (not reacting).

    A reactive operator reacts to a felt force ``force_factor`` x what moving at its speed
    against ``B_D`` takes (at least 5 N), or to the arm falling below ``1 - lag_margin`` of its
    speed (its population's; MAIN: 1.5 and 3/4), each for its reaction time, after the time it
    takes to set the arm in motion (its ramp plus :data:`SETTLE`). An operator faster than the
    admittance's speed cap (:data:`SPEED_RANGE`'s top) slows to the arm's pace, as a person does:
    its hand runs at most :data:`PACE_LEAD` x the grip stretch that pulling the arm at the cap
    takes ahead of the tool, and the lag criterion compares the arm's speed with its own top
    speed so far in the move; an operator the arm can follow is not changed by it.
    """
    q1, q2 = (math.radians(a) for a in s.q0_deg)
    home = fk2(q1, q2, *LINKS)
    first = approach_move(s) if s.task == "approach" else push_move(s)
    return Scenario(
        name=f"study-{s.seed}-{s.index}",
        description=f"study operator {s.index} (seed {s.seed}): {s.behaviour} {s.task}, {s.experiment}",
        behaviour=s.behaviour,
        start_delay=START_DELAY,
        hand_speed=s.speed,
        hand_accel=s.accel,
        max_force=s.max_force,
        patience=0.6,
        hold=0.2,
        moves=[first, Move(at=home, speed=0.15, react=False, label="home")],
        reaction=reaction(s),
        regrip=Regrip(give_up=s.behaviour == "stubborn"),
        q0_deg=s.q0_deg,
        duration=duration(s),
    )


def duration(s: OperatorSample) -> float:
    """Plant time [s] the run lasts at most: the grip, the push out to the boundary and beyond
    at the operator's speed (at most the arm's speed cap), a stubborn operator's patience, the
    back-off and the pause."""
    return round(START_DELAY + 0.45 / min(s.speed, SPEED_RANGE[1]) + 3.0, 3)
