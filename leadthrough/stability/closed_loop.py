"""Closed-loop runs of the real cores against the ScaraPlant FMU, in process (no Zenoh): the validation data.

One :class:`ClosedLoop` is the system with the timing its nodes give it in lockstep:

* servo, every plant period ``T``: the plant's outputs at ``t_k`` go to the position core
  (:class:`~services.position.core.PositionController`), whose torque the plant holds over
  ``[t_k + servo_delay, t_{k+1} + servo_delay)`` (the plant node applies command k over the
  step that follows state k: ``servo_delay = 0``; a positive value emulates a drive that
  applies it later, split into FMU steps at that instant);
* hand chain, every ``N`` plant periods: the encoder angles and the raw force at the tick go
  to the sensor core (:class:`~services.sensor.core.ForceProcessor`, ``dt = T_c``), the
  supervisor and the impedance core (``dt = T_c``); the setpoint, for time ``t_j + T_c``, is
  taken over by :class:`~services.position.core.Reference` ``takeover`` plant samples after the
  tick, and the position core follows ``Reference.at(t)`` every plant period.

With ``watchdog`` the position side is the position loop's (``services/position/loop.py``):
the setpoints drive through the link watchdog's :class:`~services.position.core.GuidingLatch`
(tiers from the gains' ``position.tiers()``), the reference extrapolates at most
``setpoint_timeout``, the command's ``brake`` and ``holding`` flags act on the plant and are
echoed in the next state, and each sensor sample says ``engaged`` as the sensor node does
(the applied command enabled, not braked, not holding). Before :meth:`ClosedLoop.grip` the
chain sends ``idle`` setpoints (the enabling switch released), as the impedance node does.
A :class:`Stall` of the hand chain can then be injected (the hold/resume check,
:func:`hold_resume_runs`).

Nothing here knows the linear models: the tests identify frequency responses and modes from
these runs and compare them with ``leadthrough/stability/coupled.py``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

import plant_fmu.plant as fmu_plant
from leadthrough.gains import Gains, safety_limits
from services.common.robot import PlanarArm, RobotConfig, fk2
from services.impedance.core import Impedance, ImpedanceInput
from services.plant.safety import SafetyMonitor
from services.plant.watchdog import Actuation
from services.position.core import Gate, GuidingLatch, PositionController, PositionInput, PositionOutput, Reference
from services.sensor.core import ForceOutput, ForceProcessor
from services.supervisor.core import Supervisor, SupervisorOutput

FloatArray = NDArray[np.float64]


@dataclass
class Log:
    """Samples of a run: plant-rate ``t``, encoder ``q``, reference ``r``, torque; chain-rate tick data."""

    t: list[float] = field(default_factory=list)
    q: list[tuple[float, float]] = field(default_factory=list)
    r: list[tuple[float, float]] = field(default_factory=list)
    torque: list[tuple[float, float]] = field(default_factory=list)
    tick_t: list[float] = field(default_factory=list)
    tick_ee: list[tuple[float, float]] = field(default_factory=list)
    tick_force: list[tuple[float, float]] = field(default_factory=list)

    def array(self, name: str) -> FloatArray:
        """A logged series as an array (n,) or (n, 2)."""
        return np.asarray(getattr(self, name), dtype=float)


@dataclass(frozen=True, slots=True)
class Stall:
    """The hand chain stalls from plant time ``t0`` [s] for ``duration`` [s] (chain ticks in
    ``[t0, t0 + duration)``); no setpoint of those ticks reaches the position side.

    ``process``: the impedance process stops. The sensor (and the supervisor) keep running, so
    samples queue up; the stall catches the impedance between reading the sample of the first
    tick in the window and publishing its setpoint, so that setpoint (computed from a
    measurement before any hold) is published when the process runs again, at the first tick
    after the window, and then the impedance computes from that tick's sample, the newest (its
    ``t - t_prev`` beyond ``force_timeout`` restarts it from the measured pose). ``link``: the
    setpoints are lost between the impedance and the position side; every core runs on.
    """

    t0: float
    duration: float
    kind: Literal["process", "link"] = "process"

    def covers(self, t: float) -> bool:
        """Whether the chain tick at ``t`` [s] is within the stall."""
        return self.t0 - 1e-9 <= t < self.t0 + self.duration - 1e-9


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A hand-chain setpoint as the position side gets it: ``q_des`` [rad], ``qd_des`` [rad/s]
    for its ``time`` [s], computed from the sample measured at ``source_time`` [s], whose
    ``engaged`` flag said whether the plant applied a command that neither braked nor held."""

    q_des: tuple[float, float]
    qd_des: tuple[float, float]
    time: float
    source_time: float
    mode: Literal["idle", "guiding"]
    engaged: bool


@dataclass
class Snapshot:
    """A :class:`ClosedLoop`'s whole state (the FMU's and the cores'), for :meth:`ClosedLoop.restore`."""

    fmu: Any
    cores: dict[str, Any]


class ClosedLoop:
    """The cores and the FMU wired with the system's timing (see the module docstring).

    ``rate`` [Hz]: plant rate; ``every``: plant periods per chain tick; ``takeover``: plant
    samples from a tick to the setpoint take-over (>= every); ``servo_delay`` [s] >= 0;
    ``overrides``: FMU parameters by name (e.g. ``joint1_coulomb``, ``hand_stiffness``);
    ``record`` False keeps no :class:`Log` (long Monte Carlo runs); ``extra_force`` (optional)
    maps the measured joint angles [rad] and the sensor core's base-frame force [N] to the
    force the impedance core gets [N] (a repulsive-force strategy, leadthrough/study);
    ``watchdog``: the position side with the link watchdog (module docstring; needs
    ``servo_delay`` 0, the plant node's timing); ``shared_fmu``: take the FMU from this
    process's :func:`~plant_fmu.plant.shared_library` (many short runs) instead of extracting
    and loading it anew.
    """

    def __init__(
        self,
        robot: RobotConfig,
        gains: Gains,
        q0: tuple[float, float],
        *,
        rate: float = 1000.0,
        every: int = 5,
        takeover: int = 5,
        servo_delay: float = 0.0,
        overrides: dict[str, float] | None = None,
        seed: int = 0,
        record: bool = True,
        extra_force: Callable[[tuple[float, float], tuple[float, float]], tuple[float, float]] | None = None,
        watchdog: bool = False,
        shared_fmu: bool = False,
    ) -> None:
        if takeover < every or every < 1 or servo_delay < 0:
            raise ValueError("need every >= 1, takeover >= every, servo_delay >= 0")
        if watchdog and servo_delay > 0:
            raise ValueError("the watchdog path has the plant node's timing: servo_delay 0")
        self.dt = 1.0 / rate
        self.every = every
        self.t_c = every * self.dt
        self.takeover = takeover
        self.arm = PlanarArm(robot)
        library = fmu_plant.shared_library() if shared_fmu else None
        self.plant = fmu_plant.ScaraFMU(robot, seed=seed, q0=q0, overrides=overrides, library=library)
        self.sensor = ForceProcessor(gains.sensor, robot.force_sensor.range)
        self.supervisor = Supervisor(gains.supervisor, (self.arm.lengths[0], self.arm.lengths[1]))
        self.limits = safety_limits(robot, gains, rate)
        self.impedance = Impedance.for_arm(gains.impedance, self.arm, self.limits)
        self.monitor: SafetyMonitor | None = None  # the plant's safety monitor, as the plant node runs it
        if gains.impedance.safety.enabled:
            self.monitor = SafetyMonitor.for_robot(self.limits, robot)
        self.safety_events: list[tuple[float, str]] = []  # (plant time [s], the monitor's Event line)
        self.position = PositionController(gains.position, tuple(j.motor.torque_max for j in robot.joints))
        self.reference = Reference(2, blend=self.t_c, horizon=4 * self.t_c)
        self.reference.take(0.0, q0, (0.0, 0.0), 0.0)
        n = math.floor(servo_delay / self.dt + 1e-9)
        self._delay_n, self._delay_f = n, servo_delay - n * self.dt
        self._torques: deque[tuple[float, float]] = deque([(0.0, 0.0)] * (n + 1), maxlen=n + 1)
        self._last_old: tuple[float, ...] = (0.0, 0.0)  # u_{k-n-1}: acted at the end of the previous period
        self._servo_in = PositionInput(0.0, q0, q0, (0.0, 0.0), -1.0)  # reused every plant period
        self._pending: deque[tuple[int, tuple[float, float], tuple[float, float], float]] = deque()
        self.out = self.plant.outputs()
        self.k = 0
        self.hand: fmu_plant.PlantInputs | None = None
        self.guiding = False
        self.log = Log()
        self.record = record
        self.extra_force = extra_force
        self.last_supervisor: SupervisorOutput | None = None  # the newest chain tick's
        self.watchdog = watchdog
        if watchdog:
            pos = gains.position
            self.latch = GuidingLatch(pos.tiers(), pos.resume_tolerance)
            self.reference = Reference(2, blend=self.t_c, horizon=pos.setpoint_timeout)  # inactive: braked
            self.stall: Stall | None = None
            self.gate = Gate(False, True)  # the newest cycle's
            self.current: Setpoint | None = None  # the setpoint the reference follows
            self.seen = -1.0  # plant time [s] it came
            self.target: tuple[float, float] = q0  # what the PID held or followed this cycle [rad]
            self.holding = False  # this cycle's command says holding
            self.watchdog_events: list[tuple[float, str]] = []  # (plant time [s], the latch's Event line)
            self._queue: deque[tuple[int, Setpoint]] = deque()  # (plant sample it is taken over, setpoint)
            self._applied = (False, True, False)  # enable, brake, holding the plant applied: starts braked
            self._held_at: tuple[float, float] | None = None  # the pose the PID holds [rad]
            self._stopped = False  # the safety monitor's stop, last cycle
            self._in_flight: Setpoint | None = None  # a process stall's unpublished setpoint
            self._caught = False  # a process stall has caught its first tick

    def close(self) -> None:
        """Release the FMU."""
        self.plant.close()

    def __enter__(self) -> ClosedLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def snapshot(self) -> Snapshot:
        """The whole loop's state now: the FMU's and a copy of the cores' and the log's."""
        cores = copy.deepcopy({k: v for k, v in self.__dict__.items() if k != "plant"})
        return Snapshot(self.plant.get_state(), cores)

    def restore(self, snap: Snapshot) -> None:
        """Go back to ``snap`` (taken by :meth:`snapshot` of this loop); it stays usable."""
        self.plant.set_state(snap.fmu)
        self.__dict__.update(copy.deepcopy(snap.cores))

    # ------------------------------------------------------------------ the loop
    def tare(self) -> None:
        """Run with the hand off the handle until the sensor core has its bias (chain ticks only)."""
        for _ in range(100_000):
            if self.sensor.tared:
                return
            self.step()
        raise RuntimeError("the sensor did not tare")

    def grip(self, stiffness_anchor: tuple[float, float] | None = None) -> None:
        """The operator grips the handle with the hand anchor at ``stiffness_anchor`` [m] (default: the tool point)."""
        anchor = stiffness_anchor if stiffness_anchor is not None else self.out.ee
        self.hand = fmu_plant.PlantInputs(hand_anchor=anchor, hand_engaged=True)
        self.guiding = True
        self.impedance.reset()

    def move_anchor(self, anchor: tuple[float, float]) -> None:
        """Step the hand anchor to ``anchor`` [m] (base frame)."""
        self.hand = fmu_plant.PlantInputs(hand_anchor=anchor, hand_engaged=True)

    def step(self, q_ref: tuple[float, float] | None = None) -> None:
        """One plant period. ``q_ref`` [rad] overrides the reference (servo runs without the chain;
        not with ``watchdog``)."""
        # every plant period of every study run comes through here: the attributes it reads
        # are bound to locals once and the servo's input is one reused PositionInput
        out = self.out
        k = self.k
        t = k * self.dt
        if k % self.every == 0:
            self._chain_tick(t, out)
        enable, brake = True, False
        monitor = self.monitor
        r: tuple[float, ...]
        if self.watchdog:
            res, enable, brake = self._watched_servo(t, out)
            r = self.target
        else:
            pending = self._pending
            while pending and pending[0][0] <= k:
                _, q_des, qd_des, t_s = pending.popleft()
                self.reference.take(t, q_des, qd_des, t_s)
            if q_ref is None:
                r, qd_r = self.reference.at(t)
                sp_time = t
            else:
                r, qd_r, sp_time = q_ref, (0.0, 0.0), t
            inp = self._servo_in  # the controller keeps no reference to its input
            inp.t, inp.q, inp.q_des, inp.qd_des, inp.setpoint_time = t, out.q, r, qd_r, sp_time
            inp.enable = not (monitor is not None and monitor.stopped)
            res = self.position.step(inp, self.dt)
        if self.record:
            self.log.t.append(t)
            self.log.q.append(out.q)
            self.log.r.append((r[0], r[1]))
            self.log.torque.append((res.torque[0], res.torque[1]))
        torque = res.torque
        n, f = self._delay_n, self._delay_f
        u_new: tuple[float, ...]
        if n == 0:  # no whole period of delay: u_k acts from t_k + f on
            u_new = torque
        else:
            self._torques.appendleft((torque[0], torque[1]))  # [u_k, u_{k-1}, ..., u_{k-n}]
            u_new = self._torques[n]  # u_{k-n}: acts from t_k + f on
        hand = self.hand if self.hand is not None else _NO_HAND
        if monitor is not None:  # after the servo, before the plant steps: as the plant node
            v = monitor.step(out.q, out.qd, out.force_sensor, hand.hand_engaged, Actuation(u_new, enable, brake))
            if v.event:
                self.safety_events.append((t, v.event))
            if self.watchdog:  # what the monitor lets through, as the plant node applies it
                u_new, enable, brake = (v.act.torque[0], v.act.torque[1]), v.act.enable, v.act.brake
            elif v.stopped:
                u_new, brake = (v.act.torque[0], v.act.torque[1]), True
        if self.watchdog:
            self._applied = (enable, brake, self.holding)  # the next state echoes it
        if f > 1e-12:  # the torque changes within the period: two FMU steps (both with the motors on)
            self.plant.drive(f, self._last_old, True, brake, hand)
            self.out = self.plant.drive(self.dt - f, u_new, True, brake, hand)
        else:
            self.out = self.plant.drive(self.dt, u_new, enable, brake, hand)
        self._last_old = u_new
        self.k = k + 1

    def _watched_servo(self, t: float, out: fmu_plant.PlantOutputs) -> tuple[PositionOutput, bool, bool]:
        """The position loop's cycle (services/position/loop.py ``PositionLoop.step``) for the
        hand chain: the newest due setpoint through the latch; the output, enable and brake."""
        due = None
        while self._queue and self._queue[0][0] <= self.k:  # the newest due one is taken over
            due = self._queue.popleft()[1]
        ref = self.reference
        if due is not None:
            if due.mode == "idle":
                ref.reset()
            else:
                ref.take(t, due.q_des, due.qd_des, due.time)
            self.current, self.seen = due, t
        c = self.current
        stopped = self.monitor is not None and self.monitor.stopped
        if stopped and not self._stopped:  # the plant's monitor stopped the arm
            self.latch.hold("safety stop")
        self._stopped = stopped
        q = (out.q[0], out.q[1])
        if c is None:
            gate = self.latch.step(t, q, None, -1.0, q, self.seen, None)
        else:
            gate = self.latch.step(t, q, c.mode, c.source_time, c.q_des, self.seen, c.time)
        self.gate = gate
        if gate.event:
            self.watchdog_events.append((t, gate.event))
        if not gate.follow:
            ref.reset()
        drive = c is not None and c.mode != "idle" and ref.active
        if drive and c is not None:
            r, qd_r = ref.at(t)
            sp_time = c.time
        else:
            r, qd_r, sp_time = q, (0.0, 0.0), -1.0
        enable = not (gate.brake or stopped)
        res = self.position.step(PositionInput(t, q, r, qd_r, sp_time, enable=enable), self.dt)
        # the PID's target: the pose where it went stale while it holds (PositionController)
        if res.holding and self._held_at is None:
            self._held_at = q
        elif not res.holding:
            self._held_at = None
        self.target = self._held_at if self._held_at is not None else (r[0], r[1])
        self.holding = (drive and res.holding) or gate.hold or gate.brake
        return res, enable, gate.brake

    def _chain_tick(self, t: float, out: fmu_plant.PlantOutputs) -> None:
        held = self.hand is not None and self.hand.hand_engaged
        f = self.sensor.step(out.force_sensor, out.q, self.t_c, held=held)
        if self.record:
            self.log.tick_t.append(t)
            self.log.tick_ee.append(out.ee)
            self.log.tick_force.append(out.contact_force)
        if self.watchdog:
            self._watched_tick(t, out, f, held)
            return
        if not self.guiding:
            return
        sup = self.supervisor.step(out.q, t)
        self.last_supervisor = sup
        q = (out.q[0], out.q[1])
        force = f.force if self.extra_force is None or not f.valid else self.extra_force(q, f.force)
        res = self.impedance.step(
            ImpedanceInput(
                t,
                q,
                force,
                f.valid,
                t,
                sup.b_c,
                (sup.b_j[0], sup.b_j[1]),
                t,
                engaged=self.monitor is None or not self.monitor.stopped,
                enabling=held,
            ),
            self.t_c,
        )
        self._pending.append((self.k + self.takeover, res.q_des, res.qd_des, t + self.t_c))

    def engaged(self) -> bool:
        """The sensor node's rule for the state now: the plant applied a command that enabled the
        motors, did not brake and did not hold (``applied.holding``, the previous command's)."""
        enable, brake, holding = self._applied
        return enable and not brake and not holding

    def _watched_tick(self, t: float, out: fmu_plant.PlantOutputs, f: ForceOutput, held: bool) -> None:
        """The chain tick at ``t`` [s] as the nodes run it, the stall included."""
        sample_engaged = self.engaged()
        sup = self.supervisor.step(out.q, t) if self.guiding else None  # its own process: never stalled here
        self.last_supervisor = sup
        stall = self.stall
        stalled = stall is not None and stall.covers(t)
        if stalled and stall is not None and stall.kind == "process":
            if not self._caught:  # caught between reading this sample and publishing its setpoint
                self._caught = True
                self._in_flight = self._setpoint(t, out, f, held, sup, sample_engaged)
            return
        self._caught = False  # a later stall catches its own tick
        if self._in_flight is not None:  # the process runs again: the setpoint it held goes out first
            self._queue.append((self.k + self.takeover - self.every, self._in_flight))
            self._in_flight = None
        sp = self._setpoint(t, out, f, held, sup, sample_engaged)
        if not stalled:  # a link stall loses it
            self._queue.append((self.k + self.takeover, sp))

    def _setpoint(
        self,
        t: float,
        out: fmu_plant.PlantOutputs,
        f: ForceOutput,
        held: bool,
        sup: SupervisorOutput | None,
        engaged: bool,
    ) -> Setpoint:
        """The impedance node's setpoint from the sample at ``t`` [s]: ``idle`` at the measured pose
        before the grip, else the impedance core's step (not engaged: it follows the measured pose)."""
        q = (out.q[0], out.q[1])
        if not self.guiding or sup is None:
            return Setpoint(q, (0.0, 0.0), t + self.t_c, t, "idle", engaged)
        force = f.force if self.extra_force is None or not f.valid else self.extra_force(q, f.force)
        b_j = (sup.b_j[0], sup.b_j[1])
        res = self.impedance.step(
            ImpedanceInput(t, q, force, f.valid, t, sup.b_c, b_j, t, engaged=engaged, enabling=held), self.t_c
        )
        return Setpoint(res.q_des, res.qd_des, t + self.t_c, t, "guiding", engaged)


#: The plant's hand input while nobody grips the handle.
_NO_HAND = fmu_plant.PlantInputs()


# ---------------------------------------------------------------------- the hold/resume runs


@dataclass(frozen=True, slots=True)
class HoldScenario:
    """Stalls of the hand chain while the operator guides steadily (:func:`hold_resume_runs`).

    The arm starts at ``q0`` [rad]; the operator's hand (the FMU's spring-damper ``hands``:
    ``(K_h [N/m], B_h [N*s/m])`` each) grips the handle and moves along ``heading`` [rad, base
    frame], reaching ``speed`` [m/s] over ``ramp`` [s] (a raised cosine) and keeping it for
    ``cruise`` [s]; then the chain stalls for each of ``stalls`` [s], each ``kind`` of
    :class:`Stall`, and the run goes on for ``settle`` [s] after guiding resumes.
    """

    q0: tuple[float, float]
    heading: float
    speeds: tuple[float, ...]
    stalls: tuple[float, ...]
    kinds: tuple[Literal["process", "link"], ...]
    hands: tuple[tuple[float, float], ...]
    ramp: float = 0.2
    cruise: float = 0.6
    settle: float = 0.3


@dataclass(frozen=True, slots=True)
class HoldRun:
    """What one stall gave (SI units; tool quantities at the tool point, base frame).

    The case: ``kind`` and length ``stall`` [s] of the :class:`Stall`, the hand's ``speed``
    [m/s], ``stiffness`` [N/m] and ``damping`` [N*s/m]; before the stall, the hand force's mean
    ``force_steady`` [N] and the tool's mean speed ``speed_steady`` [m/s] (over 50 ms).

    What happened: ``resumed`` (guiding resumed by itself), ``braked`` (the latch braked),
    ``safety_stop`` (the plant's safety monitor stopped the arm); ``hold`` [s] from the hold to
    the resume (or the brake; 0 if it never held). At the resume: ``jump`` [m], how far from
    the measured pose the reference starts, ``|fk(r(t+)) - fk(q(t))|``; ``target_step`` [m],
    how far the servo's target moves, from the pose it held, ``|fk(r(t+)) - fk(r(t-))|`` (the
    hand pushes the held arm off that pose: the servo error the resume lets go of);
    ``held_source``, the setpoint guiding resumed from answered a sample taken while the plant
    applied the hold (``engaged`` False), so the impedance had re-anchored on the held pose.
    From the resume for ``settle``: ``speed_max`` [m/s], the tool's fastest; ``force_peak`` [N],
    the hand force's largest.
    """

    kind: str
    stall: float
    speed: float
    stiffness: float
    damping: float
    force_steady: float
    speed_steady: float
    resumed: bool = False
    braked: bool = False
    safety_stop: bool = False
    hold: float = 0.0
    jump: float = 0.0
    target_step: float = 0.0
    held_source: bool = False
    speed_max: float = 0.0
    force_peak: float = 0.0

    @property
    def overshoot(self) -> float:
        """The hand force's overshoot after the resume, relative to its steady value [-]."""
        return (self.force_peak - self.force_steady) / self.force_steady if self.force_steady > 0 else math.inf


def _hand_at(
    anchor0: tuple[float, float], heading: float, speed: float, ramp: float, tau: float
) -> fmu_plant.PlantInputs:
    """The hand ``tau`` [s] after it started from ``anchor0`` [m]: a raised-cosine ramp to ``speed`` [m/s]."""
    if tau < ramp:
        s = speed * (tau / 2 - ramp / (2 * math.pi) * math.sin(math.pi * tau / ramp))
        v = speed * (1 - math.cos(math.pi * tau / ramp)) / 2
    else:
        s, v = speed * (tau - ramp / 2), speed
    c, n = math.cos(heading), math.sin(heading)
    return fmu_plant.PlantInputs(
        hand_anchor=(anchor0[0] + c * s, anchor0[1] + n * s), hand_velocity=(c * v, n * v), hand_engaged=True
    )


def hold_resume_runs(
    robot: RobotConfig, gains: Gains, sc: HoldScenario, *, rate: float, every: int, takeover: int
) -> list[HoldRun]:
    """Every stall of ``sc`` with the chain timing ``rate`` [Hz], ``every``, ``takeover`` (as
    :class:`ClosedLoop`): per hand, one FMU instance, tared and gripped once; per speed, the
    run up to the stall once; per stall, that state restored (:meth:`ClosedLoop.snapshot`)."""
    runs: list[HoldRun] = []
    l1, l2 = robot.links[0].length, robot.links[1].length
    give_up = gains.position.brake_after + sc.settle  # s after the stall: a run that neither resumes nor brakes
    for k_h, b_h in sc.hands:
        overrides = {"hand_stiffness": k_h, "hand_damping": b_h}
        kw: dict[str, Any] = {"rate": rate, "every": every, "takeover": takeover, "record": False}
        with ClosedLoop(robot, gains, sc.q0, overrides=overrides, watchdog=True, **kw) as cl:
            cl.tare()
            cl.grip()
            assert cl.hand is not None
            anchor0, k0 = cl.hand.hand_anchor, cl.k
            gripped = cl.snapshot()
            for speed in sc.speeds:
                cl.restore(gripped)
                k_stall = k0 + math.ceil((sc.ramp + sc.cruise) / cl.dt / cl.every) * cl.every  # on a chain tick
                window = max(round(0.05 / cl.dt), 1)  # the last 50 ms before the stall: steady values
                forces: list[float] = []
                ee0 = cl.out.ee
                while cl.k < k_stall:
                    cl.hand = _hand_at(anchor0, sc.heading, speed, sc.ramp, (cl.k - k0) * cl.dt)
                    if cl.k == k_stall - window:
                        ee0 = cl.out.ee
                    cl.step()
                    if cl.k > k_stall - window:
                        forces.append(math.hypot(*cl.out.contact_force))
                f_steady = sum(forces) / len(forces)
                v_steady = math.dist(cl.out.ee, ee0) / (window * cl.dt)
                cruising = cl.snapshot()
                t0 = k_stall * cl.dt
                for kind in sc.kinds:
                    for d in sc.stalls:
                        cl.restore(cruising)
                        cl.stall = Stall(t0, d, kind)
                        case = HoldRun(kind, d, speed, k_h, b_h, f_steady, v_steady)
                        runs.append(_stall_run(cl, case, anchor0, k0, sc, t0 + d + give_up, (l1, l2)))
    return runs


def _stall_run(
    cl: ClosedLoop,
    case: HoldRun,
    anchor0: tuple[float, float],
    k0: int,
    sc: HoldScenario,
    t_end: float,
    lengths: tuple[float, float],
) -> HoldRun:
    """Run ``cl`` through the stall of ``case`` until ``settle`` after the resume (or a brake, or
    ``t_end`` [s]); ``case`` with what happened (:class:`HoldRun`)."""
    l1, l2 = lengths
    t_hold = t_resume = t_brake = math.nan
    fig: dict[str, Any] = {}
    v_max = f_peak = 0.0
    stopped = False
    while True:
        t = cl.k * cl.dt
        if t >= t_end or t >= t_resume + sc.settle or t >= t_brake + cl.t_c:
            break
        cl.hand = _hand_at(anchor0, sc.heading, case.speed, sc.ramp, (cl.k - k0) * cl.dt)
        before, r_before, out = cl.latch.phase, cl.target, cl.out
        cl.step()
        phase = cl.latch.phase
        stopped = stopped or (cl.monitor is not None and cl.monitor.stopped)
        if phase == "holding" and math.isnan(t_hold):
            t_hold = t
        if cl.gate.brake and math.isnan(t_brake):
            t_brake = t
        if before == "holding" and phase == "guiding" and math.isnan(t_resume):
            t_resume = t
            x_new = fk2(*cl.target, l1, l2)
            fig["jump"] = math.dist(x_new, fk2(*out.q, l1, l2))
            fig["target_step"] = math.dist(x_new, fk2(*r_before, l1, l2))
            fig["held_source"] = cl.current is not None and not cl.current.engaged
        if not math.isnan(t_resume):
            v_max = max(v_max, math.dist(cl.out.ee, out.ee) / cl.dt)
            f_peak = max(f_peak, math.hypot(*cl.out.contact_force))
    resumed, braked = not math.isnan(t_resume), not math.isnan(t_brake)
    end = t_resume if resumed else (t_brake if braked else t_end)
    hold = end - t_hold if not math.isnan(t_hold) else 0.0
    return dataclasses.replace(
        case,
        resumed=resumed,
        braked=braked,
        safety_stop=stopped,
        hold=hold,
        speed_max=v_max,
        force_peak=f_peak,
        **fig,
    )
