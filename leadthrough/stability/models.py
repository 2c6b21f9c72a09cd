"""SISO building blocks: one joint's servo loop, force filter, admittance (python-control objects).

The check itself uses the coupled two-joint models of ``leadthrough/stability/coupled.py``;
these decoupled ones are independently derived references (the NOTES reference case, scipy
cross-checks, the cores' recursions) and the decoupled model that the FMU validation shows to
be wrong for the coupled arm.

Every function is pure: numbers in, a :class:`control.StateSpace` (or numbers) out. All
systems are discrete with sample time ``dt`` [s] unless the docstring says otherwise.
Signals: joint angle ``q`` [rad], joint velocity ``qd`` [rad/s], torque ``u`` [N*m], force
``F`` [N], Cartesian position ``x`` [m] (along one principal direction).

The models reproduce the cores' difference equations exactly:

* position PID (``services/position/core.py``): ``I_k = I_{k-1} + ki dt e_k``,
  ``D_k = (tau_d D_{k-1} + kd (e_k - e_{k-1})) / (tau_d + dt)``, ``u_k = kp e_k + I_k + D_k``
  (the core's velocity and acceleration feedforward act outside the loop broken here);
* force filter (``services/sensor/core.py``): two stages ``s += a (u - s)``,
  ``a = 1 - exp(-2 pi f_c dt)``;
* admittance (``services/impedance/core.py``): ``(M/dt + B) v_k = M/dt v_{k-1} + F_k``,
  ``x_k = x_{k-1} + dt v_k``.

The plant ``1 / (J s^2 + b s)`` is discretised exactly for a zero-order-hold torque that
reaches the motor ``delay`` seconds after it was computed (any real ``delay >= 0``): the
integer part of ``delay / dt`` is a chain of ``z^-1``, the fractional part is the standard
delayed-ZOH discretisation (Åström & Wittenmark, *Computer-Controlled Systems*, sec. 2.3),
so no Padé approximation is involved in the servo loop.
"""

from __future__ import annotations

import math

import control as ct
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def _ss(a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray, dt: float) -> ct.StateSpace:
    return ct.ss(np.atleast_2d(a), np.atleast_2d(b), np.atleast_2d(c), np.atleast_2d(d), dt)


def zoh_integrals(a: FloatArray, b: FloatArray, h: float) -> tuple[FloatArray, FloatArray]:
    """``(exp(A h), int_0^h exp(A s) ds B)`` for ``A`` (n, n) and ``B`` (n, m), ``h >= 0`` [s]."""
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a * h
    big[:n, n:] = b * h
    e = scipy.linalg.expm(big)
    return e[:n, :n], e[:n, n:]


def delay_chain(n: int, dt: float) -> ct.StateSpace:
    """``z^-n`` as a SISO state-space system (identity gain when ``n == 0``)."""
    if n < 0:
        raise ValueError(f"delay must be >= 0 samples, got {n}")
    if n == 0:
        return _ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1)), dt)
    a = np.eye(n, k=-1)
    b = np.zeros((n, 1))
    b[0, 0] = 1.0
    c = np.zeros((1, n))
    c[0, -1] = 1.0
    return _ss(a, b, c, np.zeros((1, 1)), dt)


def joint_plant(inertia: float, viscous: float, dt: float, delay: float) -> ct.StateSpace:
    """Exact discretisation of ``q = u / (J s^2 + b s)`` with a delayed zero-order-hold input.

    ``inertia`` J [kg*m^2] > 0, ``viscous`` b [N*m*s/rad] >= 0, sample time ``dt`` [s],
    ``delay`` [s] >= 0 from the sample at which ``u`` is computed to the moment it acts.
    Input ``u_k`` [N*m]; outputs ``(q_k, qd_k)`` [rad, rad/s] at the sample instants, shape
    (2 outputs, 1 input). With ``delay = 0`` this is the usual ZOH equivalent.
    """
    if inertia <= 0 or viscous < 0 or dt <= 0 or delay < 0:
        raise ValueError("need inertia > 0, viscous >= 0, dt > 0, delay >= 0")
    a = np.array([[0.0, 1.0], [0.0, -viscous / inertia]])
    b = np.array([[0.0], [1.0 / inertia]])
    n_int = math.floor(delay / dt + 1e-9)
    frac = max(delay - n_int * dt, 0.0)
    if frac < 1e-12 * dt:
        frac = 0.0
    phi, _ = zoh_integrals(a, b, dt)
    if frac == 0.0:
        _, gamma0 = zoh_integrals(a, b, dt)
        plant = _ss(phi, gamma0, np.eye(2), np.zeros((2, 1)), dt)
    else:
        # x+ = Phi x + G0 u_k + G1 u_{k-1}: u_{k-1} acts for the first `frac` of the period
        e_rest, gamma0 = zoh_integrals(a, b, dt - frac)
        _, g_frac = zoh_integrals(a, b, frac)
        gamma1 = e_rest @ g_frac
        aa = np.zeros((3, 3))
        aa[:2, :2] = phi
        aa[:2, 2:] = gamma1
        bb = np.zeros((3, 1))
        bb[:2, :] = gamma0
        bb[2, 0] = 1.0
        cc = np.zeros((2, 3))
        cc[:2, :2] = np.eye(2)
        plant = _ss(aa, bb, cc, np.zeros((2, 1)), dt)
    if n_int:
        plant = ct.series(delay_chain(n_int, dt), plant)
    return plant


def pid(kp: float, ki: float, kd: float, tau_d: float, dt: float) -> ct.StateSpace:
    """The position core's discrete PID from error ``e`` [rad] to torque ``u`` [N*m].

    ``C(z) = kp + ki dt z / (z - 1) + kd (z - 1) / ((tau_d + dt) z - tau_d)``: the integral is
    updated before it is used (``I += ki e dt``), the derivative is the backward-Euler
    filtered difference of the error, exactly as coded (anti-windup inactive: small signal).
    """
    z = ct.tf([1.0, 0.0], [1.0], dt)
    c = kp + ki * dt * z / (z - 1) + kd * (z - 1) / ((tau_d + dt) * z - tau_d)
    return ct.ss(c)


def servo_loop(
    inertia: float, viscous: float, kp: float, ki: float, kd: float, tau_d: float, dt: float, delay: float
) -> ct.StateSpace:
    """Open servo loop ``L = P_q(z) C(z)`` from error [rad] to measured angle [rad], SISO.

    ``delay`` [s]: everything between sampling ``q_k`` and the torque acting (the computation
    sample plus the transport latencies), see :func:`joint_plant`.
    """
    plant = joint_plant(inertia, viscous, dt, delay)
    return ct.series(pid(kp, ki, kd, tau_d, dt), plant[0, 0])


def force_filter(cutoff_hz: float, dt: float) -> ct.StateSpace:
    """The sensor core's two first-order stages, ``(a z / (z - (1 - a)))^2``, unit DC gain."""
    a = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)
    stage = ct.tf([a, 0.0], [1.0, -(1.0 - a)], dt)
    return ct.ss(stage * stage)


def admittance(mass: float, damping: float, dt: float) -> ct.StateSpace:
    """Backward-Euler admittance from force [N] to desired position [m] (one Cartesian direction).

    ``X(z) / F(z) = dt / (1 - z^-1) * 1 / (M/dt + B - M/dt z^-1)``.
    """
    z = ct.tf([1.0, 0.0], [1.0], dt)
    m = mass / dt
    vel = z / ((m + damping) * z - m)
    pos = dt * z / (z - 1)
    return ct.ss(vel * pos)


def fractional_delay(samples: float, dt: float) -> ct.StateSpace:
    """A delay of ``samples`` >= 0 (real) sample periods on a sampled signal.

    The integer part is ``z^-n``; a fractional remainder is a first-order Thiran all-pass
    ``(a + z^-1) / (1 + a z^-1)``, ``a = (1 - d) / (1 + d)`` with ``d`` in [1, 2) (one integer
    sample is folded into it when available): unit gain at every frequency and a maximally flat
    group delay ``d`` at low frequency.
    """
    if samples < 0:
        raise ValueError(f"delay must be >= 0, got {samples}")
    n = math.floor(samples + 1e-9)
    frac = samples - n
    if frac < 1e-9:
        return delay_chain(n, dt)
    if n >= 1:
        d, n = 1.0 + frac, n - 1
    else:
        d = frac
    a = (1.0 - d) / (1.0 + d)
    thiran = ct.ss(ct.tf([a, 1.0], [1.0, a], dt))
    return ct.series(delay_chain(n, dt), thiran) if n else thiran
