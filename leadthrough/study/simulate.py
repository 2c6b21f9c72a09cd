"""One study run: one simulated operator, one strategy, the real cores and the FMU in one process.

:class:`OperatorLoop` is :class:`~leadthrough.stability.closed_loop.ClosedLoop` (the cores +
Reference + ScaraPlant FMU with the lockstep timing of the nodes, at the shipped deploy file's
rates) with the operator core in the loop, timed as the operator node and the plant node time
it: at each chain tick the operator sees the tool point and the contact force of that tick's
plant state, decides whether the sensor has tared from the previous tick's force sample, and
says where its hand is one chain period later; the plant takes the newest hand command due at
each plant step and moves the anchor along the command's velocity in between.

:func:`run_one` plays an :class:`~leadthrough.study.sampling.OperatorSample` under a strategy
until the operator has finished its push (a reactive operator backed off, a stubborn one gave
up, or the hand reached the push's end) or the sample's duration is over, and returns a :class:`RunOutcome`.
:func:`free_space_force` measures the free-space cost: the hand force it takes to move at
0.1 m/s far from every boundary.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import Any

import plant_fmu.plant as fmu_plant
from leadthrough.gains import Gains, load_gains
from leadthrough.stability.check import takeover_samples
from leadthrough.stability.closed_loop import ClosedLoop
from leadthrough.study.sampling import LINKS, OperatorSample, scenario
from leadthrough.study.strategies import Strategy, repulsion_for, strategy_gains
from services.common.deploy import load_deploy
from services.common.robot import RobotConfig, fk2, kappa2, load_robot
from services.operator.core import Move, Operator, Phase, Scenario

FREE_SPACE_SPEED = 0.1  # m/s
#: Plant-time window [s] of the free-space moves in which the hand cruises and the arm has settled
#: to its speed (grip at 0.4 s, 0.2 s ramp, 0.6 s settling; the 0.15 m move brakes from 1.9 s on).
FREE_SPACE_WINDOW = (1.2, 1.85)


class OperatorLoop(ClosedLoop):
    """The closed loop with the simulated operator's core driving the hand (see the module docstring)."""

    def __init__(self, robot: RobotConfig, gains: Gains, sc: Scenario, **kw: Any) -> None:
        assert sc.q0_deg is not None
        q0 = (math.radians(sc.q0_deg[0]), math.radians(sc.q0_deg[1]))
        super().__init__(robot, gains, q0, **kw)
        self.operator = Operator(sc, LINKS)
        self.guiding = True  # the impedance core runs from the start, as its node does
        self._hands: deque[tuple[float, tuple[float, float], tuple[float, float], bool]] = deque()
        self._tared_ticks: deque[bool] = deque([False, False], maxlen=2)  # sensor done before tick j-1, j
        self.unprompted = False  # the operator's first reaction came with no zone and no warning
        self._kappa_upper = gains.supervisor.kappa_bands()[1]
        self._zone_starts = tuple(
            math.radians(sorted({abs(p) for mf in rb.sets.values() for p in mf.points})[-2])
            for rb in gains.supervisor.joints
        )

    def step(self, q_ref: tuple[float, float] | None = None) -> None:
        """One plant period with the operator's hand (``q_ref`` is not used with an operator)."""
        t = self.k * self.dt
        hands = self._hands
        while len(hands) > 1 and hands[1][0] <= t + 1e-9:
            hands.popleft()
        if hands and hands[0][0] <= t + 1e-9:  # the newest command due: anchor moved along its velocity
            t_h, a, v, engaged = hands[0]
            lead = t - t_h
            self.hand = fmu_plant.PlantInputs(
                hand_anchor=(a[0] + v[0] * lead, a[1] + v[1] * lead), hand_velocity=v, hand_engaged=engaged
            )
        else:
            self.hand = None
        tick = self.k % self.every == 0
        out = self.out
        if tick:
            self._tared_ticks.append(self.sensor.tared)
        super().step()
        if tick:
            ready = self._tared_ticks[0]  # the previous tick's sample said "not taring"
            n_before = len(self.operator.reactions)
            h = self.operator.step(t + self.t_c, out.ee, out.contact_force, ready=ready, braked=out.brake_engaged)
            hands.append((t + self.t_c, h.anchor, h.velocity, h.engaged))
            if n_before == 0 and self.operator.reactions:
                self.unprompted = not self._warned(out.q)

    def _warned(self, q: tuple[float, float]) -> bool:
        """The arm is in a critical zone (the paper's), or the supervisor adds damping (predictive rules)."""
        sup = self.last_supervisor
        if sup is not None and self.impedance.cfg.supervisor_enabled and (sup.b_c > 0 or max(sup.b_j) > 0):
            return True
        in_zone = kappa2(q[1], LINKS[0], LINKS[1]) < self._kappa_upper
        return in_zone or any(abs(a) > z for a, z in zip(q, self._zone_starts, strict=True))


@dataclass
class RunOutcome:
    """What one run gave (SI units; angles in degrees).

    ``crossed``: kappa fell below the lower band or a joint passed its zone end (measured angles,
    every plant step); ``end_stop``: a joint touched its end stop; ``peak_force`` [N]: the largest
    hand force on the tool; ``reacted``: the operator reacted (reactive operators); ``time`` [s]
    of plant time simulated.
    """

    index: int
    strategy: str
    experiment: str
    behaviour: str
    speed: float
    crossed: bool
    crossed_kappa: bool
    crossed_joint: bool
    end_stop: bool
    peak_force: float
    min_kappa: float
    max_abs_deg: tuple[float, float]
    reacted: bool
    time: float
    unprompted: bool = False
    below_kappa_min: bool = False  # kappa fell below the safety layer's kappa_min (the promise)
    safety_stops: int = 0  # stops of the plant's safety monitor
    to_end_deg: tuple[float, float] = (math.inf, math.inf)  # closest approach to each joint's range end

    @classmethod
    def measured(
        cls,
        s: OperatorSample,
        strategy: str,
        *,
        min_kappa: float,
        max_abs: tuple[float, float],
        peak_force: float,
        end_stop: bool,
        reacted: bool,
        time: float,
        kappa_low: float,
        ends: tuple[float, ...],
        unprompted: bool = False,
        kappa_min: float = 0.0,
        safety_stops: int = 0,
        to_end: tuple[float, float] = (math.inf, math.inf),
    ) -> RunOutcome:
        """The outcome from a run's extremes, judged and rounded the one way the study does (the
        in-process run and its repeat on the distributed system must agree): ``max_abs`` and
        ``ends`` [rad], ``peak_force`` [N], ``time`` [s]."""
        crossed_k = min_kappa < kappa_low
        crossed_j = max_abs[0] > ends[0] or max_abs[1] > ends[1]
        return cls(
            index=s.index,
            strategy=strategy,
            experiment=s.experiment,
            behaviour=s.behaviour,
            speed=s.speed,
            crossed=crossed_k or crossed_j,
            crossed_kappa=crossed_k,
            crossed_joint=crossed_j,
            end_stop=end_stop,
            peak_force=round(peak_force, 4),
            min_kappa=round(min_kappa, 6),
            max_abs_deg=(round(math.degrees(max_abs[0]), 4), round(math.degrees(max_abs[1]), 4)),
            reacted=reacted,
            time=round(time, 3),
            unprompted=unprompted,
            below_kappa_min=min_kappa < kappa_min,
            safety_stops=safety_stops,
            to_end_deg=(round(math.degrees(to_end[0]), 4), round(math.degrees(to_end[1]), 4)),
        )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        d = asdict(self)
        d["max_abs_deg"] = list(self.max_abs_deg)
        d["to_end_deg"] = list(self.to_end_deg)
        return d


@lru_cache(maxsize=1)
def _defaults() -> tuple[RobotConfig, Gains]:
    return load_robot(), load_gains()


@lru_cache(maxsize=1)
def loop_timing() -> dict[str, Any]:
    """The shipped deploy file's timing as :class:`ClosedLoop` takes it: plant rate [Hz], plant
    periods per chain tick, and the plant samples from a tick to the setpoint's take-over (as
    the stability check counts them, :func:`~leadthrough.stability.check.takeover_samples`)."""
    deploy = load_deploy().deploy
    rates = deploy.rates
    return {"rate": rates.plant, "every": rates.chain_every, "takeover": takeover_samples(deploy)}


def make_loop(
    s: OperatorSample, strategy: Strategy, robot: RobotConfig | None = None, gains: Gains | None = None
) -> OperatorLoop:
    """The closed loop for operator ``s`` under ``strategy`` (defaults: the shipped robot and gains)."""
    if robot is None or gains is None:
        r0, g0 = _defaults()
        robot, gains = robot or r0, gains or g0
    g = strategy_gains(strategy, gains)
    extra = repulsion_for(g, LINKS) if strategy == "repulsive" else None
    overrides = {"hand_stiffness": s.grip_stiffness, "hand_damping": s.grip_damping}
    return OperatorLoop(
        robot, g, scenario(s), seed=s.fmu_seed, overrides=overrides, record=False, extra_force=extra, **loop_timing()
    )


def run_one(
    s: OperatorSample, strategy: Strategy, robot: RobotConfig | None = None, gains: Gains | None = None
) -> RunOutcome:
    """Play operator ``s`` under ``strategy`` and measure the outcome."""
    r0, g0 = _defaults()
    gains = gains or g0
    kappa_low = gains.supervisor.kappa_bands()[0]
    ends = tuple(math.radians(a) for a in gains.supervisor.zone_ends_deg())
    loop = make_loop(s, strategy, robot or r0, gains)
    try:
        sc = loop.operator.sc
        n_max = round((sc.duration or 10.0) / loop.dt)
        lo2, hi2 = math.inf, 0.0  # smallest and largest |q2| [rad]: kappa is least at one of them
        max_q1 = 0.0
        r1, r2 = robot_limits(loop)
        to_end = [math.inf, math.inf]
        peak2 = 0.0  # squared peak hand force [N^2]
        end_stop = False
        op = loop.operator
        for _ in range(n_max):
            loop.step()
            out = loop.out
            q1, q2 = abs(out.q[0]), abs(out.q[1])
            if q1 > max_q1:
                max_q1 = q1
            if q2 < lo2:
                lo2 = q2
            if q2 > hi2:
                hi2 = q2
            d1, d2 = r1 - q1, r2 - q2
            if d1 < to_end[0]:
                to_end[0] = d1
            if d2 < to_end[1]:
                to_end[1] = d2
            fx, fy = out.contact_force
            if fx * fx + fy * fy > peak2:
                peak2 = fx * fx + fy * fy
            if out.end_stop[0] or out.end_stop[1]:
                end_stop = True
            if op.move_index >= 1 or (op.move_index == 0 and op.phase is Phase.PAUSE):
                break  # the push is over: backed off (or given up, or at its end), the hand at rest
        # kappa(|q2|) rises on [0, 90 deg] and falls on [90, 180 deg]: its least value over the run
        # is at the smallest or the largest |q2| reached
        min_kappa = min(kappa2(lo2, LINKS[0], LINKS[1]), kappa2(hi2, LINKS[0], LINKS[1]))
        return RunOutcome.measured(
            s,
            strategy,
            min_kappa=min_kappa,
            max_abs=(max_q1, hi2),
            peak_force=math.sqrt(peak2),
            end_stop=end_stop,
            reacted=bool(op.reactions),
            time=loop.k * loop.dt,
            kappa_low=kappa_low,
            ends=ends,
            unprompted=loop.unprompted,
            kappa_min=gains.impedance.safety.kappa_min,
            safety_stops=loop.monitor.stops if loop.monitor is not None else 0,
            to_end=(to_end[0], to_end[1]),
        )
    finally:
        loop.close()


def robot_limits(loop: ClosedLoop) -> tuple[float, float]:
    """Each joint's range end |q| [rad] (symmetric ranges: the nearer end)."""
    a = loop.arm
    return (
        float(min(abs(a.q_min[0]), abs(a.q_max[0]))),
        float(min(abs(a.q_min[1]), abs(a.q_max[1]))),
    )


def free_space_scenario(q0_deg: tuple[float, float], direction_deg: float, distance: float = 0.15) -> Scenario:
    """A scripted hand moving ``distance`` [m] at 0.1 m/s from the tool point at ``q0_deg``."""
    q1, q2 = (math.radians(a) for a in q0_deg)
    x0 = fk2(q1, q2, *LINKS)
    a = math.radians(direction_deg)
    return Scenario(
        name="free-space",
        behaviour="scripted",
        hand_speed=FREE_SPACE_SPEED,
        hand_accel=0.5,
        moves=[Move(at=(x0[0] + distance * math.cos(a), x0[1] + distance * math.sin(a)))],
        q0_deg=q0_deg,
        duration=0.4 + distance / FREE_SPACE_SPEED + 1.0,
    )


#: Free-space moves far from every boundary: (start pose [deg], direction [deg]); kappa 0.3-0.4,
#: joints 40 deg or more from their zones, each way along and across the arm.
FREE_SPACE_MOVES: tuple[tuple[tuple[float, float], float], ...] = (
    ((0.0, 80.0), 90.0),
    ((0.0, 80.0), 0.0),
    ((20.0, 70.0), 200.0),
    ((-20.0, 90.0), -60.0),
)


def free_space_force(strategy: Strategy, robot: RobotConfig | None = None, gains: Gains | None = None) -> float:
    """Mean hand force [N] along the motion while the hand cruises at 0.1 m/s (in
    :data:`FREE_SPACE_WINDOW`), over :data:`FREE_SPACE_MOVES`."""
    r0, g0 = _defaults()
    robot, gains = robot or r0, gains or g0
    g = strategy_gains(strategy, gains)
    extra = repulsion_for(g, LINKS) if strategy == "repulsive" else None
    forces: list[float] = []
    for q0, direction in FREE_SPACE_MOVES:
        sc = free_space_scenario(q0, direction)
        loop = OperatorLoop(robot, g, sc, seed=0, record=False, extra_force=extra, **loop_timing())
        try:
            u = (math.cos(math.radians(direction)), math.sin(math.radians(direction)))
            acc, m = 0.0, 0
            while loop.k * loop.dt < FREE_SPACE_WINDOW[1]:
                loop.step()
                if loop.k * loop.dt >= FREE_SPACE_WINDOW[0]:
                    cf = loop.out.contact_force
                    acc += cf[0] * u[0] + cf[1] * u[1]
                    m += 1
            forces.append(acc / m)
        finally:
            loop.close()
    return sum(forces) / len(forces)
