"""Position controller core: per-joint PID with filtered derivative (the "industrial controller").

Per joint ``i``, each cycle of length ``dt`` [s]::

    e      = q_des - q                                     [rad]
    D      = (tau_d D- + kd (e - e-)) / (tau_d + dt)       backward-Euler filtered derivative
    I     += ki e dt      (only while unsaturated or unwinding: conditional anti-windup)
    tau    = sat(kp e + I + D + ff_v qd_des + ff_a qdd_des, +-torque_max)   [N*m]

``kd s / (tau_d s + 1)`` is the derivative with its filter; the stability check models exactly
this discrete law. The joint velocity estimate is the encoder difference through a first-order
filter (``velocity_filter_tau``), reported for logging.

Fail safe: a setpoint older than ``setpoint_timeout`` [s] is replaced by "hold the measured
position at the moment it went stale, zero velocity"; a non-finite or out-of-range input
(``dt`` outside (0, 1] s, |q| beyond ANGLE_MAX) or a non-finite output gives zero torque with
``enable`` off and ``fault`` set. :class:`GuidingLatch` decides when hand-guiding setpoints
may drive at all (the tiered link watchdog, :class:`LinkTiers`): late setpoints hold the arm
and guiding resumes by itself without a jump; after the hand chain is lost (a cut link, a
stalled or restarted service) the arm is braked until the enabling switch has been released
and pressed again.
:class:`ReplayBound` refuses a replay setpoint more than a joint-speed-limited step from the
measured pose (whoever holds the replay's certificate cannot make the arm jump).
Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field

from contracts.fields import ANGLE_MAX, JOINT_SPEED_MAX, TIME_MAX, Pos
from services.common.pid import JointGains

__all__ = [
    "Gate",
    "GuidingLatch",
    "JointGains",
    "LinkTiers",
    "PositionConfig",
    "PositionController",
    "PositionInput",
    "Reference",
    "ReplayBound",
]

#: rad/s: the fastest a replay may move a joint unless the gains file's
#: ``position.joint_speed_max`` says otherwise; above the tracking trajectory's peak (350 deg/s,
#: 6.1 rad/s) with room for a taught path played faster.
JOINT_SPEED_LIMIT = 10.0


class PositionConfig(BaseModel):
    """Position loop settings shared by all joints."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    joints: list[JointGains] = Field(min_length=1)
    velocity_filter_tau: Pos = 0.002
    setpoint_timeout: Pos = 0.050  # s past a setpoint's own time: the reference extrapolates no further
    # the link watchdog's tiers (LinkTiers; deploy/gains.yaml says why each time)
    hold_after: Pos = 0.030  # s since the newest hand-chain setpoint came: late, hold the arm
    brake_after: Pos = 0.100  # s since it came, or of a hold: lost, brake
    holds_max: int = Field(default=3, ge=1, le=1000)  # holds within holds_window: lost, brake
    holds_window: Pos = 2.0  # s
    link_max_lag: Pos = 0.1  # s: a setpoint answering an older measurement is no heartbeat either
    resume_tolerance: Pos = 0.001  # rad: guiding starts only this close to the measured pose
    # rad/s per joint: the fastest a replay setpoint may ask a joint to move (None: JOINT_SPEED_LIMIT)
    joint_speed_max: list[Pos] | None = Field(default=None, min_length=1)
    replay_tolerance: Pos = 0.01  # rad: a replay setpoint may be this much more than its step from the pose

    def tiers(self) -> LinkTiers:
        """The link watchdog's tiers of these settings."""
        return LinkTiers(
            hold_after=self.hold_after,
            brake_after=self.brake_after,
            horizon=self.setpoint_timeout,
            max_lag=self.link_max_lag,
            holds_max=self.holds_max,
            holds_window=self.holds_window,
        )

    def speed_limits(self) -> tuple[float, ...]:
        """The joint speed limit of each joint [rad/s]."""
        if self.joint_speed_max is not None:
            return tuple(self.joint_speed_max)
        return (JOINT_SPEED_LIMIT,) * len(self.joints)


@dataclass(slots=True)
class PositionInput:
    """t [s]; q measured [rad]; q_des [rad], qd_des [rad/s] and setpoint_time [s] (< 0: none yet)."""

    t: float
    q: tuple[float, ...]
    q_des: tuple[float, ...]
    qd_des: tuple[float, ...]
    setpoint_time: float
    enable: bool = True


class Reference:
    """The servo-rate joint reference [rad] reconstructed from a slower setpoint stream.

    A setpoint says where the arm should be at its time ``t_s`` (``q_des``) and how fast it moves
    there (``qd_des``). Until the next one takes over, the reference extrapolates along that
    velocity, ``r(t) = q_des + qd_des (t - t_s)``, for at most ``horizon`` [s] past ``t_s`` (then
    it stops there; a setpoint that old is stale anyway). When a new setpoint takes over at
    time ``t_n``, the old reference and the new one differ by a little (the velocity changed
    within the step: about ``a T^2`` for acceleration ``a`` and chain period ``T``); that offset
    is blended out linearly over ``blend`` [s], so the reference is continuous: no steps.
    """

    def __init__(self, n: int, blend: float, horizon: float) -> None:
        if not (blend >= 0 and math.isfinite(blend) and horizon > 0 and math.isfinite(horizon)):
            raise ValueError(f"blend must be >= 0 and horizon > 0 s, got {blend}, {horizon}")
        self.n = n
        self.blend = blend
        self.horizon = horizon
        self.reset()

    def reset(self) -> None:
        """Forget the setpoint: :attr:`active` is False until the next :meth:`take`."""
        self.active = False
        self._q: tuple[float, ...] = (0.0,) * self.n
        self._qd: tuple[float, ...] = (0.0,) * self.n
        self._ts = 0.0
        self._off: tuple[float, ...] = (0.0,) * self.n
        self._tn = 0.0

    def take(self, t: float, q_des: tuple[float, ...], qd_des: tuple[float, ...], t_s: float) -> None:
        """A new setpoint (for time ``t_s`` [s]) takes over at plant time ``t`` [s]."""
        if self.active:
            old, _ = self.at(t)
            new = self._extrapolate(q_des, qd_des, t_s, t)
            self._off = tuple(a - b for a, b in zip(old, new, strict=True))
        else:
            self._off = (0.0,) * self.n
        self._q, self._qd, self._ts, self._tn = tuple(q_des), tuple(qd_des), t_s, t
        self.active = True

    def _extrapolate(self, q: tuple[float, ...], qd: tuple[float, ...], t_s: float, t: float) -> tuple[float, ...]:
        h = min(t - t_s, self.horizon)
        return tuple(a + b * h for a, b in zip(q, qd, strict=True))

    def at(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Reference position [rad] and velocity [rad/s] at plant time ``t`` [s]."""
        if self.n == 2:
            return self._at2(t)
        return self._at_n(t)

    def _at_n(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """:meth:`at` for any number of joints (the rule :meth:`_at2` unrolls)."""
        r = self._extrapolate(self._q, self._qd, self._ts, t)
        qd = self._qd if t - self._ts < self.horizon else (0.0,) * self.n
        left = 1.0 - (t - self._tn) / self.blend if self.blend > 0 else 0.0
        if left <= 0.0:
            return r, qd
        left = min(left, 1.0)
        rate = 1.0 / self.blend
        return (
            tuple(a + o * left for a, o in zip(r, self._off, strict=True)),
            tuple(v - o * rate for v, o in zip(qd, self._off, strict=True)),
        )

    def _at2(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """:meth:`at` for two joints, the servo's every cycle: the same operations in the same
        order, unrolled (``min(x, c)`` is ``x`` unless ``c < x``, NaN included)."""
        q, qd = self._q, self._qd
        h = t - self._ts
        if self.horizon < h:
            h = self.horizon
        r0, r1 = q[0] + qd[0] * h, q[1] + qd[1] * h
        if not t - self._ts < self.horizon:
            qd = (0.0, 0.0)
        blend = self.blend
        left = 1.0 - (t - self._tn) / blend if blend > 0 else 0.0
        if left <= 0.0:
            return (r0, r1), qd
        if left > 1.0:
            left = 1.0
        rate = 1.0 / blend
        o0, o1 = self._off
        return (r0 + o0 * left, r1 + o1 * left), (qd[0] - o0 * rate, qd[1] - o1 * rate)


#: Who may drive the position controller, by setpoint mode: higher wins.
MODE_RANK: dict[str, int] = {"idle": 0, "guiding": 1, "hold": 2, "replay": 2}


class SetpointArbiter:
    """Who drives the position controller, decided in one place by the setpoint's mode.

    A replay (modes ``replay`` and ``hold``) wins over hand guiding while its setpoints keep
    coming, up to ``holdoff`` [s] of plant time after its newest one; otherwise guiding
    setpoints drive; ``idle`` means nobody drives, so the controller holds the arm.
    """

    def __init__(self, holdoff: float) -> None:
        self.holdoff = holdoff
        self.reset()

    def reset(self) -> None:
        """Forget any replay (a new run: plant time begins again)."""
        self.replay_until = -math.inf

    def note(self, mode: str, t: float) -> None:
        """A setpoint of ``mode`` for plant time ``t`` [s] arrived."""
        if MODE_RANK[mode] == 2:
            self.replay_until = max(self.replay_until, t + self.holdoff)

    def admits(self, mode: str, t: float) -> bool:
        """May a setpoint of ``mode`` drive at plant time ``t`` [s]?"""
        return MODE_RANK[mode] == 2 or t > self.replay_until

    @staticmethod
    def prefer(new: str, old: str) -> bool:
        """Does a setpoint of mode ``new`` replace one of mode ``old`` for the same cycle?"""
        return MODE_RANK[new] >= MODE_RANK[old]


@dataclass(frozen=True, slots=True)
class Refusal:
    """Why :class:`ReplayBound` refused a setpoint: on ``joint`` (0-based) it asks ``off``
    [rad] from the measured pose (or a speed of ``off`` [rad/s] when ``speed``), ``allowed``
    at most; ``dt`` [s] the time its step was allowed for."""

    joint: int
    off: float
    allowed: float
    dt: float
    speed: bool = False

    def text(self) -> str:
        """One line for an Event."""
        if self.speed:
            return f"asks joint {self.joint + 1} for {self.off:.3g} rad/s, limit {self.allowed:.3g} rad/s"
        return (
            f"{self.off * 1e3:.1f} mrad from the measured pose on joint {self.joint + 1}, allowed "
            f"{self.allowed * 1e3:.1f} mrad in {self.dt * 1e3:.1f} ms"
        )


class ReplayBound:
    """A replay setpoint drives only a small step from the measured pose.

    A replay (modes ``replay`` and ``hold``) wins over guiding and is followed unbraked, so a
    setpoint far from the arm would drive it there at full torque. One is accepted only if on
    every joint ``i`` its velocity ``|qd_des_i| <= v_i`` and the reference it gives now,
    ``q_des_i + qd_des_i h`` (``h``: the time since the setpoint's own time, ``0..horizon``),
    is within ``v_i dt + tolerance`` of the measured ``q_i``. ``v_i`` [rad/s] is the joint
    speed limit, ``tolerance`` [rad] the servo's tracking error, ``dt`` [s] the plant time since
    the last accepted setpoint's time, at most ``horizon`` (a longer silence allows no longer
    step), and ``period`` for the first one of a replay (after :meth:`reset`, and after a
    refusal: the arm was held meanwhile, so waiting never buys a longer step). Inputs are
    checked before the arithmetic; a NaN is refused.
    """

    def __init__(self, speed_max: Sequence[float], tolerance: float, period: float, horizon: float) -> None:
        vals = (*speed_max, tolerance, period, horizon)
        if not speed_max or not all(x > 0 and math.isfinite(x) for x in vals) or period > horizon:
            raise ValueError(f"speed limits, tolerance, period <= horizon must be finite and > 0: {vals}")
        self.speed_max = tuple(speed_max)
        self.tolerance = tolerance
        self.period = period
        self.horizon = horizon
        self.reset()

    def reset(self) -> None:
        """Forget the last accepted setpoint: the next one is a replay's first."""
        self.last: float | None = None  # time [s] of the last accepted setpoint

    def check(
        self, t: float, q: Sequence[float], q_des: Sequence[float], qd_des: Sequence[float], t_s: float
    ) -> Refusal | None:
        """None if the setpoint (``q_des`` [rad], ``qd_des`` [rad/s] for time ``t_s`` [s]) may
        drive at plant time ``t`` [s] with the arm measured at ``q`` [rad] (it is then the last
        accepted), else why not."""
        n = len(self.speed_max)
        if not (len(q) == len(q_des) == len(qd_des) == n):
            raise ValueError(f"q, q_des and qd_des must have {n} entries")
        why = self._why(t, q, q_des, qd_des, t_s)
        self.last = t_s if why is None else None
        return why

    def _why(
        self, t: float, q: Sequence[float], q_des: Sequence[float], qd_des: Sequence[float], t_s: float
    ) -> Refusal | None:
        if not (abs(t) <= TIME_MAX and abs(t_s) <= TIME_MAX):
            return Refusal(0, math.nan, 0.0, 0.0)
        dt = self.period if self.last is None else min(max(t_s - self.last, 0.0), self.horizon)
        h = min(max(t - t_s, 0.0), self.horizon)
        for i, v in enumerate(self.speed_max):
            if not (abs(qd_des[i]) <= v):  # also NaN
                return Refusal(i, abs(qd_des[i]), v, dt, speed=True)
            if not (abs(q_des[i]) <= ANGLE_MAX and abs(q[i]) <= ANGLE_MAX):
                return Refusal(i, math.nan, 0.0, dt)
            off = abs(q_des[i] + qd_des[i] * h - q[i])
            allowed = v * dt + self.tolerance
            if not (off <= allowed):
                return Refusal(i, off, allowed, dt)
        return None


#: How the link watchdog's Event lines begin, so a recording's holds and brakes can be counted:
#: the arm held at the measured pose (late setpoints), a hold ended, the arm braked (lost).
HOLD, RESUMED, BRAKE = "hold: ", "resumed: ", "brake: "


@dataclass(frozen=True, slots=True)
class LinkTiers:
    """The link watchdog's tiers [s] (``deploy/gains.yaml`` ``position:`` says why each time).

    *Late* (the arm is held at the measured pose, guiding resumes by itself): no new hand-chain
    setpoint for ``hold_after``, or the newest more than ``horizon`` past its own time (the
    reference would extrapolate it too far). *Lost* (brake, guiding again only after a fresh
    press of the enabling switch): no new setpoint for ``brake_after``, a hold not resumed
    within ``brake_after``, more than ``holds_max`` holds within ``holds_window``, or a
    setpoint answering a measurement more than ``max_lag`` old.
    """

    hold_after: float = 0.030
    brake_after: float = 0.100
    horizon: float = 0.050
    max_lag: float = 0.1
    holds_max: int = 3
    holds_window: float = 2.0

    def __post_init__(self) -> None:
        times = (self.hold_after, self.brake_after, self.horizon, self.max_lag, self.holds_window)
        if not all(math.isfinite(x) and x > 0 for x in times) or self.holds_max < 1:
            raise ValueError(f"link tiers must be finite and > 0 (holds_max >= 1): {self}")
        if not self.hold_after < self.brake_after:
            raise ValueError(f"hold_after ({self.hold_after} s) must be less than brake_after ({self.brake_after} s)")


@dataclass(slots=True)
class Gate:
    """What :class:`GuidingLatch` allows for one cycle: may the setpoint drive (``follow``), is
    the arm to be braked (torque off, brake on), is it held at the measured pose (``hold``: the
    late tier), and the Event line to publish ("" for none) with its figure ``value``: the
    newest setpoint's age [s] when the chain is late or lost, how far a guiding setpoint
    starts from the measured pose [rad] when it is refused or resumes, a hold's length [s]."""

    follow: bool
    brake: bool
    event: str = ""
    value: float | None = None
    hold: bool = False


class GuidingLatch:
    """Hand-guiding setpoints drive the arm only from a fresh press of the enabling switch, and
    a late or lost hand chain holds or brakes the arm (the tiered link watchdog).

    Phases, by the newest due setpoint (its mode, ``seen`` [s], the plant time it came to this
    controller, ``sp_time`` [s], the time of the measurement it was computed from, and ``due``
    [s], its own time; *late*: it came more than ``hold_after`` before plant time ``t`` or is
    more than ``horizon`` past ``due``; *fresh*: not late and answering a measurement at most
    ``max_lag`` old; see :class:`LinkTiers`):

    * ``held``: guiding setpoints are refused and the arm is braked. The controller starts here
      (the plant starts braked: a (re)started controller does not take over an arm that an
      operator may be pulling), and comes here when the hand chain is lost. A fresh ``idle``
      setpoint (the enabling switch released, the arm at rest) makes it ``ready``.
    * ``ready``: brake off, the controller holds the arm (idle). The next fresh ``guiding``
      setpoint drives if it starts within ``tolerance`` [rad] of the measured pose on every
      joint (then ``guiding``); one that does not is refused and the arm is braked (``held``).
    * ``guiding``: fresh guiding setpoints drive; a fresh idle one makes it ``ready``; a late
      one makes it ``holding``.
    * ``holding``: the controller holds the arm at the measured pose (stiffer, never easier to
      move) and says so in its command, so the impedance re-anchors on the measured pose. The
      first fresh guiding setpoint computed from a measurement taken during the hold
      (``sp_time`` after the hold began) within ``tolerance`` of the measured pose resumes
      guiding: no jump. A fresh idle one makes it ``ready``.

    The chain-rate setpoint stream is the heartbeat, timed by when each setpoint came here, so
    a chain that is alive but a few milliseconds slower (two hosts, a board plant) does not
    trip it. From ``ready``, ``guiding`` or ``holding`` a lost chain brakes the arm (``held``)
    and says why: a cut link is braked ``brake_after`` (plus the cycle that applies it) after
    the last setpoint that came through, long before the transport's own lease (10 s) notices
    a dead link, and held from ``hold_after``. Each transition is an Event line.

    A replay (modes ``replay`` and ``hold``) drives whenever it comes, never braked, and
    afterwards guiding needs a fresh press too: the replay moved the arm away from where the
    hand left it.

    Counts over the latch's life: :attr:`holds` and :attr:`brakes` (how often each tier
    tripped under a hand), :attr:`hold_s` and :attr:`brake_s` (plant time [s] spent in each).
    """

    def __init__(self, tiers: LinkTiers, tolerance: float) -> None:
        if not (tolerance > 0 and math.isfinite(tolerance)):
            raise ValueError(f"tolerance must be finite and > 0 rad, got {tolerance}")
        self.tiers = tiers
        self.tolerance = tolerance
        self.phase = "held"
        self.cause = ""  # why the arm is braked ("": at start, said by nobody)
        self._resumed = False  # the last brake had a cause: say so when guiding starts again
        self._hold_start = -math.inf  # plant time [s] the current hold began
        self._recent: list[float] = []  # start times [s] of the holds within holds_window
        self._t_prev: float | None = None
        self._link_brake = False  # braked by this latch (not by the safety monitor, not at start)
        self.holds = self.brakes = 0
        self.hold_s = self.brake_s = 0.0

    def step(
        self,
        t: float,
        q: Sequence[float],
        mode: str | None,
        sp_time: float,
        q_des: Sequence[float],
        seen: float | None = None,
        due: float | None = None,
    ) -> Gate:
        """The gate for plant time ``t`` [s], measured joints ``q`` [rad] and the newest due
        setpoint: ``mode`` (None: none yet), ``sp_time`` [s] the time of the measurement it
        answers, ``q_des`` [rad], ``seen`` [s] the plant time it came (None: ``sp_time``),
        ``due`` [s] its own time (None: not checked against ``horizon``)."""
        self._account(t)
        tiers = self.tiers
        since = t - (sp_time if seen is None else seen)
        age = t - sp_time
        # NaN: late (the comparisons are False); < 0: due within rounding
        on_time = since <= tiers.hold_after and (due is None or t - due <= tiers.horizon)
        fresh = mode is not None and on_time and age <= tiers.max_lag
        if mode in ("replay", "hold"):
            self.phase, self.cause, self._link_brake = "held", "", False
            return Gate(True, False)
        if fresh and mode == "idle":
            return self._idle()
        if fresh and mode == "guiding":
            return self._guiding(t, q, q_des, sp_time)
        # late, lost, or no setpoint yet
        if self.phase == "held":
            return Gate(False, True)
        if mode is None or not math.isfinite(since):
            return self._brake("link or hand chain lost: no setpoint")
        if since > tiers.brake_after:
            why = (
                f"link or hand chain lost: newest setpoint came {since * 1e3:.0f} ms ago "
                f"(limit {tiers.brake_after * 1e3:.0f} ms), answering a measurement {age * 1e3:.0f} ms old"
            )
            return self._brake(why, since)
        if since <= tiers.hold_after and not age <= tiers.max_lag:  # alive, but answering old measurements
            why = f"hand chain too late: newest setpoint answers a measurement {age * 1e3:.0f} ms old"
            return self._brake(f"{why} (limit {tiers.max_lag * 1e3:.0f} ms)", age)
        if self.phase == "ready":  # idle: the controller holds the arm already
            return Gate(False, False)
        if self.phase == "guiding":
            return self._begin_hold(t, since, age)
        return self._holding(t)

    def _idle(self) -> Gate:
        """A fresh idle setpoint: the enabling switch is released, the arm at rest."""
        was, self.phase = self.phase, "ready"
        if was == "holding":
            return Gate(False, False, f"{RESUMED}enabling switch released during a hold: holding the arm")
        if was != "held":
            return Gate(False, False)
        said, self.cause, self._link_brake = self.cause, "", False
        self._resumed = bool(said)
        return Gate(False, False, "enabling switch released: brake off, holding the arm" if said else "")

    def _guiding(self, t: float, q: Sequence[float], q_des: Sequence[float], sp_time: float) -> Gate:
        """A fresh guiding setpoint."""
        if self.phase == "guiding":
            return Gate(True, False)
        if self.phase == "holding":
            if not sp_time > self._hold_start:  # computed before the hold showed: not re-anchored
                return self._holding(t)
            off = self._offset(q, q_des)
            if not off <= self.tolerance:  # also NaN: keep holding, the next one may fit
                return self._holding(t)
            held = t - self._hold_start
            self.phase = "guiding"
            return Gate(True, False, f"{RESUMED}guiding again after a hold of {held * 1e3:.0f} ms", held)
        if self.phase == "ready":
            off = self._offset(q, q_des)
            if off <= self.tolerance:  # False for NaN
                self.phase = "guiding"
                resumed, self._resumed = self._resumed, False
                note = f"guiding again, from {off * 1e3:.2f} mrad of the measured pose" if resumed else ""
                return Gate(True, False, note, off if note else None)
            return self._brake(f"guiding setpoint {off * 1e3:.1f} mrad from the measured pose: refused", off)
        if not self.cause:  # held since the start or a replay, and someone guides
            return self._brake("guiding without a fresh press of the enabling switch: refused")
        return Gate(False, True)

    def _begin_hold(self, t: float, since: float, age: float) -> Gate:
        """Guiding, and the newest setpoint is late: hold the arm (or brake if that happens too often)."""
        tiers = self.tiers
        self._recent = [s for s in self._recent if t - s <= tiers.holds_window]
        self._recent.append(t)
        if len(self._recent) > tiers.holds_max:
            why = (
                f"link unreliable: {len(self._recent)} holds within {tiers.holds_window:g} s (limit {tiers.holds_max})"
            )
            return self._brake(why, float(len(self._recent)))
        self.phase = "holding"
        self._hold_start = t
        self.holds += 1
        why = (
            f"{HOLD}setpoints late: newest came {since * 1e3:.0f} ms ago, answering a measurement "
            f"{age * 1e3:.0f} ms old (hold after {tiers.hold_after * 1e3:.0f} ms): holding the arm"
        )
        return Gate(False, False, why, since, hold=True)

    def _holding(self, t: float) -> Gate:
        """Holding, no setpoint to resume from yet: go on holding, or brake once the hold is too long."""
        held = t - self._hold_start
        if held > self.tiers.brake_after:
            return self._brake(
                f"hold not resumed within {self.tiers.brake_after * 1e3:.0f} ms: no fresh setpoint from the held pose",
                held,
            )
        return Gate(False, False, hold=True)

    def _account(self, t: float) -> None:
        """Add the plant time since the last step to the time held or braked."""
        if self._t_prev is not None and 0.0 < t - self._t_prev <= self.tiers.brake_after:
            dt = t - self._t_prev
            if self.phase == "holding":
                self.hold_s += dt
            elif self.phase == "held" and self._link_brake:
                self.brake_s += dt
        self._t_prev = t

    @staticmethod
    def _offset(q: Sequence[float], q_des: Sequence[float]) -> float:
        """The largest |q_des - q| over the joints [rad] (NaN if any is not finite)."""
        gaps = [abs(a - b) for a, b in zip(q_des, q, strict=True)]
        return max(gaps) if all(math.isfinite(d) for d in gaps) else math.nan

    def hold(self, why: str) -> None:
        """Something outside the hand chain stopped the arm (the plant's safety monitor): guiding
        needs a fresh press of the enabling switch, as after a lost chain."""
        self.phase, self.cause, self._link_brake = "held", why, False

    def _brake(self, why: str, value: float | None = None) -> Gate:
        if self.phase != "held":
            self.brakes += 1
            self._link_brake = True
        self.phase = "held"
        self._recent.clear()  # a fresh press starts the count of holds again
        self.cause = why
        v = value if value is not None and math.isfinite(value) else None
        return Gate(False, True, f"{BRAKE}{why}: brake on; release and press the enabling switch to guide again", v)


@dataclass(slots=True)
class PositionOutput:
    """Torque per joint [N*m], enable, the estimated velocity [rad/s] and status flags."""

    torque: tuple[float, ...]
    enable: bool
    qd_est: tuple[float, ...]
    holding: bool
    saturated: tuple[bool, ...]
    fault: bool


class PositionController:
    """PID position loop for ``n`` joints with torque limits ``torque_max`` [N*m]."""

    def __init__(self, config: PositionConfig, torque_max: tuple[float, ...]) -> None:
        if len(torque_max) != len(config.joints):
            raise ValueError(f"{len(config.joints)} joint gains but {len(torque_max)} torque limits")
        self.cfg = config
        self.g = tuple(config.joints)
        self.tmax = tuple(torque_max)
        self._k = tuple(
            (g.kp, g.ki, g.kd, g.tau_d, g.ff_velocity, g.ff_acceleration, tm)
            for g, tm in zip(self.g, self.tmax, strict=True)
        )
        self.n = len(self.g)
        self._timeout = config.setpoint_timeout  # s (the frozen config's, read every cycle)
        self._vtau = config.velocity_filter_tau  # s
        self.reset()

    def reset(self) -> None:
        """Clear integrators, filters and the hold target."""
        n = self.n
        self._i = [0.0] * n
        self._d = [0.0] * n
        self._e_prev: list[float] | None = None
        self._q_prev: list[float] | None = None
        self._qd_des_prev: tuple[float, ...] | None = None
        self._qd = [0.0] * n
        self._hold: tuple[float, ...] | None = None

    def step(self, inp: PositionInput, dt: float) -> PositionOutput:
        """One control cycle of length ``dt`` [s]; returns the joint torques."""
        n = self.n
        if len(inp.q) != n or len(inp.q_des) != n or len(inp.qd_des) != n:
            raise ValueError(f"q, q_des and qd_des must have {n} entries")
        if n == 2:
            return self._step2(inp, dt)
        return self._step_n(inp, dt)

    def _step_n(self, inp: PositionInput, dt: float) -> PositionOutput:
        """:meth:`step` for any number of joints (the rule :meth:`_step2` unrolls)."""
        n = self.n
        zero = (0.0,) * n
        # nonsense time step, time or measured angles: torque off (fault), before any arithmetic
        if not (0.0 < dt <= 1.0 and abs(inp.t) <= TIME_MAX and all(abs(a) <= ANGLE_MAX for a in inp.q)):
            self.reset()
            return PositionOutput(zero, False, zero, False, (False,) * n, True)
        # stale unless provably fresh (a NaN setpoint time is stale)
        stale = not (inp.setpoint_time >= 0.0 and inp.t - inp.setpoint_time <= self.cfg.setpoint_timeout)
        setpoint_bad = not (
            all(abs(a) <= ANGLE_MAX for a in inp.q_des) and all(abs(v) <= JOINT_SPEED_MAX for v in inp.qd_des)
        )  # NaN or beyond the contracts' bounds: hold
        if stale or setpoint_bad:
            if self._hold is None:
                self._hold = tuple(inp.q)
                self._e_prev = None  # bumpless: no derivative kick from the target switch
            q_des, qd_des = self._hold, zero
        else:
            if self._hold is not None:
                self._hold = None
                self._e_prev = None
            q_des, qd_des = inp.q_des, inp.qd_des
        # velocity estimate from encoder differences
        a = dt / (self.cfg.velocity_filter_tau + dt)
        if self._q_prev is not None:
            for i in range(n):
                self._qd[i] += a * ((inp.q[i] - self._q_prev[i]) / dt - self._qd[i])
        self._q_prev = list(inp.q)
        if not inp.enable:
            self.reset()
            self._q_prev = list(inp.q)
            return PositionOutput(zero, False, zero, self._hold is not None, (False,) * n, False)
        e = [q_des[i] - inp.q[i] for i in range(n)]
        e_prev = self._e_prev if self._e_prev is not None else e
        qd_prev = self._qd_des_prev if self._qd_des_prev is not None else qd_des
        torque = []
        sat = []
        for i, k in enumerate(self._k):
            self._i[i], self._d[i], u, s = _pid_joint(
                k, e[i], e_prev[i], qd_des[i], qd_prev[i], self._i[i], self._d[i], dt
            )
            torque.append(u)
            sat.append(s)
        self._e_prev = e
        self._qd_des_prev = qd_des
        if not math.isfinite(sum(torque)):
            self.reset()
            return PositionOutput(zero, False, zero, False, (False,) * n, True)
        return PositionOutput(tuple(torque), True, tuple(self._qd), self._hold is not None, tuple(sat), False)

    def _step2(self, inp: PositionInput, dt: float) -> PositionOutput:
        """:meth:`step` for two joints, the servo's every cycle (1 kHz, in every study run): the
        same operations in the same order, with the loops over the joints and the ``all()``
        over generators unrolled into plain float arithmetic."""
        q0, q1 = inp.q
        t = inp.t
        # nonsense time step, time or measured angles: torque off (fault), before any arithmetic
        if not (0.0 < dt <= 1.0 and abs(t) <= TIME_MAX and abs(q0) <= ANGLE_MAX and abs(q1) <= ANGLE_MAX):
            self.reset()
            return PositionOutput((0.0, 0.0), False, (0.0, 0.0), False, (False, False), True)
        t_s = inp.setpoint_time
        qdd = inp.qd_des
        qa = inp.q_des
        fresh = t_s >= 0.0 and t - t_s <= self._timeout  # NaN: stale
        setpoint_ok = (
            abs(qa[0]) <= ANGLE_MAX
            and abs(qa[1]) <= ANGLE_MAX
            and abs(qdd[0]) <= JOINT_SPEED_MAX
            and abs(qdd[1]) <= JOINT_SPEED_MAX
        )  # NaN or beyond the contracts' bounds: hold
        if not fresh or not setpoint_ok:
            if self._hold is None:
                self._hold = (q0, q1)
                self._e_prev = None  # bumpless: no derivative kick from the target switch
            qa, qdd = self._hold, (0.0, 0.0)
        elif self._hold is not None:
            self._hold = None
            self._e_prev = None
        # velocity estimate from encoder differences
        a = dt / (self._vtau + dt)
        qd = self._qd
        qp = self._q_prev
        if qp is not None:
            qd[0] += a * ((q0 - qp[0]) / dt - qd[0])
            qd[1] += a * ((q1 - qp[1]) / dt - qd[1])
        self._q_prev = [q0, q1]
        if not inp.enable:
            self.reset()
            self._q_prev = [q0, q1]
            return PositionOutput((0.0, 0.0), False, (0.0, 0.0), False, (False, False), False)
        e0, e1 = qa[0] - q0, qa[1] - q1
        ep = self._e_prev
        ep0, ep1 = (e0, e1) if ep is None else (ep[0], ep[1])
        qdp = self._qd_des_prev if self._qd_des_prev is not None else qdd
        dd, ii = self._d, self._i
        ii[0], dd[0], u0, s0 = _pid_joint(self._k[0], e0, ep0, qdd[0], qdp[0], ii[0], dd[0], dt)
        ii[1], dd[1], u1, s1 = _pid_joint(self._k[1], e1, ep1, qdd[1], qdp[1], ii[1], dd[1], dt)
        self._e_prev = [e0, e1]
        self._qd_des_prev = qdd
        if not math.isfinite(u0 + u1):
            self.reset()
            return PositionOutput((0.0, 0.0), False, (0.0, 0.0), False, (False, False), True)
        return PositionOutput((u0, u1), True, (qd[0], qd[1]), self._hold is not None, (s0, s1), False)


def _pid_joint(
    k: tuple[float, float, float, float, float, float, float],
    e: float,
    e_prev: float,
    qd_des: float,
    qd_des_prev: float,
    i: float,
    d: float,
    dt: float,
) -> tuple[float, float, float, bool]:
    """One joint of :meth:`PositionController._step2`: gains ``k`` (kp, ki, kd, td, ff_vel,
    ff_acc, torque max), error ``e`` and the previous one [rad], desired velocity now and before
    [rad/s], integral ``i`` and filtered derivative ``d`` [N*m], step ``dt`` [s]. Returns the new
    integral, the new derivative, the saturated torque [N*m] and whether it saturated, with the
    operations of the general rule in its order."""
    kp, ki, kd, td, ffv, ffa, tm = k
    d = (td * d + kd * (e - e_prev)) / (td + dt)
    u_noi = kp * e + d + ffv * qd_des + ffa * (qd_des - qd_des_prev) / dt
    i_new = i + ki * e * dt
    u = u_noi + i_new
    sat = u > tm or u < -tm
    # conditional integration: keep the new integral unless it pushes further into saturation
    if not sat or (u > tm and e < 0) or (u < -tm and e > 0):
        i = i_new
    u = u_noi + i
    return i, d, (tm if u > tm else (-tm if u < -tm else u)), sat
