"""Safety monitor (pure): the servo loop's own guard on the *measured* arm, at the plant rate.

It runs in the plant's process, every plant cycle, after the command watchdog and before the
plant steps, independent of the hand chain, the supervisors and the position controller (as a
robot's safety controller does its soft axis limiting). Each cycle it checks:

* the measured joint angles against the monitored bounds, and, while the enabling switch is
  held, ``|q2|`` against the monitored floor above ``kappa_min``
  (:class:`~services.common.limits.SafetyLimits`);
* the operator's push at the handle, as joint torques ``J^T F`` from the raw force sample,
  against what the servo holds without saturating (``servo_capacity``); a sample at or beyond
  the sensor's range, or not finite, counts as beyond it.

If one fails it stops the arm, stop category 1: the brakes engage where the arm is and the
motors hold that pose (a stiff PD, full torque at ``hold_deflection``) while the operator
pushes, so the holding capacity is motor and brake together; it says why, once, with the
figures. The stop is latched: it lets go only once the enabling switch has been released and
pressed again with the arm at rest. If the arm rests past a *setpoint* bound then (where the
servo would hold it from, so that the next push would add its whole give), that bound is in
*recovery* until the arm is back inside: its limit is where the arm rested (never moved out by
a later stop: a stubborn operator cannot ratchet the arm outwards stop by stop), the arm may be
guided back in, and any push outwards above ``RECOVERY_PUSH`` of what the servo holds, or any
motion out past that limit, stops it again at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from services.common.limits import RECOVERY_TOLERANCE, SafetyLimits
from services.common.robot import RobotConfig
from services.plant.watchdog import Actuation

#: rad/s: the arm counts as at rest below this joint speed (a re-press lets go only then).
REST_SPEED = 0.02
#: Fraction of the servo's capacity an outward push on a joint in recovery may reach.
RECOVERY_PUSH = 0.1
#: deg beyond the protected ranges a reading may be and still be plausible (a pose to hold)
PLAUSIBLE_SLACK_DEG = 5.0

Phase = Literal["armed", "stopped", "released", "handover"]


@dataclass(slots=True)
class Verdict:
    """One cycle's decision: the actuation to apply, whether the monitor holds the arm, and an
    Event line (``""``: none) with its figure ``value``."""

    act: Actuation
    stopped: bool
    event: str = ""
    value: float | None = None


@dataclass(frozen=True, slots=True)
class Bound:
    """One side of one joint, as an outward coordinate ``s = sign * q`` [rad] (joint 2's floor:
    ``s = -|q2|``, outwards towards q2 = 0): the monitored and the setpoint bound in it."""

    name: str
    joint: int
    sign: float  # +1 upper end, -1 lower end, 0 the elbow floor (outwards = towards q2 = 0)
    monitored: float
    setpoint: float

    def outward(self, q: tuple[float, float]) -> float:
        """How far out the arm is [rad] in this bound's coordinate."""
        return -abs(q[1]) if self.sign == 0 else self.sign * q[self.joint]

    def direction(self, q: tuple[float, float]) -> float:
        """+1 or -1: the joint direction that is outwards for this bound at ``q``."""
        if self.sign != 0:
            return self.sign
        return -1.0 if q[1] >= 0 else 1.0


#: The margin :func:`calm_force` keeps below the exact bound: far more than the rounding of
#: the push's joint torques (a few ulp), so a push it calls calm provably passes the torque check.
CALM_MARGIN = 0.99


def calm_force(lengths: tuple[float, float], capacity: tuple[float, ...]) -> float:
    """The handle force [N] below which no joint's push torque can exceed its servo capacity
    [N*m], at any pose and in any sensor frame (a rotation keeps ``|F|``): ``|tau_1| <= (l1 +
    l2) |F|`` and ``|tau_2| <= l2 |F|`` for link lengths ``lengths`` [m], with
    :data:`CALM_MARGIN` (0 if a capacity is not positive)."""
    l1, l2 = lengths
    levers = (l1 + l2, l2)
    if not all(c > 0 and math.isfinite(c) for c in capacity) or not all(x > 0 for x in levers):
        return 0.0
    return CALM_MARGIN * min(c / x for c, x in zip(capacity, levers, strict=True))


def _finite(v: float | None) -> float | None:
    """An Event's figure: None for a value no message can carry (NaN, inf, beyond 1e12)."""
    return v if v is not None and math.isfinite(v) and abs(v) <= 1e12 else None


class SafetyMonitor:
    """The monitor of a 2-joint planar arm; ``lengths`` [m], ``torque_max`` [N*m] per joint,
    ``force_range`` [N] per sensor axis."""

    @classmethod
    def for_robot(cls, limits: SafetyLimits, robot: RobotConfig) -> SafetyMonitor:
        """The monitor of ``robot`` (its link lengths, torque limits and force-sensor range)."""
        return cls(
            limits,
            (robot.links[0].length, robot.links[1].length),
            (robot.joints[0].motor.torque_max, robot.joints[1].motor.torque_max),
            robot.force_sensor.range,
        )

    def __init__(
        self,
        limits: SafetyLimits,
        lengths: tuple[float, float],
        torque_max: tuple[float, float],
        force_range: float,
    ) -> None:
        self.limits = limits
        self.l1, self.l2 = lengths
        self.tmax = torque_max
        self.force_range = force_range
        self.capacity = tuple(j.servo_capacity for j in limits.joints)
        self.hold_gains = tuple((j.hold_kp, j.hold_kd) for j in limits.joints)
        bounds = []
        for i in range(2):
            (mlo, mhi), (slo, shi) = limits.monitored[i], limits.setpoint[i]
            bounds.append(Bound(f"joint {i + 1} upper end", i, 1.0, mhi, shi))
            bounds.append(Bound(f"joint {i + 1} lower end", i, -1.0, -mlo, -slo))
        bounds.append(Bound("elbow floor (kappa_min)", 1, 0.0, -limits.monitored_floor, -limits.setpoint_floor))
        self.bounds = tuple(bounds)
        self.recovery: list[float | None] = [None] * len(bounds)  # per bound: where the arm rested (+ tolerance)
        slack = math.radians(PLAUSIBLE_SLACK_DEG)
        (lo1, hi1), (lo2, hi2) = limits.protected
        self._box = (lo1 - slack, hi1 + slack, lo2 - slack, hi2 + slack)  # a plausible reading [rad]
        # the monitored bounds as limits on q [rad]: q1, q2 in [lo, hi], |q2| >= floor
        (mlo1, mhi1), (mlo2, mhi2) = limits.monitored
        self._inside = (mlo1, mhi1, mlo2, mhi2, limits.monitored_floor)
        # [N^2]: see check(); of the capacities and lengths given here (fixed for the monitor's life)
        self._calm_force2 = calm_force(lengths, self.capacity) ** 2
        self.phase: Phase = "armed"
        self.cause = ""
        self.q_hold: tuple[float, float] | None = None  # where the motors hold the arm (None: brake only)
        self.stops = 0  # safety stops so far
        self._enabling_prev = False
        self._first = True  # no reading yet

    @property
    def stopped(self) -> bool:
        """The monitor holds the arm (a safety stop, not yet released by a fresh press)."""
        return self.phase in ("stopped", "released")

    def check(
        self,
        q: tuple[float, float],
        force_raw: tuple[float, float],
        qd: tuple[float, float] = (0.0, 0.0),
        guiding: bool = True,
    ) -> tuple[str, float | None]:
        """Why the arm must stop at measured ``q`` [rad], ``qd`` [rad/s] and raw sensor-frame
        force [N] ("" if it need not). The elbow floor (kappa) counts only while ``guiding`` (the
        enabling switch held): the singularity is a limit of hand guiding, not of a joint-space
        motion such as a replay, which may pass through the stretched arm."""
        fin = math.isfinite
        q1, q2 = q
        fx, fy = force_raw
        if not (fin(q1) and fin(q2) and fin(qd[0]) and fin(qd[1]) and fin(fx) and fin(fy)):
            return "measurement not finite", None
        blo1, bhi1, blo2, bhi2 = self._box  # _plausible(q), inline: every plant cycle
        if not (blo1 <= q1 <= bhi1 and blo2 <= q2 <= bhi2):
            return f"joint angles {q} rad: not a plausible reading (beyond the ranges and end stops)", None
        lo1, hi1, lo2, hi2, floor = self._inside
        rec = self.recovery
        quick = (  # no bound in recovery and the arm inside every monitored bound: the usual cycle
            rec.count(None) == len(rec) and lo1 <= q1 <= hi1 and lo2 <= q2 <= hi2 and (not guiding or abs(q2) >= floor)
        )
        if quick and fx * fx + fy * fy < self._calm_force2:
            # a push too weak to reach any joint's capacity on its longest lever (calm_force):
            # no torque check can fail, so the push's joint torques are not needed
            if max(abs(fx), abs(fy)) >= self.force_range:
                return f"handle force beyond the sensor's range ({max(abs(fx), abs(fy)):.0f} N)", math.hypot(fx, fy)
            return "", None
        tau = self.push_torque(q, force_raw)
        if not quick:
            why, value = self._past_bound(q, qd, tau, guiding)
            if why:
                return why, value
        if max(abs(fx), abs(fy)) >= self.force_range:
            return f"handle force beyond the sensor's range ({max(abs(fx), abs(fy)):.0f} N)", math.hypot(fx, fy)
        for i in range(2):
            if abs(tau[i]) > self.capacity[i]:
                return (
                    f"push of {abs(tau[i]):.1f} N*m on joint {i + 1} ({math.hypot(fx, fy):.0f} N at the handle) "
                    f"exceeds what its servo holds ({self.capacity[i]:.1f} N*m)",
                    abs(tau[i]),
                )
        return "", None

    def _past_bound(
        self, q: tuple[float, float], qd: tuple[float, float], tau: tuple[float, float], guiding: bool
    ) -> tuple[str, float | None]:
        """Why the arm must stop at a bound (past a monitored one, or pushed or moving out past
        one in recovery; ``tau``: the push's joint torques [N*m]), "" if at none."""
        for b, rec in zip(self.bounds, self.recovery, strict=True):
            if b.sign == 0 and not guiding:  # the kappa bound holds while guiding only
                continue
            s = b.outward(q)
            if rec is None:
                if s > b.monitored:
                    where = f"joint {b.joint + 1} at {math.degrees(q[b.joint]):.2f} deg"
                    return f"{b.name}: {where}, past its monitored bound", math.degrees(q[b.joint])
                continue
            d = b.direction(q)
            push = tau[b.joint] * d
            if push > RECOVERY_PUSH * self.capacity[b.joint]:
                return f"{b.name}: push of {push:.1f} N*m outwards while past the bound (recovery: only back in)", push
            if s > rec and qd[b.joint] * d > REST_SPEED:
                return (
                    f"{b.name}: joint {b.joint + 1} moving out past where it rested (recovery: only back in)",
                    math.degrees(q[b.joint]),
                )
        return "", None

    def push_torque(self, q: tuple[float, float], force_raw: tuple[float, float]) -> tuple[float, float]:
        """Joint torques [N*m] of the handle force ``force_raw`` [N] (sensor axes fixed to link 2)."""
        p = q[0] + q[1]
        c, s = math.cos(p), math.sin(p)
        fx = c * force_raw[0] - s * force_raw[1]
        fy = s * force_raw[0] + c * force_raw[1]
        s1, c1 = math.sin(q[0]), math.cos(q[0])
        l1, l2 = self.l1, self.l2
        t1 = (-l1 * s1 - l2 * s) * fx + (l1 * c1 + l2 * c) * fy
        t2 = -l2 * s * fx + l2 * c * fy
        return t1, t2

    def step(
        self,
        q: tuple[float, float],
        qd: tuple[float, float],
        force_raw: tuple[float, float],
        enabling: bool,
        act: Actuation,
        power: bool = True,
    ) -> Verdict:
        """The actuation for this cycle: ``act`` (what the command watchdog decided) while armed,
        else brake on and the motors holding the pose the arm stopped at; the motors only with
        ``power`` (False: the plant turned them off, a stale command or the pendant's stop, and
        that stands)."""
        pressed = enabling and not self._enabling_prev
        self._enabling_prev = enabling
        if self._first and self._plausible(q):  # a (re)started plant may find the arm
            self._first = False  # resting past a bound: it starts in recovery there, as after a stop
            self._relax(q)
        event, value = "", None
        if self.phase == "handover":  # released: braked until the servo's command has the motors on
            if not act.enable:
                return Verdict(Actuation(act.torque, False, True), False)
            self.phase = "armed"
        if self.phase == "armed":
            why, value = self.check(q, force_raw, qd, enabling)
            if not why:
                rec = self.recovery
                if rec.count(None) != len(rec):  # _tighten's own test, inline: every plant cycle
                    self._tighten(q)
                return Verdict(act, False)
            self.phase, self.cause, self.stops = "stopped", why, self.stops + 1
            self.q_hold = (q[0], q[1]) if self._plausible(q) else None
            event = f"safety stop: {why}: brake on, motors hold; release and press the enabling switch to guide again"
        elif self.phase == "stopped" and not enabling:
            self.phase = "released"
        elif self.phase == "released" and pressed:
            at_rest = all(math.isfinite(v) and abs(v) < REST_SPEED for v in qd)
            if at_rest and self._plausible(q):
                recovering = self._relax(q)
                why, value = self.check(q, force_raw, qd, enabling)
                if why:  # still pushed too hard, or past a bound: a new press is needed
                    self.phase = "stopped"
                    return Verdict(self._hold(q, qd, power), True, f"safety stop not released: {why}", _finite(value))
                self.phase, self.cause = "handover", ""
                note = "safety stop released by a fresh press of the enabling switch"
                if recovering:
                    note += f" (recovery, {', '.join(recovering)}: only back in)"
                return Verdict(Actuation(act.torque, act.enable, True), False, note, None)
        return Verdict(self._hold(q, qd, power), True, event, _finite(value))

    def _plausible(self, q: tuple[float, float]) -> bool:
        """A measured pose the hold may aim at: finite and within the ranges plus
        :data:`PLAUSIBLE_SLACK_DEG` (NaN fails every comparison)."""
        lo1, hi1, lo2, hi2 = self._box
        q1, q2 = q
        return lo1 <= q1 <= hi1 and lo2 <= q2 <= hi2

    def _hold(self, q: tuple[float, float], qd: tuple[float, float], power: bool) -> Actuation:
        """Brake on; the motors hold ``q_hold`` with ``power``, the hold pose known and the arm
        within a few hold deflections of it (else the brake alone: never a drive)."""
        if not power or self.q_hold is None:
            return Actuation((0.0, 0.0), False, True)
        torque = []
        for i in range(2):
            kp, kd = self.hold_gains[i]
            err = self.q_hold[i] - q[i]
            u = kp * err - kd * qd[i]
            if not (math.isfinite(u) and abs(err) * kp <= 4.0 * self.tmax[i]):
                u = 0.0
            torque.append(min(max(u, -self.tmax[i]), self.tmax[i]))
        return Actuation((torque[0], torque[1]), True, True)

    def _relax(self, q: tuple[float, float]) -> list[str]:
        """Start a recovery for each bound the arm rests past the setpoint bound of: its limit is
        where it is (plus a tolerance), and a later stop never moves it further out."""
        names = []
        for k, b in enumerate(self.bounds):
            s = b.outward(q)
            if s > b.setpoint:
                if self.recovery[k] is None:
                    self.recovery[k] = s + RECOVERY_TOLERANCE
                names.append(b.name)
        return names

    def _tighten(self, q: tuple[float, float]) -> None:
        """Move each recovery limit in with the arm; a bound is out of recovery once the arm is
        back inside its setpoint bound."""
        if self.recovery.count(None) == len(self.recovery):  # no bound in recovery: the usual cycle
            return
        for k, b in enumerate(self.bounds):
            rec = self.recovery[k]
            if rec is None:
                continue
            s = b.outward(q)
            self.recovery[k] = None if s <= b.setpoint else min(rec, s + RECOVERY_TOLERANCE)
