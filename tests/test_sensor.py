"""Sensor core: tare, frame rotation, filtering, validity."""

from __future__ import annotations

import math

import pytest

from services.sensor.core import ForceProcessor, SensorConfig

DT = 0.001


def _proc(tare: int = 10) -> ForceProcessor:
    return ForceProcessor(SensorConfig(cutoff_hz=30.0, tare_time=tare * 1e-3), 200.0)


def test_tare_removes_bias_and_rotation_to_base_frame() -> None:
    p = _proc()
    for _ in range(10):
        assert p.step((0.5, -0.3), (0.0, 0.0), DT).taring
    assert p.bias == pytest.approx((0.5, -0.3))
    out = None
    for _ in range(500):
        # tool frame rotated by q1 + q2 = 90 deg: tool x is base y
        out = p.step((10.5, -0.3), (math.radians(30), math.radians(60)), DT)
    assert out is not None and out.valid and not out.taring
    assert out.force == pytest.approx((0.0, 10.0), abs=1e-6)


def test_filter_attenuates_high_frequency() -> None:
    p = _proc(tare=0)
    amp = []
    for k in range(2000):
        f = 10.0 * math.sin(2 * math.pi * 200.0 * k * DT)
        amp.append(abs(p.step((f, 0.0), (0.0, 0.0), DT).force[0]))
    assert max(amp[1000:]) < 10.0 * 0.05  # 200 Hz through two 30 Hz stages: < 5 %


@pytest.mark.parametrize("raw", [(float("nan"), 0.0), (0.0, float("inf")), (250.0, 0.0), (0.0, -201.0)])
def test_invalid_readings_give_invalid_zero_sample(raw: tuple[float, float]) -> None:
    p = _proc(tare=0)
    for _ in range(50):
        p.step((5.0, 0.0), (0.0, 0.0), DT)
    out = p.step(raw, (0.0, 0.0), DT)
    assert not out.valid and out.force == (0.0, 0.0)
    # the filter state was not polluted
    assert p.step((5.0, 0.0), (0.0, 0.0), DT).force[0] == pytest.approx(5.0, rel=0.2)


def test_nan_joint_angle_is_invalid() -> None:
    out = _proc(tare=0).step((1.0, 0.0), (float("nan"), 0.0), DT)
    assert not out.valid


@pytest.mark.parametrize("dt", [0.001, 0.005, 0.01])
def test_tare_lasts_the_same_time_at_any_rate(dt: float) -> None:
    """The tare is a time (0.2 s), not a sample count: a slower chain tares as fast."""
    p = ForceProcessor(SensorConfig(cutoff_hz=30.0, tare_time=0.2), 200.0)
    t = 0.0
    while p.step((0.5, -0.3), (0.0, 0.0), dt).taring:
        t += dt
        assert t < 1.0
    assert t == pytest.approx(0.2, abs=1e-9)  # the first tared sample comes 0.2 s in
    assert p.bias == pytest.approx((0.5, -0.3))


def test_no_tare_while_the_handle_is_held() -> None:
    p = _proc()
    for _ in range(100):
        out = p.step((0.5, -0.3), (0.0, 0.0), DT, held=True)
        assert out.taring and not out.valid and out.force == (0.0, 0.0)
    assert not p.tared
