"""Position controller core: PID response, saturation, anti-windup, fail-safe."""

from __future__ import annotations

import math

import pytest

from leadthrough.gains import Gains
from services.position.core import JointGains, PositionConfig, PositionController, PositionInput

DT = 0.001


def _sim(
    ctrl: PositionController,
    target: float,
    n: int,
    inertia: float = 0.2,
    friction: float = 0.5,
    t_sp_stale_after: float | None = None,
) -> tuple[list[float], list[float]]:
    """Single-joint rigid inertia [kg*m^2] with viscous friction, semi-implicit Euler at DT."""
    q = qd = 0.0
    qs, taus = [], []
    for k in range(n):
        t = k * DT
        ts = t if t_sp_stale_after is None or t < t_sp_stale_after else t_sp_stale_after
        out = ctrl.step(PositionInput(t=t, q=(q,), q_des=(target,), qd_des=(0.0,), setpoint_time=ts), DT)
        tau = out.torque[0]
        for _ in range(10):
            qd += (tau - friction * qd) / inertia * DT / 10
            q += qd * DT / 10
        qs.append(q)
        taus.append(tau)
    return qs, taus


def _one(kp: float = 900.0, ki: float = 6000.0, kd: float = 18.0, tmax: float = 30.0) -> PositionController:
    return PositionController(PositionConfig(joints=[JointGains(kp=kp, ki=ki, kd=kd)]), (tmax,))


def test_step_response_settles_without_steady_error() -> None:
    qs, _ = _sim(_one(), 0.01, 1500)
    assert qs[-1] == pytest.approx(0.01, rel=1e-3)
    assert max(qs) < 0.01 * 1.4  # bounded overshoot
    k_settle = next(k for k in range(len(qs)) if all(abs(q - 0.01) < 2e-4 for q in qs[k:]))
    assert k_settle * DT < 0.5


def test_integral_removes_constant_disturbance() -> None:
    ctrl = _one()
    q = 0.0
    qd = 0.0
    for k in range(3000):
        out = ctrl.step(PositionInput(t=k * DT, q=(q,), q_des=(0.0,), qd_des=(0.0,), setpoint_time=k * DT), DT)
        tau = out.torque[0] - 5.0  # constant load torque
        qd += (tau - 0.5 * qd) / 0.2 * DT
        q += qd * DT
    assert abs(q) < 1e-5


def test_torque_saturates() -> None:
    _, taus = _sim(_one(tmax=30.0), 1.0, 50)
    assert max(taus) == pytest.approx(30.0)
    assert all(abs(t) <= 30.0 for t in taus)


def _naive_windup_overshoot(big: float, tmax: float) -> float:
    """The same PID without anti-windup (integrating always), same plant: the reference."""
    kp, ki, kd, tau_d = 900.0, 6000.0, 18.0, 0.0008
    q = qd = integ = d = 0.0
    e_prev = big
    qmax = 0.0
    for _ in range(4000):
        e = big - q
        d = (tau_d * d + kd * (e - e_prev)) / (tau_d + DT)
        integ += ki * e * DT
        tau = max(-tmax, min(tmax, kp * e + integ + d))
        e_prev = e
        for _ in range(10):
            qd += (tau - 0.5 * qd) / 0.2 * DT / 10
            q += qd * DT / 10
        qmax = max(qmax, q)
    return qmax - big


def test_anti_windup_limits_overshoot() -> None:
    """A big step saturates the motor for a long time. With conditional integration the
    overshoot is that of the PD part alone (torque-limited braking); integrating always
    winds up and overshoots far more."""
    big, tmax = 1.0, 10.0
    qs, taus = _sim(_one(tmax=tmax), big, 4000)
    assert sum(1 for t in taus if abs(t) >= tmax) > 100  # really saturated
    pd, _ = _sim(_one(ki=0.0, tmax=tmax), big, 4000)
    overshoot, overshoot_pd = max(qs) - big, max(pd) - big
    assert overshoot < overshoot_pd + 0.01
    assert _naive_windup_overshoot(big, tmax) > overshoot + 0.1
    assert qs[-1] == pytest.approx(big, rel=1e-3)


def test_stale_setpoint_holds_measured_position() -> None:
    ctrl = _one()
    qs, _ = _sim(ctrl, 0.5, 1500, t_sp_stale_after=0.05)
    q_at_stale = qs[int((0.05 + 0.02) / DT)]
    assert qs[-1] == pytest.approx(q_at_stale, abs=0.02)
    assert abs(qs[-1] - 0.5) > 0.1  # it did not go on to the old target


def test_nan_measurement_gives_zero_torque_and_fault() -> None:
    ctrl = _one()
    out = ctrl.step(PositionInput(t=0.0, q=(float("nan"),), q_des=(0.0,), qd_des=(0.0,), setpoint_time=0.0), DT)
    assert out.torque == (0.0,) and not out.enable and out.fault


def test_nan_setpoint_holds() -> None:
    ctrl = _one()
    out = ctrl.step(PositionInput(t=0.0, q=(0.1,), q_des=(float("nan"),), qd_des=(0.0,), setpoint_time=0.0), DT)
    assert out.holding and all(math.isfinite(t) for t in out.torque)


def test_disable_gives_zero_torque() -> None:
    ctrl = _one()
    out = ctrl.step(PositionInput(t=0.0, q=(0.0,), q_des=(1.0,), qd_des=(0.0,), setpoint_time=0.0, enable=False), DT)
    assert out.torque == (0.0,) and not out.enable


def test_wrong_length_rejected(gains: Gains) -> None:
    ctrl = PositionController(gains.position, (60.0, 30.0))
    with pytest.raises(ValueError, match="2 entries"):
        ctrl.step(PositionInput(t=0.0, q=(0.0,), q_des=(0.0, 0.0), qd_des=(0.0, 0.0), setpoint_time=0.0), DT)
    with pytest.raises(ValueError, match="torque limits"):
        PositionController(gains.position, (60.0,))
