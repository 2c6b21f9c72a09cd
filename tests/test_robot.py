"""Robot model: FK/IK, Jacobian, dexterity, dynamics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common.robot import PlanarArm, fk2, ik2, jac2, kappa2, kappa_of

angles1 = st.floats(min_value=-math.radians(110), max_value=math.radians(110))
angles2 = st.floats(min_value=math.radians(2), max_value=math.radians(130))


@settings(max_examples=300, deadline=None)
@given(q1=angles1, q2=angles2, branch=st.sampled_from([1.0, -1.0]))
def test_fk_ik_round_trip_both_elbow_branches(arm: PlanarArm, q1: float, q2: float, branch: float) -> None:
    q = np.array([q1, branch * q2])
    x = arm.fk(q)
    q_back = arm.ik(x, elbow=branch)
    np.testing.assert_allclose(q_back, q, atol=1e-7)
    np.testing.assert_allclose(arm.fk(q_back), x, atol=1e-9)


def test_ik_projects_unreachable_points(arm: PlanarArm) -> None:
    q = arm.ik(np.array([2.0, 0.0]))
    np.testing.assert_allclose(q, [0.0, 0.0], atol=1e-12)
    assert np.all(np.isfinite(arm.ik(np.array([0.0, 0.0]))))


@settings(max_examples=100, deadline=None)
@given(q1=angles1, q2=st.floats(min_value=-2.2, max_value=2.2))
def test_jacobian_matches_finite_differences(arm: PlanarArm, q1: float, q2: float) -> None:
    q = np.array([q1, q2])
    h = 1e-6
    num = np.column_stack([(arm.fk(q + h * e) - arm.fk(q - h * e)) / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(arm.jacobian(q), num, atol=1e-8)
    j = jac2(q1, q2, *arm.lengths)
    np.testing.assert_allclose(np.array(j).reshape(2, 2), arm.jacobian(q), atol=1e-14)
    np.testing.assert_allclose(fk2(q1, q2, *arm.lengths), arm.fk(q), atol=1e-14)


def test_kappa_properties(arm: PlanarArm) -> None:
    l1, l2 = arm.lengths
    assert arm.kappa(np.array([0.3, 0.0])) == pytest.approx(0.0, abs=1e-12)
    for q2 in np.radians([5, 20, 45, 90, 120]):
        k = arm.kappa(np.array([0.0, q2]))
        assert arm.kappa(np.array([0.0, -q2])) == pytest.approx(k, rel=1e-12)  # symmetric in q2
        for q1 in (-1.5, 0.4, 1.9):  # independent of q1
            assert arm.kappa(np.array([q1, q2])) == pytest.approx(k, rel=1e-10)
        assert kappa2(q2, l1, l2) == pytest.approx(k, rel=1e-10)


def test_kappa_reference_values(arm: PlanarArm) -> None:
    """Figures from the shared notes (L1 = 0.325, L2 = 0.275 m)."""
    for deg, ref in ((5, 0.018), (10, 0.036), (20, 0.072), (30, 0.110), (45, 0.170), (90, 0.405)):
        assert arm.kappa(np.array([0.0, math.radians(deg)])) == pytest.approx(ref, abs=6e-4)


def test_kappa_of_matches_svd() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        m = rng.normal(size=(2, 2))
        s = np.linalg.svd(m, compute_uv=False)
        assert kappa_of(*m.ravel()) == pytest.approx(s[1] / s[0], rel=1e-9, abs=1e-12)


def test_q2_at_kappa_inverts_kappa(arm: PlanarArm) -> None:
    for k in (0.01, 0.025, 0.04, 0.12, 0.3):
        assert arm.kappa(np.array([0.0, arm.q2_at_kappa(k)])) == pytest.approx(k, rel=1e-9)


def test_ik2_keeps_branch() -> None:
    _q1, q2 = ik2(0.3, 0.3, 0.325, 0.275, -1.0)
    assert q2 < 0


def test_mass_matrix_symmetric_positive_and_energy_consistent(arm: PlanarArm) -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.uniform(-2, 2, 2)
        m = arm.mass_matrix(q)
        np.testing.assert_allclose(m, m.T)
        assert np.all(np.linalg.eigvalsh(m) > 0)
    # d/dt(1/2 qd' M qd) = qd' tau when tau = M qdd + C qd (passivity of C)
    q, qd = np.array([0.2, 0.9]), np.array([1.1, -0.7])
    h = 1e-6
    mdot = (arm.mass_matrix(q + h * qd) - arm.mass_matrix(q - h * qd)) / (2 * h)
    assert qd @ (0.5 * mdot @ qd - arm.coriolis(q, qd)) == pytest.approx(0.0, abs=1e-9)


def test_max_link_inertia_at_stretched_arm(arm: PlanarArm) -> None:
    m = arm.max_link_inertia()
    np.testing.assert_allclose(m, np.diag(arm.mass_matrix(np.zeros(2), include_rotor=False)), rtol=1e-9)
