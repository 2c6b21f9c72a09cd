"""The predictive supervisor rules (time to the boundary at the approach rate; services/supervisor/core.py)."""

from __future__ import annotations

import math

import pytest

from leadthrough.gains import Gains
from services.common.robot import kappa2
from services.supervisor.core import Supervisor

L = (0.325, 0.275)
DT = 0.005  # s, the chain period


def _approach(sup: Supervisor, q2_from: float, q2_to: float, seconds: float, q1: float = 0.0) -> list[float]:
    """B_c along an elbow motion from ``q2_from`` to ``q2_to`` [rad] in ``seconds`` [s]."""
    n = round(seconds / DT)
    out = []
    for k in range(n + 1):
        q2 = q2_from + (q2_to - q2_from) * k / n
        out.append(sup.step((q1, q2), k * DT).b_c)
    return out


def test_off_and_without_time_it_is_the_papers_supervisor(gains: Gains) -> None:
    paper = Supervisor(gains.supervisor, L)
    off = Supervisor(gains.supervisor.with_predictive(False), L)
    on = Supervisor(gains.supervisor.with_predictive(True), L)
    for i in range(60):
        q = (0.1, math.radians(5.0 + i))
        p = paper.step(q)
        assert off.step(q, i * DT).b_c == p.b_c
        o = on.step(q)  # no time: no rate estimate
        assert (o.b_c, o.b_j) == (p.b_c, p.b_j) or kappa2(q[1], *L) <= 0.04  # below the band tau is 0: full


def test_a_fast_approach_raises_the_damping_earlier_and_a_slow_one_does_not(gains: Gains) -> None:
    on = gains.supervisor.with_predictive(True)
    # elbow 60 -> 34 deg (kappa 0.27 -> 0.125, outside the paper's zone) in 0.2 s: fast, the
    # boundary (11 deg) ~0.2 s ahead
    fast = _approach(Supervisor(on, L), math.radians(60.0), math.radians(34.0), 0.2)
    assert fast[-1] > 0.5 * on.predictive.singularity.gain  # type: ignore[union-attr]
    assert Supervisor(gains.supervisor, L).step((0.0, math.radians(34.0))).b_c == 0.0
    # the same path in 10 s: slow, tau ~ 8 s
    slow = _approach(Supervisor(on, L), math.radians(60.0), math.radians(34.0), 10.0)
    assert max(slow) == 0.0
    # moving away from the boundary, fast: nothing
    away = _approach(Supervisor(on, L), math.radians(34.0), math.radians(60.0), 0.2)
    assert max(away[1:]) == pytest.approx(0.0, abs=1e-9)


def test_joint_rate_rules(gains: Gains) -> None:
    on = gains.supervisor.with_predictive(True)
    sup = Supervisor(on, L)
    # joint 1 from 60 to 85 deg (short of the paper's zone at 90) in 0.25 s: ~100 deg/s, 25 deg from the end
    n = 50
    b = [sup.step((math.radians(60.0 + 25.0 * k / n), math.radians(80.0)), k * DT).b_j for k in range(n + 1)]
    assert b[-1][0] > 0.5 * on.predictive.joints[0].gain and b[-1][1] == 0.0  # type: ignore[union-attr]
    assert Supervisor(gains.supervisor, L).step((math.radians(85.0), math.radians(80.0))).b_j == (0.0, 0.0)


def test_a_gap_or_a_backward_time_forgets_the_rate(gains: Gains) -> None:
    on = gains.supervisor.with_predictive(True)
    sup = Supervisor(on, L)
    _approach(sup, math.radians(60.0), math.radians(34.0), 0.2)
    q = (0.0, math.radians(34.0))
    assert sup.step(q, 0.2 + 0.5).b_c == 0.0  # 0.5 s gap > max_gap: no rate, the paper's (0 here)
    assert sup.step(q, 0.1).b_c == 0.0  # backwards
    assert sup.step((0.0, math.nan), 0.3).b_c == sup.b_c_max  # nonsense angles: the maximum


def test_gains_file_must_cover_the_predictive_maximum_in_the_fallback(gains: Gains) -> None:
    fb = gains.impedance.fallback_damping
    sup = Supervisor(gains.supervisor.with_predictive(True), L)
    assert fb.b_c >= sup.b_c_max and all(a >= b for a, b in zip(fb.b_j, sup.b_j_max, strict=True))
    low = gains.impedance.model_copy(update={"fallback_damping": fb.model_copy(update={"b_c": 250.0})})
    with pytest.raises(ValueError, match="fallback_damping"):
        Gains.model_validate({**gains.model_dump(by_alias=True), "impedance": low.model_dump()})
