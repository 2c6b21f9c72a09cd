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
from leadthrough.study.strategies import Repulsion, Strategy, strategy_gains, strategy_repulsion
from services.common.deploy import load_deploy
from services.common.robot import RobotConfig, fk2, kappa2, load_robot
from services.operator.core import Move, Operator, Phase, Scenario

FREE_SPACE_SPEED = 0.1  # m/s
#: Plant-time window [s] of the free-space moves in which the hand cruises and the arm has settled
#: to its speed (grip at 0.4 s, 0.2 s ramp, 0.6 s settling; the 0.15 m move brakes from 1.9 s on).
FREE_SPACE_WINDOW = (1.2, 1.85)


class OperatorLoop(ClosedLoop):
    """The closed loop with the simulated operator's core driving the hand (see the module
    docstring); the FMU comes from the process's shared library unless ``shared_fmu=False``."""

    def __init__(self, robot: RobotConfig, gains: Gains, sc: Scenario, **kw: Any) -> None:
        assert sc.q0_deg is not None
        q0 = (math.radians(sc.q0_deg[0]), math.radians(sc.q0_deg[1]))
        super().__init__(robot, gains, q0, **{"shared_fmu": True, **kw})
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
class Continuous:
    """A run's continuous outcomes (see the fields of the same names in :class:`RunOutcome`)."""

    reach_mm: float = 0.0
    zone_time: float = 0.0
    past_edge_time: float = 0.0
    work_j: float = 0.0
    impulse_ns: float = 0.0
    quasi_static_force: float = 0.0
    task_time: float = 0.0
    warned: bool = False
    over_reduced_time: float = 0.0
    guiding_time: float = 0.0
    peak_speed: float = 0.0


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
    group: str = "main"  # the task set the run belongs to (set by the runner)
    task: str = "push"
    reach_mm: float = 0.0  # closest approach of the tool to full reach, min(l1 + l2 - |x|) [mm]
    zone_time: float = 0.0  # s inside a critical zone (kappa below its upper band or a joint past its zone start)
    past_edge_time: float = 0.0  # s past a critical end (kappa below its lower band or a joint past its zone end)
    work_j: float = 0.0  # the operator's work on the arm, integral of F_contact . v_tool dt [J]
    impulse_ns: float = 0.0  # integral of |F_contact| dt [N*s]
    quasi_static_force: float = 0.0  # largest 0.5 s moving average of |F_contact| [N]
    task_time: float = 0.0  # s from the grip to the end of the push (reaction, give-up, end) or task (arrival)
    warned: bool = False  # the strategy raised resistance at some step (damping or a repulsive force)
    over_reduced_time: float = 0.0  # s of guiding with the tool faster than the reduced speed (0.25 m/s)
    guiding_time: float = 0.0  # s of guiding: gripped, not braked
    peak_speed: float = 0.0  # largest tool speed [m/s]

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
        continuous: Continuous | None = None,
    ) -> RunOutcome:
        """The outcome from a run's extremes, judged and rounded the one way the study does (the
        in-process run and its repeat on the distributed system must agree): ``max_abs`` and
        ``ends`` [rad], ``peak_force`` [N], ``time`` [s]; ``continuous``: the continuous outcomes
        (zero when not measured)."""
        c = continuous or Continuous()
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
            task=s.task,
            reach_mm=round(c.reach_mm, 4),
            zone_time=round(c.zone_time, 3),
            past_edge_time=round(c.past_edge_time, 3),
            work_j=round(c.work_j, 5),
            impulse_ns=round(c.impulse_ns, 4),
            quasi_static_force=round(c.quasi_static_force, 4),
            task_time=round(c.task_time, 3),
            warned=c.warned,
            over_reduced_time=round(c.over_reduced_time, 3),
            guiding_time=round(c.guiding_time, 3),
            peak_speed=round(c.peak_speed, 5),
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
    s: OperatorSample,
    strategy: Strategy,
    robot: RobotConfig | None = None,
    gains: Gains | None = None,
    repulsion: Repulsion | None = None,
) -> OperatorLoop:
    """The closed loop for operator ``s`` under ``strategy`` (defaults: the shipped robot and gains;
    the strategy's own repulsive force unless ``repulsion`` is given)."""
    if robot is None or gains is None:
        r0, g0 = _defaults()
        robot, gains = robot or r0, gains or g0
    g = strategy_gains(strategy, gains)
    extra = repulsion if repulsion is not None else strategy_repulsion(strategy, g, LINKS)
    overrides = {"hand_stiffness": s.grip_stiffness, "hand_damping": s.grip_damping}
    return OperatorLoop(
        robot, g, scenario(s), seed=s.fmu_seed, overrides=overrides, record=False, extra_force=extra, **loop_timing()
    )


REDUCED_SPEED = 0.25  # m/s, ISO 10218-1's reduced hand-guiding speed at the tool
QUASI_STATIC_WINDOW = 0.5  # s, the moving average of the quasi-static force (ISO/TS 15066)


@dataclass(frozen=True)
class _Edges:
    """|q| thresholds [rad] of the zones, the critical ends and the warning region, per run."""

    zone: tuple[float, float, float]  # |q2| below, |q1| above, |q2| above: in a critical zone
    past: tuple[float, float, float]  # ... past a critical end
    repulse: tuple[float, float, float] | None  # ... inside the repulsive force's region (None: no force)


def _edges(gains: Gains, loop: OperatorLoop, repulsion: Repulsion | None) -> _Edges:
    lo_k, hi_k = gains.supervisor.kappa_bands()
    z1, z2 = loop._zone_starts
    e1, e2 = (math.radians(a) for a in gains.supervisor.zone_ends_deg())
    rep = None
    if repulsion is not None:
        (r1, _), (r2, _) = repulsion.joint_zones
        rep = (loop.arm.q2_at_kappa(repulsion.kappa_band[1]), r1, r2)
    at = loop.arm.q2_at_kappa
    return _Edges((at(hi_k), z1, z2), (at(lo_k), e1, e2), rep)


def run_one(
    s: OperatorSample,
    strategy: Strategy,
    robot: RobotConfig | None = None,
    gains: Gains | None = None,
    repulsion: Repulsion | None = None,
) -> RunOutcome:
    """Play operator ``s`` under ``strategy`` and measure the outcome (``repulsion`` replaces the
    strategy's own repulsive force). A push ends when the operator has finished it (backed off,
    given up or at its end, the hand at rest); an approach task when the operator has arrived
    and held still, or backed off and paused."""
    r0, g0 = _defaults()
    gains = gains or g0
    kappa_low = gains.supervisor.kappa_bands()[0]
    ends = tuple(math.radians(a) for a in gains.supervisor.zone_ends_deg())
    loop = make_loop(s, strategy, robot or r0, gains, repulsion)
    try:
        m = _Meter(loop, _edges(gains, loop, loop.extra_force if isinstance(loop.extra_force, Repulsion) else None))
        m.run(s.task == "approach")
        l1, l2 = LINKS
        # kappa(|q2|) rises on [0, 90 deg] and falls on [90, 180 deg]: its least value over the run
        # is at the smallest or the largest |q2| reached; the reach is least at the smallest |q2|
        min_kappa = min(kappa2(m.lo2, l1, l2), kappa2(m.hi2, l1, l2))
        reach = l1 + l2 - math.sqrt(l1 * l1 + l2 * l2 + 2 * l1 * l2 * math.cos(m.lo2))
        op = loop.operator
        return RunOutcome.measured(
            s,
            strategy,
            min_kappa=min_kappa,
            max_abs=(m.max_q1, m.hi2),
            peak_force=math.sqrt(m.peak2),
            end_stop=m.end_stop,
            reacted=bool(op.reactions),
            time=loop.k * loop.dt,
            kappa_low=kappa_low,
            ends=ends,
            unprompted=loop.unprompted,
            kappa_min=gains.impedance.safety.kappa_min,
            safety_stops=loop.monitor.stops if loop.monitor is not None else 0,
            to_end=(m.to_end1, m.to_end2),
            continuous=m.continuous(max(reach, 0.0) * 1000.0),
        )
    finally:
        loop.close()


class _Meter:
    """The extremes and integrals of one run, taken every plant step (plain floats)."""

    def __init__(self, loop: OperatorLoop, edges: _Edges) -> None:
        self.loop, self.edges = loop, edges
        self.lo2, self.hi2, self.max_q1 = math.inf, 0.0, 0.0  # extremes of |q2|, |q1| [rad]
        self.to_end1 = self.to_end2 = math.inf  # closest approach to each range end [rad]
        self.peak2 = 0.0  # squared peak hand force [N^2]
        self.end_stop = False
        self.zone_time = self.past_time = self.work = self.impulse = self.qs_peak = 0.0
        self.guiding_time = self.over_time = self.peak_v2 = 0.0
        self.warned = False
        self.t_grip = self.t_react = self.t_end = -1.0
        self.approach = False

    def run(self, approach: bool) -> None:
        """Step the loop until the push (``approach``: the task) is over or the run's time is up."""
        loop, op, dt = self.loop, self.loop.operator, self.loop.dt
        self.approach = approach
        n_max = round((op.sc.duration or 10.0) / dt)
        r1, r2 = robot_limits(loop)
        zq2, zq1, zq2b = self.edges.zone
        pq2, pq1, pq2b = self.edges.past
        rep = self.edges.repulse
        sup_on = loop.impedance.cfg.supervisor_enabled
        win = max(1, round(QUASI_STATIC_WINDOW / dt))
        ring, i_ring, acc = [0.0] * win, 0, 0.0  # |F| over the last window [N], its running sum
        px, py = loop.out.ee
        pfx, pfy = loop.out.contact_force
        v_red2 = (REDUCED_SPEED * dt) ** 2  # squared step length at the reduced speed [m^2]
        for _ in range(n_max):
            loop.step()
            out = loop.out
            q1, q2 = abs(out.q[0]), abs(out.q[1])
            self._extremes(q1, q2, r1, r2)
            if q2 < zq2 or q1 > zq1 or q2 > zq2b:
                self.zone_time += dt
                if q2 < pq2 or q1 > pq1 or q2 > pq2b:
                    self.past_time += dt
            fx, fy = out.contact_force
            f2 = fx * fx + fy * fy
            if f2 > self.peak2:
                self.peak2 = f2
            fm = math.sqrt(f2)
            self.impulse += fm * dt
            acc += fm - ring[i_ring]
            ring[i_ring] = fm
            i_ring = i_ring + 1 if i_ring + 1 < win else 0
            if acc > self.qs_peak:
                self.qs_peak = acc
            x, y = out.ee
            dx, dy = x - px, y - py
            self.work += 0.5 * ((fx + pfx) * dx + (fy + pfy) * dy)
            px, py, pfx, pfy = x, y, fx, fy
            d2 = dx * dx + dy * dy
            if d2 > self.peak_v2:
                self.peak_v2 = d2
            hand = loop.hand
            if hand is not None and hand.hand_engaged and not out.brake_engaged:
                self.guiding_time += dt
                if d2 > v_red2:
                    self.over_time += dt
            if out.end_stop[0] or out.end_stop[1]:
                self.end_stop = True
            if not self.warned:
                sup = loop.last_supervisor
                damped = sup_on and sup is not None and (sup.b_c > 0 or sup.b_j[0] > 0 or sup.b_j[1] > 0)
                self.warned = damped or (rep is not None and (q2 < rep[0] or q1 > rep[1] or q2 > rep[2]))
            if self._over(op, approach, loop.k * dt):
                break
        self.t_end = loop.k * dt
        self.qs_peak /= win

    def _extremes(self, q1: float, q2: float, r1: float, r2: float) -> None:
        if q1 > self.max_q1:
            self.max_q1 = q1
        if q2 < self.lo2:
            self.lo2 = q2
        if q2 > self.hi2:
            self.hi2 = q2
        if r1 - q1 < self.to_end1:
            self.to_end1 = r1 - q1
        if r2 - q2 < self.to_end2:
            self.to_end2 = r2 - q2

    def _over(self, op: Operator, approach: bool, t: float) -> bool:
        """Note the grip and the first reaction; True once the push (or the task) is over."""
        if self.t_grip < 0 and op.phase is not Phase.WAIT:
            self.t_grip = t
        if self.t_react < 0 and op.reactions:
            self.t_react = t
        if approach:  # arrived and held still (or backed off and paused): the next move has begun
            return op.move_index >= 1
        return op.move_index >= 1 or (op.move_index == 0 and op.phase is Phase.PAUSE)

    def continuous(self, reach_mm: float) -> Continuous:
        """The continuous outcomes (the closest approach to full reach ``reach_mm`` [mm] given)."""
        dt = self.loop.dt
        end = self.t_react if self.t_react >= 0 and not self.approach else self.t_end
        return Continuous(
            reach_mm=reach_mm,
            zone_time=self.zone_time,
            past_edge_time=self.past_time,
            work_j=self.work,
            impulse_ns=self.impulse,
            quasi_static_force=self.qs_peak,
            task_time=max(end - self.t_grip, 0.0) if self.t_grip >= 0 else 0.0,
            warned=self.warned,
            over_reduced_time=self.over_time,
            guiding_time=self.guiding_time,
            peak_speed=math.sqrt(self.peak_v2) / dt,
        )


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
    extra = strategy_repulsion(strategy, g, LINKS)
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
