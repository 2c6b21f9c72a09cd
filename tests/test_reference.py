"""The 1 kHz reference from a 200 Hz setpoint stream has no steps, and who drives is decided by mode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.position.core import Reference, SetpointArbiter

DT = 0.001  # s, servo period
T = 0.005  # s, chain period


def _setpoints(n_ticks: int, accel: float) -> list[tuple[float, float]]:
    """Setpoints as the impedance's backward Euler makes them under a steady push: the
    velocity grows by ``accel * T`` each tick, the position by ``T`` times the new velocity."""
    q = v = 0.0
    out = []
    for j in range(n_ticks):
        if 20 <= j < 60:
            v += accel * T
        elif j >= 60:
            v = max(v - accel * T, 0.0)
        q += T * v
        out.append((q, v))
    return out


def _follow(ref: Reference | None, sps: list[tuple[float, float]], ticks: int = 5) -> np.ndarray:
    """The reference at every servo cycle when setpoint j (for time j T) takes over at its
    time, as the position node does. ``ref`` None: a reference that jumps to each new setpoint
    and extrapolates it (what the blend replaces)."""
    out = []
    for k in range(len(sps) * ticks):
        t = k * DT
        j, first = divmod(k, ticks)
        q, qd = sps[j]
        if ref is not None:
            if first == 0:
                ref.take(t, (q,), (qd,), t)
            out.append(ref.at(t)[0][0])
        else:
            out.append(q + qd * (t - j * T))
    return np.asarray(out)


def test_reference_has_no_steps() -> None:
    """Each cycle the reference moves by its velocity times the period and no more than the
    acceleration spread over one chain period adds (a T DT); a reference that jumps to each new
    setpoint moves by an extra a T (T - DT) at every tick: a step, 2 x larger at 200 Hz / 1 kHz."""
    accel = 4.0  # m/s^2 (rad/s^2): far more than a hand gives a 25 kg admittance
    sps = _setpoints(100, accel)
    speed = np.repeat([abs(v) for _, v in sps], 5)[1:] * DT
    smooth = np.abs(np.diff(_follow(Reference(1, blend=T, horizon=0.02), sps))) - speed
    jumpy = np.abs(np.diff(_follow(None, sps))) - speed
    assert smooth.max() <= 2.2 * accel * T * DT, smooth.max()
    assert jumpy.max() >= 0.9 * accel * T * (T - DT)
    assert jumpy.max() >= 1.9 * smooth.max()


def test_reference_extrapolates_along_the_velocity_and_stops_at_the_horizon() -> None:
    ref = Reference(2, blend=T, horizon=0.02)
    ref.take(0.0, (1.0, -1.0), (0.1, 0.2), 0.0)
    q, qd = ref.at(0.004)
    assert q == pytest.approx((1.0004, -0.9992)) and qd == pytest.approx((0.1, 0.2))
    q, qd = ref.at(1.0)  # stale: frozen at the horizon, no velocity
    assert q == pytest.approx((1.002, -0.996)) and qd == (0.0, 0.0)


def test_reference_blend_is_continuous_at_the_switch() -> None:
    ref = Reference(1, blend=T, horizon=0.02)
    ref.take(0.0, (0.0,), (1.0,), 0.0)
    before = ref.at(0.005)[0][0]
    ref.take(0.005, (0.01,), (0.0,), 0.005)  # 5 mm jump in the new setpoint
    assert ref.at(0.005)[0][0] == pytest.approx(before)
    assert ref.at(0.005 + T)[0][0] == pytest.approx(0.01)


def test_reference_rejects_bad_settings() -> None:
    with pytest.raises(ValueError):
        Reference(1, blend=-1.0, horizon=0.02)
    with pytest.raises(ValueError):
        Reference(1, blend=T, horizon=math.inf)


def test_arbiter_replay_beats_guiding_beats_idle() -> None:
    a = SetpointArbiter(holdoff=0.05)
    assert a.admits("guiding", 0.0) and a.admits("idle", 0.0)
    a.note("replay", 1.0)
    assert a.admits("replay", 1.0) and not a.admits("guiding", 1.02) and not a.admits("idle", 1.04)
    assert a.admits("guiding", 1.06)  # the replay went quiet: guiding drives again
    assert a.prefer("replay", "guiding") and a.prefer("hold", "idle") and not a.prefer("idle", "guiding")
