"""The safety margins, derived from the robot file and the gains (``leadthrough check-limits``).

A limit on the setpoint is not a limit on the arm: the servo gives way past its setpoint under
the operator's push. This module derives, per joint, how far, and puts the layers of the safety
function that far apart. For one side of one joint (the *protected bound* ``b``: a joint range
end, or for joint 2 the elbow angle at ``kappa_min``)::

    setpoint bound  = b - margin          the impedance's hard layer keeps the setpoint here
    monitored bound = b - margin + watch  the safety monitor stops the arm if it passes this
    protected bound = b                   the arm never passes this (then the end stop's offset)

Three figures, from a one-joint model of the servo as it runs (the discrete PID of
:class:`~services.position.core.PositionController` at the plant rate, its torque limit, the
joint's viscous friction, the least and the largest inertia the joint sees over its range):

* ``servo_capacity`` [N*m]: the largest push torque under which the servo never saturates,
  also while it brakes the setpoint into the bound at ``brake_decel``:
  ``torque_max / peak_u - I_max * brake_decel``, where ``peak_u`` is the peak of the servo's
  torque per unit of a step push (its overshoot). The safety monitor stops the arm as soon as
  the push it measures at the handle (``J^T F``) exceeds this.
* ``deflection`` [rad]: the largest excursion past a held setpoint under any step or ramp push
  up to ``servo_capacity`` (with the braking disturbance): ``peak_e * torque_max / peak_u``.
* ``stop_travel`` [rad]: the largest excursion past the setpoint bound when a push above the
  servo's capacity, up to the *holding capacity* ``torque_max + brake_torque``, trips the
  monitor: the brakes engage and the motor holds (a stiff PD about the pose it stopped at,
  ``hold_deflection`` of travel for the full motor torque), simulated to rest.

``margin = max(deflection + watch, stop_travel) + recovery tolerance + 0.05 deg`` with ``watch``
the monitored bound's distance beyond the deflection and the recovery tolerance what the monitor
lets a joint go past where it rested after a stop. Above the holding capacity nothing the
controller commands can hold the arm (the brakes slip): that is the bound of the claim, and it
is printed with it.

Assumptions, said where they are used: the joints are treated one at a time (the coupling inertia
``M12`` moves with the other joint's acceleration, small while the arm is held); Coulomb
friction is left out (it only resists motion); a push is a step or a ramp (the operator's hand
through its spring), not a chattering torque.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from contracts.fields import NonNeg, Pos
from services.common.pid import JointGains
from services.common.robot import PlanarArm, RobotConfig


class SafetyConfig(BaseModel):
    """The hard layer and the safety monitor (``impedance.safety`` in the gains file).

    ``kappa_min``: the dexterity the arm never goes below; ``brake_decel`` [rad/s^2]: how hard
    the setpoint brakes into a bound; ``hold_deflection_deg``: the monitor's hold gives the full
    motor torque at this deflection; ``joint_margin_deg`` and ``kappa_margin_deg``: extra margin
    [deg] on top of the derived one; ``enabled``: the hard layer (and, on a simulated plant, the
    monitor) on; only the simulated baseline turns it off.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    enabled: bool = True
    kappa_min: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] = 0.025
    kappa_margin_deg: NonNeg = 0.0
    joint_margin_deg: NonNeg = 0.0
    brake_decel: Pos = 10.0
    hold_deflection_deg: Annotated[float, Field(gt=0, le=5, allow_inf_nan=False)] = 0.25


class ServoGainsView(BaseModel):
    """The part of the gains file's ``position`` section the limits depend on (the position
    controller validates the whole section)."""

    model_config = ConfigDict(extra="ignore", frozen=True)
    joints: list[JointGains] = Field(min_length=1)


class SafetySectionView(BaseModel):
    """The part of the gains file's ``impedance`` section the safety monitor needs."""

    model_config = ConfigDict(extra="ignore", frozen=True)
    safety: SafetyConfig = SafetyConfig()


#: Substeps per plant period of the one-joint model (0.2 ms at 1 kHz; 10 substeps change the
#: figures by < 0.01 deg and double the time).
SUBSTEPS = 5
#: s of plant time each case of the one-joint model runs (the servo settles within ~0.3 s; 1 s
#: gives the same figures).
HORIZON = 0.6
#: Ramp times [s] of the pushes besides the step.
RAMPS = (0.05, 0.2)
#: Number of push levels between the servo's capacity and the holding capacity.
LEVELS = 12
#: rad: how far past where it rested after a safety stop a joint may go in the monitor's
#: recovery (services/plant/safety.py), kept inside the margin.
RECOVERY_TOLERANCE = 0.002


@dataclass(frozen=True, slots=True)
class JointLimit:
    """The derived figures of one joint (SI units: N*m, rad, kg*m^2)."""

    joint: int
    inertia: tuple[float, float]  # least and largest inertia the joint sees [kg*m^2]
    torque_max: float
    brake_torque: float
    peak_u: float  # servo torque peak per unit step push [-]
    peak_e: float  # servo excursion peak per unit step push [rad/(N*m)]
    servo_capacity: float  # push torque the servo holds without saturating [N*m]
    hold_capacity: float  # push torque the brake and the motor hold together [N*m]
    deflection: float  # [rad]
    stop_travel: float  # [rad]
    watch: float  # [rad]: monitored bound beyond the largest deflection
    margin: float  # [rad]: setpoint bound inside the protected bound
    hold_kp: float  # [N*m/rad]
    hold_kd: float  # [N*m*s/rad]


@dataclass(frozen=True, slots=True)
class SafetyLimits:
    """The bounds of the hard layer and of the safety monitor [rad]: per joint (lo, hi) inside
    its range, and for joint 2 a floor on |q2| above the one at ``kappa_min`` (either elbow
    branch); the figures behind them."""

    joints: tuple[JointLimit, ...]
    protected: tuple[tuple[float, float], ...]  # the joint ranges
    setpoint: tuple[tuple[float, float], ...]
    monitored: tuple[tuple[float, float], ...]
    q2_kappa_min: float  # |q2| at kappa_min [rad]: the protected floor
    setpoint_floor: float  # |q2| the setpoint keeps [rad]
    monitored_floor: float  # |q2| below which the monitor stops the arm [rad]
    kappa_min: float
    lever: tuple[float, float]  # largest lever from each joint to the tool point [m]


class NoMarginError(ValueError):
    """The robot and gains leave no room for the derived margin inside a joint's range."""


def _servo_runs(
    inertia: np.ndarray,
    viscous: float,
    gains: tuple[float, float, float, float],
    torque_max: float,
    dt: float,
    push: np.ndarray,
    trip: float,
    hold: tuple[float, float],
    brake: tuple[float, float, float],
    decel: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Run the one-joint model for each case (the columns) and return the peak excursion [rad]
    and the peak servo torque [N*m] of each.

    ``push`` [N*m], shape (steps, cases): the push torque at each plant sample, held over the
    period; ``trip`` [N*m]: a sampled push above this engages the brakes and the hold (inf:
    never); ``hold``: kp, kd of the hold; ``brake``: stiffness, damping, slip torque; ``decel``
    [rad/s^2] per case: the setpoint's braking into the bound, as the disturbance ``I * decel``
    over the first 50 ms.
    """
    kp, ki, kd, tau_d = gains
    n, m = push.shape
    h = dt / SUBSTEPS
    q = np.zeros(m)
    qd = np.zeros(m)
    integ = np.zeros(m)
    dterm = np.zeros(m)
    e_prev = np.zeros(m)
    tripped = np.zeros(m, dtype=bool)
    q_hold = np.zeros(m)
    q_lock = np.zeros(m)
    peak_q = np.zeros(m)
    peak_u = np.zeros(m)
    kb, bb, tb = brake
    brake_steps = round(0.05 / dt)
    for k in range(n):
        tau_e = push[k]
        newly = ~tripped & (np.abs(tau_e) > trip)
        q_hold = np.where(newly, q, q_hold)
        q_lock = np.where(newly, q, q_lock)
        tripped |= newly
        # the servo: PositionController's law, setpoint 0 at rest
        e = -q
        d_new = (tau_d * dterm + kd * (e - e_prev)) / (tau_d + dt)
        u_noi = kp * e + d_new
        i_new = integ + ki * e * dt
        u = u_noi + i_new
        sat = np.abs(u) > torque_max
        keep = ~sat | ((u > torque_max) & (e < 0)) | ((u < -torque_max) & (e > 0))
        integ = np.where(keep, i_new, integ)
        dterm = d_new
        e_prev = e
        u_servo = np.clip(u_noi + integ, -torque_max, torque_max)
        u_hold = np.clip(hold[0] * (q_hold - q) - hold[1] * qd, -torque_max, torque_max)
        u = np.where(tripped, u_hold, u_servo)
        peak_u = np.maximum(peak_u, np.where(tripped, 0.0, np.abs(u_servo)))
        # the setpoint's braking loads the servo, not the hold (the setpoint no longer counts)
        dist = tau_e + np.where(tripped, 0.0, inertia * decel) if k < brake_steps else tau_e
        for _ in range(SUBSTEPS):
            tau_b = np.where(tripped, np.clip(-kb * (q - q_lock) - bb * qd, -tb, tb), 0.0)
            qdd = (u + dist + tau_b - viscous * qd) / inertia
            qd = qd + h * qdd
            q = q + h * qd
            slip = tripped & (kb * np.abs(q - q_lock) > tb)
            q_lock = np.where(slip, q - np.sign(q - q_lock) * tb / kb, q_lock)
            peak_q = np.maximum(peak_q, q)
    return peak_q, peak_u


def joint_inertia(arm: PlanarArm, joint: int) -> tuple[float, float]:
    """Least and largest inertia joint ``joint`` (0-based) sees over joint 2's range [kg*m^2]."""
    q2 = np.linspace(float(arm.q_min[1]), float(arm.q_max[1]), 361)
    diag = [float(arm.mass_matrix(np.array([0.0, a]))[joint, joint]) for a in q2]
    return min(diag), max(diag)


def derive_joint(
    robot: RobotConfig,
    joint: int,
    gains: tuple[float, float, float, float],
    plant_rate: float,
    brake_decel: float,
    hold_deflection: float,
) -> JointLimit:
    """The derived figures of joint ``joint`` (0-based); ``gains``: kp, ki, kd, tau_d of its servo."""
    arm = PlanarArm(robot)
    cfg = robot.joints[joint]
    dt = 1.0 / plant_rate
    i_lo, i_hi = joint_inertia(arm, joint)
    inertia = np.array([i_lo, i_hi])
    tm, tb = cfg.motor.torque_max, cfg.motor.brake_torque
    brake = (robot.brake.stiffness, robot.brake.damping, tb)
    kp_h = tm / hold_deflection
    kd_h = 2.0 * math.sqrt(kp_h * i_hi)
    hold = (kp_h, kd_h)
    n = round(HORIZON / dt)
    t = np.arange(n) * dt
    # unit step push, servo unsaturated: its torque and excursion per N*m
    unit = np.ones((n, 2))
    pe, pu = _servo_runs(inertia, cfg.friction.viscous, gains, 1e9, dt, unit, math.inf, hold, brake, np.zeros(2))
    peak_e, peak_u = float(pe.max()), float(max(pu.max(), 1.0))
    capacity = tm / peak_u - i_hi * brake_decel
    if capacity <= 0:
        raise NoMarginError(
            f"joint {joint + 1}: braking the setpoint at {brake_decel:g} rad/s^2 takes the whole servo "
            f"torque ({tm:g} N*m): no push could be held; lower impedance.safety.brake_decel"
        )
    deflection = peak_e * tm / peak_u
    # pushes above the capacity up to the holding capacity: steps and ramps, with the trip
    hold_cap = tm + tb
    levels = np.linspace(capacity * 1.001, hold_cap * 0.995, LEVELS) if hold_cap > capacity else np.array([])
    shapes = [np.minimum(t / r, 1.0) for r in RAMPS] + [np.ones(n)]
    cases = [s * lv for lv in levels for s in shapes]
    travel = 0.0
    if cases:
        push = np.repeat(np.stack(cases, axis=1), 2, axis=1)
        inert = np.tile(inertia, len(cases))
        decel = np.full(push.shape[1], brake_decel)
        pq, _ = _servo_runs(inert, cfg.friction.viscous, gains, tm, dt, push, capacity, hold, brake, decel)
        travel = float(pq.max())
    watch = 0.25 * deflection + math.radians(0.05)
    margin = max(deflection + watch, travel) + RECOVERY_TOLERANCE + math.radians(0.05)
    return JointLimit(
        joint=joint,
        inertia=(i_lo, i_hi),
        torque_max=tm,
        brake_torque=tb,
        peak_u=peak_u,
        peak_e=peak_e,
        servo_capacity=capacity,
        hold_capacity=hold_cap,
        deflection=deflection,
        stop_travel=travel,
        watch=watch,
        margin=margin,
        hold_kp=kp_h,
        hold_kd=kd_h,
    )


def limits_for(
    robot: RobotConfig, servo: Sequence[JointGains], plant_rate: float, safety: SafetyConfig
) -> SafetyLimits:
    """The safety limits for a robot file, its servo gains, the plant rate [Hz] and the safety
    settings, with the extra margins of ``safety`` on top of the derived ones."""
    lim = derive(
        robot,
        tuple((g.kp, g.ki, g.kd, g.tau_d) for g in servo),
        plant_rate,
        safety.kappa_min,
        safety.brake_decel,
        math.radians(safety.hold_deflection_deg),
    )
    jm, km = math.radians(safety.joint_margin_deg), math.radians(safety.kappa_margin_deg)
    if jm == 0.0 and km == 0.0:
        return lim
    setp = tuple((lo + jm, hi - jm) for lo, hi in lim.setpoint)
    floor = lim.setpoint_floor + km
    if not (all(lo < hi for lo, hi in setp) and floor < setp[1][1]):
        raise NoMarginError("the extra margins (joint_margin_deg, kappa_margin_deg) leave no room in a joint range")
    return dataclasses.replace(lim, setpoint=setp, setpoint_floor=floor)


#: Derived limits by their inputs: every core of a process (and every study run) shares them.
_CACHE: dict[tuple[object, ...], SafetyLimits] = {}


def derive(
    robot: RobotConfig,
    servo_gains: tuple[tuple[float, float, float, float], ...],
    plant_rate: float,
    kappa_min: float,
    brake_decel: float,
    hold_deflection: float,
) -> SafetyLimits:
    """The safety limits of ``robot`` under ``servo_gains`` (kp, ki, kd, tau_d per joint) at
    ``plant_rate`` [Hz]; raises :class:`NoMarginError` with one line when no margin fits.
    Cached by the inputs (the derivation takes ~0.5 s)."""
    gains = tuple(servo_gains)
    key = (robot.model_dump_json(), gains, plant_rate, kappa_min, brake_decel, hold_deflection)
    found = _CACHE.get(key)
    if found is None:
        if robot.dof != 2 or len(gains) != 2:
            raise NoMarginError(f"robot {robot.name}: the safety limits are derived for 2-joint planar arms")
        joints = tuple(derive_joint(robot, i, gains[i], plant_rate, brake_decel, hold_deflection) for i in range(2))
        found = _CACHE[key] = assemble(robot, joints, kappa_min)
    return found


def assemble(robot: RobotConfig, joints: tuple[JointLimit, ...], kappa_min: float) -> SafetyLimits:
    """The bounds from each joint's figures (:func:`derive_joint`): the setpoint bound ``margin``
    inside the protected one, the monitored bound ``deflection + watch`` beyond the setpoint bound."""
    arm = PlanarArm(robot)
    q2k = arm.q2_at_kappa(kappa_min)
    box = ((float(arm.q_min[0]), float(arm.q_max[0])), (float(arm.q_min[1]), float(arm.q_max[1])))
    for (lo, hi), j in zip(box, joints, strict=True):
        if lo + j.margin >= hi - j.margin or (j.joint == 1 and q2k + j.margin >= hi - j.margin):
            raise NoMarginError(
                f"joint {j.joint + 1}: the derived margin {math.degrees(j.margin):.2f} deg leaves no room in "
                f"[{math.degrees(max(lo, q2k) if j.joint else lo):.1f}, {math.degrees(hi):.1f}] deg (servo "
                f"deflection {math.degrees(j.deflection):.2f} deg, stop travel {math.degrees(j.stop_travel):.2f} deg)"
            )
    m = [j.margin for j in joints]
    w = [j.margin - j.deflection - j.watch for j in joints]
    l1, l2 = arm.lengths[0], arm.lengths[1]
    return SafetyLimits(
        joints=joints,
        protected=box,
        setpoint=tuple((lo + mi, hi - mi) for (lo, hi), mi in zip(box, m, strict=True)),
        monitored=tuple((lo + wi, hi - wi) for (lo, hi), wi in zip(box, w, strict=True)),
        q2_kappa_min=q2k,
        setpoint_floor=q2k + m[1],
        monitored_floor=q2k + w[1],
        kappa_min=kappa_min,
        lever=(l1 + l2, l2),
    )
