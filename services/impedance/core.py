"""Impedance core: the operator's force becomes a joint setpoint (paper eq. 6, Fig. 10).

Control law, per cycle of length ``dt`` [s]::

    M_d dv/dt + (B_d + B_c I + J^-T B_j J^-1) v = F_e,   dX_d/dt = v

Discretisation: backward (implicit) Euler on the velocity,
``(M_d/dt + B) v+ = M_d/dt v + F_e``, then ``X_d+ = X_d + dt v+``. It is unconditionally
stable and never overshoots for any damping ``B >= 0``; explicit Euler would go unstable once
``dt B / M_d > 2``, which the mapped joint damping can reach near a singularity. At 1 kHz with
``M_d/B_d = 0.2 s`` its time constant is 0.25 % long and its steady velocity ``F/B`` exact.

``J^-1`` in the joint-damping map is a damped least-squares inverse (Maciejewski-Klein
damping: ``lambda^2 = eps^2 - sigma_min^2`` when ``sigma_min < eps``), and the mapped matrix is
further bounded to ``joint_damping_cartesian_max`` [N*s/m], so neither blows up near the
singularity.

No windup: a candidate point out of the arm's reach is projected onto it by the IK, and the
Cartesian state ``X_d``, ``V_d`` follows the projected pose (safety layer on or off), so a
setpoint pushed against the reach moves back the moment the force turns.

Safety layer (beyond the paper): the joint setpoint stays inside the joint ranges and above
``kappa_min`` (for a 2-link arm, a floor on |q2|) by the margin
:mod:`services.common.limits` derives from the robot file and the servo gains: the arm gives way
past its setpoint under a push by at most that, so the arm itself stays inside; the safety
monitor beside the plant stops it if a push exceeds what the servo holds. Approaching a bound, the joint
velocity towards it is limited to ``sqrt(2 a d)`` (``d`` distance left, ``a`` braking
deceleration), so the boundary is reached, not crossed; motion away from it is never limited.

Fail safe: a force sample older than ``force_timeout``, a damping command older than
``damping_timeout`` or a released enabling switch stops the setpoint: zero force and
``stop_damping`` [N*s/m] added, so it comes to rest within a few ``M_d / stop_damping``. A
stale damping command is moreover replaced by ``fallback_damping``, the largest damping the
supervisors can command, so the damping is never less than they would ask for. While the plant
is not ``engaged`` (torque off or brake on) the setpoint follows the measured pose, so
re-enabling causes no jump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, model_validator

from contracts.fields import ANGLE_MAX, DAMPING_MAX, FORCE_MAX, JOINT_SPEED_MAX, TIME_MAX, NonNeg, Pos
from services.common.limits import SafetyConfig, SafetyLimits
from services.common.robot import PlanarArm, fk2, ik2, jac2

__all__ = ["FallbackDamping", "Impedance", "ImpedanceConfig", "ImpedanceInput", "ImpedanceOutput", "SafetyConfig"]


class FallbackDamping(BaseModel):
    """Damping used in place of a stale or missing supervisor command: the supervisors' largest
    outputs, b_c [N*s/m] and b_j [N*m*s/rad] per joint (the gains file checks they are not less)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    b_c: NonNeg
    b_j: tuple[NonNeg, NonNeg]


class ImpedanceConfig(BaseModel):
    """Desired impedance (paper Table 2) and the numerical and fail-safe settings."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    mass: tuple[Pos, Pos] = (25.0, 25.0)  # kg: M_d along x and y
    damping: tuple[Pos, Pos] = (125.0, 125.0)  # N*s/m: B_d along x and y
    supervisor_enabled: bool = True  # False: no fuzzy damping (B_c = B_j = 0), the baseline
    dls_epsilon: Pos = 0.02  # m/rad: J^-1 is damped where the smallest singular value of J is below it
    joint_damping_cartesian_max: Pos = 2000.0  # N*s/m: bound on the mapped joint damping
    # m/s at the tool: the ISO 10218-1 reduced speed for hand guiding, the bound on the tool's
    # speed; and the admittance's own cap below it, by what the servo's tracking adds (the
    # hold and resume runs of check-stability measure the tool against reduced_speed)
    reduced_speed: Pos = 0.25
    max_speed: Pos = 0.22
    force_deadband: NonNeg = 0.5  # N: a force up to this counts as zero, a larger one as this much less
    force_timeout: Pos = 0.030  # s: an older force sample is stale (stop)
    damping_timeout: Pos = 0.030  # s: an older damping command is stale (stop, fallback damping)
    stop_damping: Pos = 5000.0  # N*s/m added while stopping
    fallback_damping: FallbackDamping
    safety: SafetyConfig = SafetyConfig()

    @model_validator(mode="after")
    def _cap_below_reduced_speed(self) -> ImpedanceConfig:
        if self.max_speed > self.reduced_speed:
            raise ValueError(f"max_speed {self.max_speed} m/s exceeds the reduced speed {self.reduced_speed} m/s")
        return self

    def baseline(self, keep_layer: bool = False) -> ImpedanceConfig:
        """Conventional impedance control (the paper's comparison): supervisors off, and the hard
        layer off too unless ``keep_layer`` (a real robot keeps it: the deploy file's ``unsafe_baseline``)."""
        if keep_layer:
            return self.model_copy(update={"supervisor_enabled": False})
        return self.model_copy(
            update={"supervisor_enabled": False, "safety": self.safety.model_copy(update={"enabled": False})}
        )


def pendant_law(law: ImpedanceConfig, supervised: bool, simulated: bool) -> ImpedanceConfig | None:
    """The law the pendant's supervisor switch asks for (``supervised`` False: the baseline), or
    None where it is refused: on a real robot (``simulated`` False) the switch changes nothing,
    so it can never turn the hard layer off there."""
    if not simulated:
        return None
    return law if supervised else law.baseline()


@dataclass(slots=True)
class ImpedanceInput:
    """One cycle's inputs.

    t: cycle time [s]; q: measured joint angles [rad]; force: base-frame operator force [N];
    force_valid / force_time [s]: validity and timestamp of that sample; b_c [N*s/m], b_j
    [N*m*s/rad], damping_time [s]: the latest supervisor command (damping_time < 0: none yet);
    engaged: False (plant disabled or braked) makes X_d follow the measured pose;
    enabling: the handle's enabling switch; released means stop.
    """

    t: float
    q: tuple[float, float]
    force: tuple[float, float]
    force_valid: bool
    force_time: float
    b_c: float = 0.0
    b_j: tuple[float, float] = (0.0, 0.0)
    damping_time: float = -1.0
    engaged: bool = True
    enabling: bool = True


@dataclass(slots=True)
class ImpedanceOutput:
    """Setpoint q_des [rad], qd_des [rad/s]; X_d [m], V_d [m/s]; effective damping and flags."""

    q_des: tuple[float, float]
    qd_des: tuple[float, float]
    x_des: tuple[float, float]
    v_des: tuple[float, float]
    damping: tuple[float, float, float, float]  # total B, row-major [N*s/m]
    force_stale: bool
    damping_stale: bool
    limited: tuple[bool, bool, bool]  # joint1 range, joint2 range, kappa floor
    stopping: bool = False  # force stale or enabling switch released
    fault: str = (
        ""  # nonsense input (why): the setpoint holds, at rest; before any valid step it is (0, 0): do not drive
    )


class Impedance:
    """Admittance integrator with fuzzy damping inputs and a hard safety layer (2-link arm)."""

    @classmethod
    def for_arm(cls, config: ImpedanceConfig, arm: PlanarArm, limits: SafetyLimits) -> Impedance:
        """The impedance core for ``arm`` (its link lengths) with the setpoint bounds of ``limits``."""
        (lo1, hi1), (lo2, hi2) = limits.setpoint
        return cls(config, (arm.lengths[0], arm.lengths[1]), (lo1, lo2), (hi1, hi2), limits.setpoint_floor)

    def __init__(
        self,
        config: ImpedanceConfig,
        lengths: tuple[float, float],
        q_min: tuple[float, float],
        q_max: tuple[float, float],
        q2_floor: float,
    ) -> None:
        """``lengths`` [m] of the two links; ``q_min``/``q_max``: the setpoint box [rad];
        ``q2_floor``: the |q2| [rad] the setpoint keeps. :meth:`for_arm` takes them from the
        robot model and the derived limits."""
        self.cfg = config
        self.l1, self.l2 = lengths
        self.lo = (q_min[0], q_min[1])
        self.hi = (q_max[0], q_max[1])
        self.q2_kmin = q2_floor
        self._init = False
        self._t_prev = -math.inf
        self.x = (0.0, 0.0)
        self.v = (0.0, 0.0)
        self.q = (0.0, 0.0)
        self.elbow = 1.0

    def reset(self) -> None:
        """Forget the state: the next step starts again from the measured pose."""
        self._init = False

    def joint_bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The setpoint box the safety layer enforces on the current elbow branch [rad]."""
        lo2, hi2 = self.lo[1], self.hi[1]
        if self.cfg.safety.enabled:
            if self.elbow > 0:
                lo2 = max(lo2, self.q2_kmin)
            else:
                hi2 = min(hi2, -self.q2_kmin)
        return (self.lo[0], self.hi[0]), (lo2, hi2)

    def _start(self, q: tuple[float, float]) -> None:
        self.q = (q[0], q[1])
        self.x = fk2(q[0], q[1], self.l1, self.l2)
        self.v = (0.0, 0.0)
        self.elbow = 1.0 if q[1] >= 0.0 else -1.0
        self._init = True

    def step(self, inp: ImpedanceInput, dt: float) -> ImpedanceOutput:
        """Advance the desired motion by ``dt`` [s] and return the joint setpoint.

        Inputs are range-checked before any arithmetic. A nonsense step (``dt`` outside
        [DT_MIN, DT_MAX], a non-finite time or one outside [-1, TIME_MAX], a non-finite ``q`` or one
        beyond ANGLE_MAX) holds the setpoint at rest and says why in ``fault``; the next valid
        step starts again from the measured pose. A nonsense force counts as zero force, a
        nonsense damping command as a stale one (the fallback, the largest damping).
        """
        fault = _nonsense(inp, dt)
        if fault:
            self._init = False  # the next valid step starts again from the measured pose
            self.v = (0.0, 0.0)
            return self._at_rest(True, fault)
        # not engaged, or not stepped for longer than the position loop's patience (it has
        # been holding the measured pose): start again from the measured pose
        if not self._init or not inp.engaged or inp.t - self._t_prev > self.cfg.force_timeout:
            self._start(inp.q)
        self._t_prev = inp.t
        if not inp.engaged:
            return self._at_rest(False)
        force_stale, damping_stale = self._stale(inp)
        stopping = force_stale or damping_stale or not inp.enabling
        b = self._total_damping(*self._supervisor_damping(inp, damping_stale), stopping)
        vx, vy = self._velocity(self._force(inp, stopping), b, dt)
        qc, x_new, limited = self._to_joints((self.x[0] + dt * vx, self.x[1] + dt * vy), dt)
        if not (abs(qc[0]) <= ANGLE_MAX and abs(qc[1]) <= ANGLE_MAX):  # wound up by turns: begin again
            self._start(inp.q)
            qc, x_new = self.q, self.x
        qd = self._advance(qc, x_new, dt)
        return ImpedanceOutput(
            self.q, qd, self.x, self.v, (b[0], b[1], b[1], b[2]), force_stale, damping_stale, limited, stopping
        )

    def _at_rest(self, flagged: bool, fault: str = "") -> ImpedanceOutput:
        """The setpoint held where it is, at rest, with the desired damping; ``flagged`` (a
        nonsense step, ``fault`` says why): both inputs count as stale and the setpoint stops."""
        b = self.cfg.damping
        return ImpedanceOutput(
            self.q,
            (0.0, 0.0),
            self.x,
            (0.0, 0.0),
            (b[0], 0.0, 0.0, b[1]),
            flagged,
            flagged,
            (False, False, False),
            flagged,
            fault,
        )

    def _stale(self, inp: ImpedanceInput) -> tuple[bool, bool]:
        """Whether the force sample is older than ``force_timeout`` and whether the damping
        command is (supervisors on): none yet, older than ``damping_timeout``, or no damping."""
        cfg = self.cfg
        force_stale = (inp.t - inp.force_time) > cfg.force_timeout
        damping_stale = cfg.supervisor_enabled and (
            inp.damping_time < 0
            or (inp.t - inp.damping_time) > cfg.damping_timeout
            or not all(math.isfinite(b) and b >= 0.0 for b in (inp.b_c, *inp.b_j))  # not a damping command
        )
        return force_stale, damping_stale

    def _force(self, inp: ImpedanceInput, stopping: bool) -> tuple[float, float]:
        """The force the admittance takes [N]: the operator's less the deadband; zero when
        stopping, for an invalid sample, and beyond any sensor's range (also NaN and inf)."""
        fx, fy = inp.force
        if stopping or not inp.force_valid or not (abs(fx) <= 2 * FORCE_MAX and abs(fy) <= 2 * FORCE_MAX):
            return 0.0, 0.0
        n = math.hypot(fx, fy)
        db = self.cfg.force_deadband
        s = 0.0 if n <= db else (n - db) / n
        return fx * s, fy * s

    def _supervisor_damping(self, inp: ImpedanceInput, damping_stale: bool) -> tuple[float, float, float]:
        """``(b_c [N*s/m], b_j1, b_j2 [N*m*s/rad])`` to apply: the command, each at most
        DAMPING_MAX (products stay finite); the fallback for a stale one; zeros, supervisors off."""
        cfg = self.cfg
        if not cfg.supervisor_enabled:
            return 0.0, 0.0, 0.0
        if damping_stale:
            fb = cfg.fallback_damping
            return fb.b_c, fb.b_j[0], fb.b_j[1]
        return min(inp.b_c, DAMPING_MAX), min(inp.b_j[0], DAMPING_MAX), min(inp.b_j[1], DAMPING_MAX)

    def _total_damping(self, b_c: float, b_j1: float, b_j2: float, stopping: bool) -> tuple[float, float, float]:
        """Total damping ``(B11, B12, B22)`` [N*s/m] = B_d + B_c I + J^-T B_j J^-1 (J at the
        current setpoint), plus ``stop_damping`` on the diagonal when stopping."""
        cfg = self.cfg
        b11 = cfg.damping[0] + b_c
        b22 = cfg.damping[1] + b_c
        if stopping:
            b11 += cfg.stop_damping
            b22 += cfg.stop_damping
        b12 = 0.0
        if b_j1 > 0.0 or b_j2 > 0.0:
            c11, c12, c22 = self._mapped_joint_damping(b_j1, b_j2)
            b11 += c11
            b12 += c12
            b22 += c22
        return b11, b12, b22

    def _velocity(self, f: tuple[float, float], b: tuple[float, float, float], dt: float) -> tuple[float, float]:
        """Backward Euler, ``(M/dt + B) v+ = M/dt v + F``: the next velocity [m/s] under force
        ``f`` [N] and damping ``b`` (B11, B12, B22), capped at ``max_speed``."""
        cfg = self.cfg
        b11, b12, b22 = b
        m1 = cfg.mass[0] / dt
        m2 = cfg.mass[1] / dt
        a11, a12, a22 = m1 + b11, b12, m2 + b22
        r1 = m1 * self.v[0] + f[0]
        r2 = m2 * self.v[1] + f[1]
        det = a11 * a22 - a12 * a12  # > 0: M/dt + B is symmetric positive definite
        vx = (a22 * r1 - a12 * r2) / det
        vy = (a11 * r2 - a12 * r1) / det
        sp = math.hypot(vx, vy)
        if sp > cfg.max_speed:
            vx, vy = vx * cfg.max_speed / sp, vy * cfg.max_speed / sp
        return vx, vy

    def _to_joints(
        self, xc: tuple[float, float], dt: float
    ) -> tuple[tuple[float, float], tuple[float, float], tuple[bool, bool, bool]]:
        """The joint setpoint [rad] for the candidate point ``xc`` [m] on the current elbow
        branch, the Cartesian point it reaches [m], and which bound of the safety layer acted."""
        q1c, q2c = ik2(xc[0], xc[1], self.l1, self.l2, self.elbow)
        q1c = self.q[0] + _wrap(q1c - self.q[0])
        limited = (False, False, False)
        x_new = xc
        if not self._reachable(xc):
            # ik2 projected the point onto the reach: the Cartesian state follows the projected
            # pose (no windup past the reach; pushing back moves the arm at once)
            x_new = fk2(q1c, q2c, self.l1, self.l2)
        if self.cfg.safety.enabled and not self._inside((q1c, q2c), dt):
            (q1c, q2c), limited = self._limit((q1c, q2c), xc, dt)
            x_new = fk2(q1c, q2c, self.l1, self.l2)
        return (q1c, q2c), x_new, limited

    def _advance(self, qc: tuple[float, float], x_new: tuple[float, float], dt: float) -> tuple[float, float]:
        """Move the state to setpoint ``qc`` [rad] at ``x_new`` [m]; returns the joint velocity
        [rad/s], within the contracts' bound JOINT_SPEED_MAX (a setpoint message can carry it)."""
        vmax = JOINT_SPEED_MAX
        qd = (min(max((qc[0] - self.q[0]) / dt, -vmax), vmax), min(max((qc[1] - self.q[1]) / dt, -vmax), vmax))
        self.v = ((x_new[0] - self.x[0]) / dt, (x_new[1] - self.x[1]) / dt)
        self.x = x_new
        self.q = (qc[0], qc[1])
        return qd

    def _reachable(self, x: tuple[float, float]) -> bool:
        """True if the 2-link arm reaches ``x`` [m] exactly (ik2 needs no projection)."""
        r2 = x[0] * x[0] + x[1] * x[1]
        return (self.l1 - self.l2) ** 2 <= r2 <= (self.l1 + self.l2) ** 2

    def damping_at(self, q: tuple[float, float], b_c: float, b_j: tuple[float, float]) -> tuple[float, float, float]:
        """The total Cartesian damping ``(B11, B12, B22)`` [N*s/m] this core applies at setpoint ``q`` [rad].

        ``b_c`` [N*s/m] and ``b_j`` [N*m*s/rad] are supervisor outputs (ignored when the
        supervisors are off), as in :meth:`step` without the stopping damping. For the
        stability check, which linearises about ``q``; the core's state is left unchanged.
        """
        if not self.cfg.supervisor_enabled:
            b_c, b_j = 0.0, (0.0, 0.0)
        saved = self.q
        self.q = (q[0], q[1])
        try:
            c11, c12, c22 = self._mapped_joint_damping(b_j[0], b_j[1]) if max(b_j) > 0.0 else (0.0, 0.0, 0.0)
        finally:
            self.q = saved
        return self.cfg.damping[0] + b_c + c11, c12, self.cfg.damping[1] + b_c + c22

    def _mapped_joint_damping(self, b1: float, b2: float) -> tuple[float, float, float]:
        """J^-T diag(b1, b2) J^-1 with a damped least-squares J^-1, bounded [N*s/m]."""
        j11, j12, j21, j22 = jac2(self.q[0], self.q[1], self.l1, self.l2)
        # SVD-free DLS for 2x2: J^+ = J^T (J J^T + lam^2 I)^-1
        f = j11 * j11 + j12 * j12 + j21 * j21 + j22 * j22
        d = j11 * j22 - j12 * j21
        smin2 = 0.5 * (f - math.sqrt(max(f * f - 4.0 * d * d, 0.0)))
        eps2 = self.cfg.dls_epsilon**2
        lam2 = eps2 - smin2 if smin2 < eps2 else 0.0
        # A = J J^T + lam2 I
        a11 = j11 * j11 + j12 * j12 + lam2
        a12 = j11 * j21 + j12 * j22
        a22 = j21 * j21 + j22 * j22 + lam2
        da = a11 * a22 - a12 * a12
        i11, i12, i22 = a22 / da, -a12 / da, a11 / da
        # P = J^+ = J^T A^-1 (2x2): rows = joints, cols = Cartesian axes
        p11 = j11 * i11 + j21 * i12
        p12 = j11 * i12 + j21 * i22
        p21 = j12 * i11 + j22 * i12
        p22 = j12 * i12 + j22 * i22
        # C = P^T diag(b) P
        c11 = b1 * p11 * p11 + b2 * p21 * p21
        c12 = b1 * p11 * p12 + b2 * p21 * p22
        c22 = b1 * p12 * p12 + b2 * p22 * p22
        # bound the largest eigenvalue (C is symmetric positive semidefinite)
        tr = c11 + c22
        lmax = 0.5 * (tr + math.sqrt(max((c11 - c22) ** 2 + 4.0 * c12 * c12, 0.0)))
        cap = self.cfg.joint_damping_cartesian_max
        if lmax > cap:
            k = cap / lmax
            c11, c12, c22 = c11 * k, c12 * k, c22 * k
        return c11, c12, c22

    def _inside(self, qc: tuple[float, float], dt: float) -> bool:
        """True when the step to ``qc`` needs no limiting (the common case: a fast exit)."""
        two_a = 2.0 * self.cfg.safety.brake_decel
        for (lo, hi), qi, qn in zip(self.joint_bounds(), self.q, qc, strict=True):
            v = (qn - qi) / dt
            if v >= 0.0:
                if qn > hi or v * v > two_a * (hi - qi):
                    return False
            elif qn < lo or v * v > two_a * (qi - lo):
                return False
        return True

    def _limit(
        self, qc: tuple[float, float], xc: tuple[float, float], dt: float
    ) -> tuple[tuple[float, float], tuple[bool, bool, bool]]:
        """Brake towards and clamp at the safe joint box; return the limited q and which bound acted.

        Joint 2 is limited first; if it was, joint 1 is re-solved so the tool keeps the polar
        angle of the candidate point ``xc`` (the nearest point the limited elbow can reach),
        then joint 1 is limited in turn.
        """
        bounds = self.joint_bounds()
        q2, side2 = self._limit_joint(self.q[1], qc[1], bounds[1], dt)
        q1c = qc[0]
        if side2:
            q1c = math.atan2(xc[1], xc[0]) - math.atan2(self.l2 * math.sin(q2), self.l1 + self.l2 * math.cos(q2))
            q1c = self.q[0] + _wrap(q1c - self.q[0])
        q1, side1 = self._limit_joint(self.q[0], q1c, bounds[0], dt)
        floor_side = -1 if self.elbow > 0 else 1
        floor_active = self.q2_kmin > (self.lo[1] if self.elbow > 0 else -self.hi[1])
        kappa_hit = floor_active and side2 == floor_side
        return (q1, q2), (side1 != 0, side2 != 0 and not kappa_hit, kappa_hit)

    def _limit_joint(self, qi: float, qn: float, bounds: tuple[float, float], dt: float) -> tuple[float, int]:
        """Limit one joint's step from ``qi`` to ``qn`` [rad]; side -1/+1 says which bound acted."""
        lo, hi = bounds
        acc = self.cfg.safety.brake_decel
        v = (qn - qi) / dt
        vmax = math.sqrt(2.0 * acc * max(hi - qi, 0.0))
        vmin = -math.sqrt(2.0 * acc * max(qi - lo, 0.0))
        side = 0
        if v > vmax:
            v, side = vmax, 1
        elif v < vmin:
            v, side = vmin, -1
        qn = qi + v * dt
        # clamp into the box; a setpoint already outside may only move back in
        if qn > hi and qn > qi:
            qn, side = max(hi, qi), 1
        elif qn < lo and qn < qi:
            qn, side = min(lo, qi), -1
        return qn, side


#: Shortest and longest time step [s] a step may take (1e-5 s: a 100 kHz loop; a stalled loop
#: restarts from the measured pose anyway).
DT_MIN, DT_MAX = 1e-5, 1.0


def _nonsense(inp: ImpedanceInput, dt: float) -> str:
    """Why ``inp`` and ``dt`` cannot be stepped ("" if they can)."""
    if not DT_MIN <= dt <= DT_MAX:
        return f"dt {dt} s outside [{DT_MIN:g}, {DT_MAX:g}]"
    for name, t in (("t", inp.t), ("force_time", inp.force_time), ("damping_time", inp.damping_time)):
        if not -1.0 <= t <= TIME_MAX:
            return f"{name} {t} s outside [-1, {TIME_MAX:g}]"
    if not all(abs(a) <= ANGLE_MAX for a in inp.q):
        return f"q {inp.q} rad not finite or beyond {ANGLE_MAX} rad"
    return ""


def _wrap(a: float) -> float:
    """Wrap an angle difference into (-pi, pi] [rad]."""
    return math.atan2(math.sin(a), math.cos(a))
