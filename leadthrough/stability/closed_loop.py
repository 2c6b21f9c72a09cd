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

Nothing here knows the linear models: the tests identify frequency responses and modes from
these runs and compare them with ``leadthrough/stability/coupled.py``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

import plant_fmu.plant as fmu_plant
from leadthrough.gains import Gains, safety_limits
from services.common.robot import PlanarArm, RobotConfig
from services.impedance.core import Impedance, ImpedanceInput
from services.plant.safety import SafetyMonitor
from services.plant.watchdog import Actuation
from services.position.core import PositionController, PositionInput, Reference
from services.sensor.core import ForceProcessor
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


class ClosedLoop:
    """The cores and the FMU wired with the system's timing (see the module docstring).

    ``rate`` [Hz]: plant rate; ``every``: plant periods per chain tick; ``takeover``: plant
    samples from a tick to the setpoint take-over (>= every); ``servo_delay`` [s] >= 0;
    ``overrides``: FMU parameters by name (e.g. ``joint1_coulomb``, ``hand_stiffness``);
    ``record`` False keeps no :class:`Log` (long Monte Carlo runs); ``extra_force`` (optional)
    maps the measured joint angles [rad] and the sensor core's base-frame force [N] to the
    force the impedance core gets [N] (a repulsive-force strategy, leadthrough/study).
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
    ) -> None:
        if takeover < every or every < 1 or servo_delay < 0:
            raise ValueError("need every >= 1, takeover >= every, servo_delay >= 0")
        self.dt = 1.0 / rate
        self.every = every
        self.t_c = every * self.dt
        self.takeover = takeover
        self.arm = PlanarArm(robot)
        self.plant = fmu_plant.ScaraFMU(robot, seed=seed, q0=q0, overrides=overrides)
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
        self._last_old = (0.0, 0.0)  # u_{k-n-1}: acted at the end of the previous period
        self._pending: deque[tuple[int, tuple[float, float], tuple[float, float], float]] = deque()
        self.out = self.plant.outputs()
        self.k = 0
        self.hand: fmu_plant.PlantInputs | None = None
        self.guiding = False
        self.log = Log()
        self.record = record
        self.extra_force = extra_force
        self.last_supervisor: SupervisorOutput | None = None  # the newest chain tick's

    def close(self) -> None:
        """Release the FMU."""
        self.plant.close()

    def __enter__(self) -> ClosedLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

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
        """One plant period. ``q_ref`` [rad] overrides the reference (servo runs without the chain)."""
        out = self.out
        t = self.k * self.dt
        if self.k % self.every == 0:
            self._chain_tick(t, out)
        while self._pending and self._pending[0][0] <= self.k:
            _, q_des, qd_des, t_s = self._pending.popleft()
            self.reference.take(t, q_des, qd_des, t_s)
        if q_ref is None:
            r, qd_r = self.reference.at(t)
            sp_time = t
        else:
            r, qd_r, sp_time = q_ref, (0.0, 0.0), t
        stopped = self.monitor is not None and self.monitor.stopped
        res = self.position.step(PositionInput(t, out.q, r, qd_r, sp_time, enable=not stopped), self.dt)
        if self.record:
            self.log.t.append(t)
            self.log.q.append(out.q)
            self.log.r.append((r[0], r[1]))
            self.log.torque.append((res.torque[0], res.torque[1]))
        self._torques.appendleft((res.torque[0], res.torque[1]))  # [u_k, u_{k-1}, ..., u_{k-n}]
        hand = self.hand or fmu_plant.PlantInputs()
        n, f = self._delay_n, self._delay_f
        u_new = self._torques[n]  # u_{k-n}: acts from t_k + f on
        brake = False
        if self.monitor is not None:  # after the servo, before the plant steps: as the plant node
            v = self.monitor.step(out.q, out.qd, out.force_sensor, hand.hand_engaged, Actuation(u_new, True, False))
            if v.event:
                self.safety_events.append((t, v.event))
            if v.stopped:
                u_new, brake = (v.act.torque[0], v.act.torque[1]), True
        if f > 1e-12:
            self.plant.step(f, _inputs(hand, self._last_old, brake))
            self.out = self.plant.step(self.dt - f, _inputs(hand, u_new, brake))
        else:
            self.out = self.plant.step(self.dt, _inputs(hand, u_new, brake))
        self._last_old = u_new
        self.k += 1

    def _chain_tick(self, t: float, out: fmu_plant.PlantOutputs) -> None:
        held = self.hand is not None and self.hand.hand_engaged
        f = self.sensor.step(out.force_sensor, out.q, self.t_c, held=held)
        if self.record:
            self.log.tick_t.append(t)
            self.log.tick_ee.append(out.ee)
            self.log.tick_force.append(out.contact_force)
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


def _inputs(hand: fmu_plant.PlantInputs, torque: tuple[float, float], brake: bool = False) -> fmu_plant.PlantInputs:
    return fmu_plant.PlantInputs(
        torque=torque,
        enable=True,
        brake=brake,
        hand_anchor=hand.hand_anchor,
        hand_velocity=hand.hand_velocity,
        hand_engaged=hand.hand_engaged,
    )
