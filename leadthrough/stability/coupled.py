"""The coupled two-joint models: the servo loop at the plant rate, the hand loop lifted to the chain rate.

Both are built by running the cores' difference equations once on *linear expressions*: a
signal is a matrix whose rows are coefficient vectors over the model's state and inputs, so
one pass of the code below over a period gives the state-space matrices of that period
exactly (no approximation beyond the linearisation about rest). The code therefore reads like
the cores it models; the derivation is in ``docs/stability.md``.

Plant, linearised about rest at the configuration ``q0`` (``d`` = deviations)::

    M_t dq'' = tau - B_v dq' - J^T (K_h J dq + B_h J dq') + J^T K_h p_a
    M_t = M(q0) + J_rotor N^2 + m_h J^T J          (the operator's arm mass rides on the handle)

with the hand as a spring-damper to its anchor ``p_a`` (exogenous) and its mass ``m_h``; the
force sensor sits between the handle and the robot and reads
``F = K_h (p_a - J dq) - B_h J dq' - m_h J dq''``. With a gear ``stiffness`` per joint the
joint is a two-mass system: the rotor (joint-side inertia ``J_rotor N^2``, viscous friction,
motor torque) drives the link through ``k_g (theta - q) + c_g (theta' - q')``; the encoder
reads the motor side ``theta``.

Servo timing (plant rate ``T``): the state at ``t_k`` is measured; the PID torque computed
from it acts from ``t_k + T + latency`` (``latency`` = plant_position + position_plant):
``d = n T + f`` with ``n >= 1``; during ``[t_k, t_{k+1})`` the torque ``u_{k-n-1}`` acts for
``f`` and ``u_{k-n}`` for ``T - f`` (exact delayed zero-order hold).

Hand chain (chain period ``T_c = N T``): at tick ``t_j`` the encoder angles and the raw force
are sampled; the sensor core's two first-order stages (``a = 1 - exp(-2 pi f_c T_c)``) filter
the force; the impedance core integrates ``(M_d/T_c + B) v+ = M_d/T_c v + F_f``,
``x_d+ = x_d + T_c v+`` and sends ``q_des = J^-1 x_d``, ``qd_des = J^-1 v`` for time
``t_s = t_j + T_c``. The position controller takes it over ``D`` plant samples after
``t_j`` (``D = max(N, ceil(transport / T))``: a transport below one chain period is absorbed)
and reconstructs ``r(t) = q_des + qd_des (t - t_s) + off (1 - (t - t_n) / T_c)`` with the
offset ``off`` to the previous reference at the take-over time ``t_n``, blended out over one
chain period, and ``r' = qd_des - off / T_c`` while blending (``services/position/core.py:
Reference``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np
from numpy.typing import NDArray

from leadthrough.stability.models import zoh_integrals

FloatArray = NDArray[np.float64]


# ---------------------------------------------------------------------- linear expressions


class Space:
    """Named slices of a model's state vector and input vector (expressions are rows over both)."""

    def __init__(self) -> None:
        self.states: dict[str, slice] = {}
        self.inputs: dict[str, slice] = {}
        self.n = 0
        self.m = 0

    def state(self, name: str, size: int) -> None:
        """Reserve ``size`` state entries called ``name``."""
        self.states[name] = slice(self.n, self.n + size)
        self.n += size

    def input(self, name: str, size: int) -> None:
        """Reserve ``size`` input entries called ``name``."""
        self.inputs[name] = slice(self.m, self.m + size)
        self.m += size

    def initial(self) -> dict[str, FloatArray]:
        """Every state and input as its own expression: identity rows, shape (size, n + m) each."""
        eye = np.eye(self.n + self.m)
        out = {k: eye[s] for k, s in self.states.items()}
        out.update({k: eye[self.n + s.start : self.n + s.stop] for k, s in self.inputs.items()})
        return out

    def zeros(self, size: int) -> FloatArray:
        """A zero expression of ``size`` rows."""
        return np.zeros((size, self.n + self.m))

    def matrices(self, new: dict[str, FloatArray]) -> tuple[FloatArray, FloatArray]:
        """``(A, B)`` of ``x+ = A x + B u`` from the expressions of every state after one period."""
        rows = np.zeros((self.n, self.n + self.m))
        for k, s in self.states.items():
            rows[s] = new[k]
        return rows[:, : self.n], rows[:, self.n :]

    def split(self, expr: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(C, D)`` of an output expression."""
        return expr[:, : self.n], expr[:, self.n :]


# ---------------------------------------------------------------------- plant


@dataclass(frozen=True)
class ArmLinear:
    """The arm at one configuration, small signal: everything the plant model needs (SI units).

    mass: link mass matrix M(q0) without rotors (2, 2); rotor: joint-side rotor inertia
    ``J_m N^2`` per joint; viscous: friction [N*m*s/rad]; jacobian: J(q0) (2, 2);
    hand_stiffness K_h [N/m], hand_damping B_h [N*s/m], hand_mass m_h [kg] (isotropic);
    gear_stiffness [N*m/rad] and gear_damping [N*m*s/rad] per joint (None: rigid joints);
    hand_on_robot: False leaves the operator's force off the joints (a hand that does not load
    the arm; the validation tests use it to show that such a model disagrees with the FMU).
    """

    mass: FloatArray
    rotor: FloatArray
    viscous: FloatArray
    jacobian: FloatArray
    hand_stiffness: float = 0.0
    hand_damping: float = 0.0
    hand_mass: float = 0.0
    gear_stiffness: FloatArray | None = None
    gear_damping: FloatArray | None = None
    hand_on_robot: bool = True

    @property
    def compliant(self) -> bool:
        """True when the joints have a gear stiffness (two-mass joints)."""
        return self.gear_stiffness is not None

    @property
    def order(self) -> int:
        """Continuous state size: (q, q') rigid, (q, theta, q', theta') compliant."""
        return 8 if self.compliant else 4


def plant_continuous(arm: ArmLinear) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Continuous plant ``x' = A x + B [tau; p_a]``, encoder ``C_enc x``, sensor force ``F = C_f x + D_f [tau; p_a]``.

    Shapes: A (n, n), B (n, 4), C_enc (2, n), and the force output as one (2, n + 4) matrix
    ``[C_f, D_f]`` (the hand mass makes the force depend on the acceleration, hence on tau).
    """
    jac = arm.jacobian
    on = 1.0 if arm.hand_on_robot else 0.0
    kh = on * arm.hand_stiffness * jac.T @ jac  # joint-side hand stiffness
    bh = on * arm.hand_damping * jac.T @ jac
    m_link = arm.mass + on * arm.hand_mass * jac.T @ jac
    z2 = np.zeros((2, 2))
    i2 = np.eye(2)
    bv = np.diag(arm.viscous)
    if not arm.compliant:
        m_t = m_link + np.diag(arm.rotor)
        mi = np.linalg.inv(m_t)
        a = np.block([[z2, i2], [-mi @ kh, -mi @ (bv + bh)]])
        b = np.block([[z2, z2], [mi, mi @ (on * arm.hand_stiffness * jac.T)]])
        c_enc = np.hstack([i2, z2])
        acc = a[2:, :], b[2:, :]  # q'' = acc_x x + acc_u u
        pos, vel = np.hstack([i2, z2]), np.hstack([z2, i2])
    else:
        assert arm.gear_stiffness is not None and arm.gear_damping is not None
        kg = np.diag(arm.gear_stiffness)
        cg = np.diag(arm.gear_damping)
        ml_i = np.linalg.inv(m_link)
        mr_i = np.diag(1.0 / arm.rotor)
        # x = (q, theta, q', theta'); link: M q'' = kg (theta - q) + cg (theta' - q') - hand
        # rotor: J_r theta'' = tau - bv theta' - kg (theta - q) - cg (theta' - q')
        a = np.zeros((8, 8))
        a[0:2, 4:6] = i2
        a[2:4, 6:8] = i2
        a[4:6, 0:2] = ml_i @ (-kg - kh)
        a[4:6, 2:4] = ml_i @ kg
        a[4:6, 4:6] = ml_i @ (-cg - bh)
        a[4:6, 6:8] = ml_i @ cg
        a[6:8, 0:2] = mr_i @ kg
        a[6:8, 2:4] = -mr_i @ kg
        a[6:8, 4:6] = mr_i @ cg
        a[6:8, 6:8] = mr_i @ (-cg - bv)
        b = np.zeros((8, 4))
        b[4:6, 2:4] = ml_i @ (on * arm.hand_stiffness * jac.T)
        b[6:8, 0:2] = mr_i
        c_enc = np.zeros((2, 8))
        c_enc[:, 2:4] = i2  # motor-side encoder
        acc = a[4:6, :], b[4:6, :]
        pos = np.zeros((2, 8))
        pos[:, 0:2] = i2
        vel = np.zeros((2, 8))
        vel[:, 4:6] = i2
    # F = K_h (p_a - J q) - B_h J q' - m_h J q''
    c_f = -arm.hand_stiffness * jac @ pos - arm.hand_damping * jac @ vel - arm.hand_mass * jac @ acc[0]
    d_f = np.hstack([z2, arm.hand_stiffness * i2]) - arm.hand_mass * jac @ acc[1]
    return a, b, c_enc, np.hstack([c_f, d_f])


@dataclass(frozen=True)
class Servo:
    """The position core's settings for both joints and the servo timing.

    kp, ki, kd, tau_d, ff_velocity, ff_acceleration: per joint (length 2); dt: plant period
    ``T`` [s]; delay: from the measurement to the torque acting [s], ``>= 0`` (the check uses
    one computation sample plus the declared transport; the in-process FMU runs have none).
    """

    kp: FloatArray
    ki: FloatArray
    kd: FloatArray
    tau_d: FloatArray
    ff_velocity: FloatArray
    ff_acceleration: FloatArray
    dt: float
    delay: float

    @property
    def split(self) -> tuple[int, float]:
        """``(n, f)``: ``delay = n T + f``, ``n >= 0``, ``0 <= f < T``."""
        if not (self.delay >= 0 and math.isfinite(self.delay) and self.dt > 0):
            raise ValueError(f"need a servo delay >= 0 and dt > 0, got {self.delay}, {self.dt}")
        n = math.floor(self.delay / self.dt + 1e-9)
        f = self.delay - n * self.dt
        if f < 1e-12 * self.dt:
            f = 0.0
        return n, f


class _Plant:
    """The plant's per-sample transition with the split held torque, precomputed."""

    def __init__(self, arm: ArmLinear, servo: Servo) -> None:
        a, b, self.c_enc, self.force = plant_continuous(arm)
        self.n_delay, f = servo.split
        self.e_f, self.g_f = zoh_integrals(a, b, f)
        self.e_r, self.g_r = zoh_integrals(a, b, servo.dt - f)
        self.order = a.shape[0]

    def step(self, x: FloatArray, u_old: FloatArray, u_new: FloatArray, p_a: FloatArray) -> FloatArray:
        """State after one period: ``u_old`` acts for the first ``f``, ``u_new`` for the rest."""
        x = self.e_f @ x + self.g_f @ np.vstack([u_old, p_a])
        return self.e_r @ x + self.g_r @ np.vstack([u_new, p_a])


def _declare_servo(space: Space, plant: _Plant) -> None:
    space.state("x", plant.order)
    space.state("u", 2 * (plant.n_delay + 1))  # u_{k-1}, ..., u_{k-n-1}
    space.state("i", 2)  # PID integral
    space.state("d", 2)  # filtered derivative
    space.state("e", 2)  # previous error
    space.state("qdr", 2)  # previous reference velocity (acceleration feedforward)


def _pid_step(
    s: dict[str, FloatArray], servo: Servo, e: FloatArray, qd_ref: FloatArray
) -> tuple[FloatArray, dict[str, FloatArray]]:
    """The position core's PID on expressions: torque and the updated PID states."""
    dt = servo.dt
    td = servo.tau_d[:, None]
    d = (td * s["d"] + servo.kd[:, None] * (e - s["e"])) / (td + dt)
    i = s["i"] + servo.ki[:, None] * e * dt
    u = (
        servo.kp[:, None] * e
        + i
        + d
        + servo.ff_velocity[:, None] * qd_ref
        + servo.ff_acceleration[:, None] * (qd_ref - s["qdr"]) / dt
    )
    return u, {"i": i, "d": d, "e": e, "qdr": qd_ref}


def _plant_step(s: dict[str, FloatArray], plant: _Plant, u: FloatArray, p_a: FloatArray) -> dict[str, FloatArray]:
    """Advance the plant one sample with the delayed torques and shift the torque memory."""
    n = plant.n_delay
    mem = s["u"]
    u_new = mem[2 * (n - 1) : 2 * n] if n else u  # u_{k-n}
    u_old = mem[2 * n : 2 * n + 2]  # u_{k-n-1}
    x = plant.step(s["x"], u_old, u_new, p_a)
    return {"x": x, "u": np.vstack([u, mem[: 2 * n]])}


# ---------------------------------------------------------------------- servo loop (plant rate)


def servo_loop(arm: ArmLinear, servo: Servo, joint: int) -> ct.StateSpace:
    """Loop-at-a-time servo loop of ``joint`` (0-based) at the plant rate, SISO.

    Broken at that joint's error: the input replaces ``r - q_enc`` in its PID, the output is
    its encoder angle; the other joint's servo stays closed (reference 0) and the hand stays
    on the handle (anchor fixed). Negative-feedback convention (``1 + L``); feedforward is
    outside the loop.
    """
    plant = _Plant(arm, servo)
    space = Space()
    _declare_servo(space, plant)
    space.input("e_in", 1)
    s = space.initial()
    q = plant.c_enc @ s["x"]
    e = -q
    e[joint] = s["e_in"][0]
    u, pid = _pid_step(s, servo, e, space.zeros(2))
    new = {**pid, **_plant_step(s, plant, u, space.zeros(2))}
    a, b = space.matrices(new)
    c, d = space.split(q[joint : joint + 1])
    return ct.ss(a, b, c, d, servo.dt)


# ---------------------------------------------------------------------- hand loop (chain rate)


@dataclass(frozen=True)
class Chain:
    """The hand chain's settings and timing.

    every: plant samples per chain period ``N``; takeover: plant samples ``D >= N`` from the
    chain tick to the position controller taking the setpoint over; cutoff_hz: the sensor
    filter's corner per stage [Hz]; mass: admittance mass per axis [kg] (2,); damping: the
    total Cartesian damping matrix B [N*s/m] (2, 2) at this configuration.
    """

    every: int
    takeover: int
    cutoff_hz: float
    mass: FloatArray
    damping: FloatArray

    def __post_init__(self) -> None:
        if self.every < 1 or self.takeover < self.every:
            raise ValueError(f"need every >= 1 and takeover >= every, got {self.every}, {self.takeover}")


@dataclass(frozen=True)
class HandModel:
    """The lifted hand loop at the chain rate.

    ``open``: inputs ``(w, p_a)`` (raw force fed to the sensor core [N], hand anchor [m],
    both base frame), outputs ``(F, x, q)`` (the sensor's force at the tick [N], the tool
    point's deviation [m], the encoder angles [rad]); the software loop closes with ``w = F``.
    """

    open: ct.StateSpace

    def loop(self) -> ct.StateSpace:
        """The loop broken at the measured force, ``w -> F`` (2 x 2), negative-feedback convention ``L = -G``."""
        g = self.open[0:2, 0:2]
        return ct.ss(g.A, g.B, -np.asarray(g.C), -np.asarray(g.D), g.dt)

    def closed(self) -> ct.StateSpace:
        """The closed loop ``p_a -> (F, x, q)`` (6 x 2)."""
        a, b, c, d = (np.asarray(m) for m in (self.open.A, self.open.B, self.open.C, self.open.D))
        if np.any(d[0:2, 0:2] != 0):
            raise ValueError("the sensor force must not feed through the same tick's force input")
        acl = a + b[:, 0:2] @ c[0:2, :]
        bcl = b[:, 2:4] + b[:, 0:2] @ d[0:2, 2:4]
        ccl = c + d[:, 0:2] @ c[0:2, :]
        dcl = d[:, 2:4] + d[:, 0:2] @ d[0:2, 2:4]
        return ct.ss(acl, bcl, ccl, dcl, self.open.dt)


def hand_model(arm: ArmLinear, servo: Servo, chain: Chain) -> HandModel:
    """Build the lifted hand loop of one configuration and operator (see the module docstring)."""
    plant = _Plant(arm, servo)
    n_c = chain.every
    t = servo.dt
    t_c = n_c * t
    q_back, m_take = divmod(chain.takeover, n_c)  # S_j is taken in period j + q_back, sub-sample m_take
    space = Space()
    _declare_servo(space, plant)
    space.state("rq", 2)  # active setpoint q_des [rad]
    space.state("rv", 2)  # its qd_des [rad/s]
    space.state("off", 2)  # offset being blended out [rad]
    space.state("queue", 4 * (q_back + 1))  # setpoints in flight (q_des, qd_des), newest first
    space.state("s1", 2)  # sensor filter stages [N]
    space.state("s2", 2)
    space.state("xd", 2)  # impedance x_d [m]
    space.state("vd", 2)  # and v [m/s]
    space.input("w", 2)
    space.input("p_a", 2)
    s = space.initial()
    j_inv = np.linalg.inv(arm.jacobian)
    # --- outputs at the tick (before anything moves)
    xu = np.vstack([s["x"], s["u"][2 * plant.n_delay : 2 * plant.n_delay + 2], s["p_a"]])
    force = plant.force @ xu  # the torque acting just before t_j is u_{k-n-1}
    c_pos = _tool_position(arm, plant.order)
    outputs = np.vstack([force, arm.jacobian @ c_pos @ s["x"], plant.c_enc @ s["x"]])
    # --- the chain at the tick: sensor filter, admittance, setpoint into the queue
    a_f = 1.0 - math.exp(-2.0 * math.pi * chain.cutoff_hz * t_c)
    s1 = s["s1"] + a_f * (s["w"] - s["s1"])
    s2 = s["s2"] + a_f * (s1 - s["s2"])
    m_dt = np.diag(chain.mass / t_c)
    vd = np.asarray(np.linalg.solve(m_dt + chain.damping, m_dt @ s["vd"] + s2), dtype=np.float64)
    xd = s["xd"] + t_c * vd
    setpoint = np.vstack([j_inv @ xd, j_inv @ vd])
    queue = np.vstack([setpoint, s["queue"][: 4 * q_back]])
    s.update({"s1": s1, "s2": s2, "xd": xd, "vd": vd, "queue": queue})
    lead = chain.takeover * t - t_c  # t_n - t_s >= 0: how far past its time a setpoint is taken
    for i in range(n_c):
        if i == m_take:  # Reference.take: the old reference at t_n minus the new one there
            old = s["rq"] + s["rv"] * (t_c + lead)
            new_q, new_v = s["queue"][4 * q_back : 4 * q_back + 2], s["queue"][4 * q_back + 2 : 4 * q_back + 4]
            s.update({"off": old - (new_q + new_v * lead), "rq": new_q, "rv": new_v})
        since = (i - m_take) % n_c  # plant samples since the take-over
        left = 1.0 - since / n_c
        r = s["rq"] + s["rv"] * (since * t + lead) + s["off"] * left
        qd_r = s["rv"] - s["off"] / t_c
        e = r - plant.c_enc @ s["x"]
        u, pid = _pid_step(s, servo, e, qd_r)
        s.update(pid)
        s.update(_plant_step(s, plant, u, s["p_a"]))
    a, b = space.matrices(s)
    c, d = space.split(outputs)
    a, b, c = drop_dead_states(a, b, c)
    return HandModel(ct.ss(a, b, c, d, t_c))


def drop_dead_states(a: FloatArray, b: FloatArray, c: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Remove states that nothing reads: their column of ``A`` (among the kept states) and of ``C`` is zero.

    Lifting overwrites some states within the period (the torque memory, the previous error,
    the queue's oldest entry); they are exact zeros of the lifted map, so this changes no
    response and no pole other than removing eigenvalues at 0.
    """
    keep = np.ones(a.shape[0], dtype=bool)
    read_by_output = np.any(c != 0, axis=0)
    while True:
        read = np.any(a[keep] != 0, axis=0) | read_by_output
        new = keep & read
        if np.array_equal(new, keep):
            break
        keep = new
    return a[np.ix_(keep, keep)], b[keep], c[:, keep]


def _tool_position(arm: ArmLinear, order: int) -> FloatArray:
    """Selects the link angles ``q`` from the continuous state (2, order)."""
    sel = np.zeros((2, order))
    sel[:, 0:2] = np.eye(2)
    return sel
