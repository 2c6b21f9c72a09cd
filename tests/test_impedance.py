"""Impedance core: admittance dynamics, damping inputs, fail-safe and the safety layer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from leadthrough.gains import Gains, safety_limits
from services.common.robot import PlanarArm, fk2, kappa2
from services.impedance.core import Impedance, ImpedanceInput, ImpedanceOutput

DT = 0.001


def _imp(arm: PlanarArm, gains: Gains, **changes: object) -> Impedance:
    safety = gains.impedance.safety.model_copy(update=changes.pop("safety", {}))  # type: ignore[arg-type]
    cfg = gains.impedance.model_copy(update={"force_deadband": 0.0, "safety": safety, **changes})
    return Impedance.for_arm(cfg, arm, safety_limits(arm.config, gains.model_copy(update={"impedance": cfg})))


def _run(
    imp: Impedance,
    q0: tuple[float, float],
    force: tuple[float, float] | list[tuple[float, float]],
    n: int,
    b_c: float = 0.0,
    b_j: tuple[float, float] = (0.0, 0.0),
    t0: float = 0.0,
    stale_force_after: float | None = None,
    damping: bool = True,
) -> list[ImpedanceOutput]:
    outs = []
    for k in range(n):
        t = t0 + k * DT
        f = force[k] if isinstance(force, list) else force
        ft = t if stale_force_after is None or t < stale_force_after else stale_force_after
        outs.append(
            imp.step(
                ImpedanceInput(
                    t=t,
                    q=q0,
                    force=f,
                    force_valid=True,
                    force_time=ft,
                    b_c=b_c,
                    b_j=b_j,
                    damping_time=t if damping else -1.0,
                ),
                DT,
            )
        )
    return outs


Q0 = (0.0, math.radians(90))


def test_steady_velocity_and_time_constant(arm: PlanarArm, gains: Gains) -> None:
    imp = _imp(arm, gains)
    f, m, b = 10.0, 25.0, 125.0
    outs = _run(imp, Q0, (f, 0.0), 2000)
    vx = np.array([o.v_des[0] for o in outs])
    assert vx[-1] == pytest.approx(f / b, rel=0.01)
    k63 = int(np.argmax(vx >= (1 - math.exp(-1)) * f / b))
    assert (k63 + 1) * DT == pytest.approx(m / b, rel=0.01)
    assert max(abs(o.v_des[1]) for o in outs) < 1e-9


def test_more_damping_slows_by_expected_factor(arm: PlanarArm, gains: Gains) -> None:
    slow = _run(_imp(arm, gains), Q0, (10.0, 0.0), 1200, b_c=250.0)
    assert slow[-1].v_des[0] == pytest.approx(10.0 / 375.0, rel=0.01)  # B_d + B_c = 375
    fast = _run(_imp(arm, gains), Q0, (10.0, 0.0), 1200, b_c=0.0)
    assert fast[-1].v_des[0] / slow[-1].v_des[0] == pytest.approx(3.0, rel=0.01)


def test_setpoint_stays_put_without_force(arm: PlanarArm, gains: Gains) -> None:
    outs = _run(_imp(arm, gains), Q0, (0.0, 0.0), 500)
    np.testing.assert_allclose(outs[-1].q_des, Q0, atol=1e-12)
    np.testing.assert_allclose(outs[-1].x_des, fk2(*Q0, *arm.lengths), atol=1e-12)


def test_deadband_removes_small_forces(arm: PlanarArm, gains: Gains) -> None:
    imp = Impedance.for_arm(gains.impedance, arm, safety_limits(arm.config, gains))  # shipped deadband 0.5 N
    outs = _run(imp, Q0, (0.3, -0.2), 500)
    np.testing.assert_allclose(outs[-1].q_des, Q0, atol=1e-12)


def test_joint_damping_mapping_matches_numpy(arm: PlanarArm, gains: Gains) -> None:
    imp = _imp(arm, gains)
    _run(imp, Q0, (0.0, 0.0), 1)
    c = imp._mapped_joint_damping(10.0, 20.0)
    jinv = np.linalg.inv(arm.jacobian(np.array(Q0)))
    ref = jinv.T @ np.diag([10.0, 20.0]) @ jinv
    np.testing.assert_allclose([c[0], c[1], c[2]], [ref[0, 0], ref[0, 1], ref[1, 1]], rtol=1e-9)


def test_mapped_joint_damping_bounded_near_singularity(arm: PlanarArm, gains: Gains) -> None:
    imp = _imp(arm, gains, safety={"enabled": False})
    _run(imp, (0.0, 1e-4), (0.0, 0.0), 1)
    c11, c12, c22 = imp._mapped_joint_damping(25.0, 25.0)
    lmax = 0.5 * (c11 + c22 + math.sqrt((c11 - c22) ** 2 + 4 * c12 * c12))
    assert lmax <= gains.impedance.joint_damping_cartesian_max * (1 + 1e-9)
    assert all(math.isfinite(v) for v in (c11, c12, c22))


def test_stale_force_stops_the_setpoint(arm: PlanarArm, gains: Gains) -> None:
    imp = _imp(arm, gains)
    outs = _run(imp, Q0, (10.0, 0.0), 1100, stale_force_after=1.0)
    k_stale = next(k for k, o in enumerate(outs) if o.force_stale)
    assert k_stale - 1000 in (round(gains.impedance.force_timeout / DT), round(gains.impedance.force_timeout / DT) + 1)
    assert outs[k_stale].stopping
    v_before = outs[k_stale - 1].v_des[0]
    assert v_before == pytest.approx(10.0 / 125.0, rel=0.02)
    # at rest (< 1 mm/s) within 30 ms of detection, i.e. 50 ms after the last sample
    assert abs(outs[k_stale + 30].v_des[0]) < 1e-3
    assert all(outs[k + 1].v_des[0] <= outs[k].v_des[0] + 1e-12 for k in range(k_stale, 1099))


def test_released_enabling_switch_stops(arm: PlanarArm, gains: Gains) -> None:
    imp = _imp(arm, gains)
    _run(imp, Q0, (10.0, 0.0), 500)
    o = None
    for k in range(30):
        t = 0.5 + k * DT
        o = imp.step(
            ImpedanceInput(
                t=t, q=Q0, force=(10.0, 0.0), force_valid=True, force_time=t, damping_time=t, enabling=False
            ),
            DT,
        )
    assert o is not None and o.stopping and abs(o.v_des[0]) < 1e-3


def test_silent_supervisor_means_maximum_damping_and_stop(arm: PlanarArm, gains: Gains) -> None:
    imp = _imp(arm, gains)
    moving = _run(imp, Q0, (10.0, 0.0), 1000)
    assert moving[-1].v_des[0] > 0.07
    outs = _run(imp, Q0, (10.0, 0.0), 60, t0=1.0, damping=False)
    assert all(o.damping_stale and o.stopping for o in outs)
    assert all(o.damping[0] >= 125.0 + 250.0 for o in outs)  # never less than B_d + B_c,max
    assert abs(outs[30].v_des[0]) < 1e-3  # at rest within 30 ms


def test_nan_or_invalid_force_moves_nothing(arm: PlanarArm, gains: Gains) -> None:
    imp = _imp(arm, gains)
    for f, valid in (((float("nan"), 0.0), True), ((50.0, 0.0), False)):
        o = imp.step(ImpedanceInput(t=0.0, q=Q0, force=f, force_valid=valid, force_time=0.0), DT)
        assert o.v_des == (0.0, 0.0) and all(math.isfinite(v) for v in o.q_des)


def test_safety_holds_at_joint_range_and_releases(arm: PlanarArm, gains: Gains) -> None:
    imp = _imp(arm, gains)
    q0 = (math.radians(100), math.radians(60))
    # push tangentially in +q1 direction, hard, for 3 s
    j = arm.jacobian(np.array(q0))
    push = tuple(80.0 * j[:, 0] / np.linalg.norm(j[:, 0]))
    outs = _run(imp, q0, (float(push[0]), float(push[1])), 3000)
    q1max = max(o.q_des[0] for o in outs)
    lim = safety_limits(arm.config, gains)
    bound = lim.setpoint[0][1]  # the range end less the derived margin
    assert bound <= arm.q_max[0] - math.radians(1.0)  # the margin is real (about 1.9 deg here)
    assert q1max <= bound + 1e-12
    assert outs[-1].q_des[0] == pytest.approx(bound, abs=1e-6)  # boundary reached
    assert outs[-1].limited[0]
    # pull back: it moves away at once
    back = _run(imp, q0, (-float(push[0]), -float(push[1])), 200, t0=3.0)
    assert back[-1].q_des[0] < bound - math.radians(1.0)


def test_safety_holds_at_kappa_min_and_releases(arm: PlanarArm, gains: Gains) -> None:
    imp = _imp(arm, gains)
    q0 = (0.0, math.radians(40))
    x0 = np.array(fk2(*q0, *arm.lengths))
    out_dir = x0 / np.linalg.norm(x0)
    outs = _run(imp, q0, (float(80 * out_dir[0]), float(80 * out_dir[1])), 4000)  # stubborn radial push
    kmin = gains.impedance.safety.kappa_min
    floor = kappa2(imp.joint_bounds()[1][0], *arm.lengths)  # kappa_min plus the derived margin
    margin = safety_limits(arm.config, gains).joints[1].margin
    assert imp.joint_bounds()[1][0] == pytest.approx(arm.q2_at_kappa(kmin) + margin)
    assert kmin < floor < gains.supervisor.kappa_bands()[0]  # below the warning's lower band
    kap = [kappa2(o.q_des[1], *arm.lengths) for o in outs]
    assert min(kap) >= floor * (1 - 1e-9)
    assert min(kap) == pytest.approx(floor, rel=1e-3)  # reached, not crossed
    assert outs[-1].limited[2]
    back = _run(imp, q0, (float(-20 * out_dir[0]), float(-20 * out_dir[1])), 300, t0=4.0)
    assert kappa2(back[-1].q_des[1], *arm.lengths) > 2 * kmin


def test_baseline_without_safety_reaches_singularity(arm: PlanarArm, gains: Gains) -> None:
    imp = _imp(arm, gains, supervisor_enabled=False, safety={"enabled": False})
    q0 = (0.0, math.radians(40))
    x0 = np.array(fk2(*q0, *arm.lengths))
    d = x0 / np.linalg.norm(x0)
    outs = _run(imp, q0, (float(40 * d[0]), float(40 * d[1])), 3000, b_c=250.0)
    assert outs[-1].damping[0] == pytest.approx(125.0)  # supervisor outputs ignored
    assert min(kappa2(o.q_des[1], *arm.lengths) for o in outs) < 0.01


def test_not_engaged_follows_measured_pose(arm: PlanarArm, gains: Gains) -> None:
    imp = _imp(arm, gains)
    q = (0.2, 1.0)
    o = imp.step(ImpedanceInput(t=0.0, q=q, force=(30.0, 0.0), force_valid=True, force_time=0.0, engaged=False), DT)
    assert o.q_des == q and o.v_des == (0.0, 0.0)


def test_bad_dt_holds(arm: PlanarArm, gains: Gains) -> None:
    o = _imp(arm, gains).step(ImpedanceInput(t=0.0, q=Q0, force=(0, 0), force_valid=True, force_time=0.0), 0.0)
    assert "dt" in o.fault and o.stopping and o.qd_des == (0.0, 0.0)


@pytest.mark.parametrize("supervised", [True, False], ids=["supervised", "baseline"])
def test_no_windup_past_the_reach(arm: PlanarArm, gains: Gains, supervised: bool) -> None:
    """Stretched start (q2 = 0), 60 N outward for 2 s, then 60 N inward: the Cartesian state
    follows the projected pose (it never leaves the reach), so the arm setpoint leaves the
    stretched pose within 20 ms of the push back. Supervised: the real supervisor core's
    damping at the setpoint and the safety layer; baseline: neither."""
    from services.supervisor.core import Supervisor

    cfg = gains.impedance if supervised else gains.impedance.baseline()
    imp = Impedance.for_arm(cfg, arm, safety_limits(arm.config, gains))
    sup = Supervisor(gains.supervisor, (arm.lengths[0], arm.lengths[1]))
    reach = arm.lengths[0] + arm.lengths[1]
    q = (0.3, 0.0)
    out_dir = (math.cos(0.3), math.sin(0.3))
    n_out, n_in = 2000, 100
    leave: int | None = None
    for k in range(n_out + n_in):
        t = k * DT
        s = 60.0 if k < n_out else -60.0
        d = sup.step(q)
        o = imp.step(
            ImpedanceInput(
                t=t,
                q=q,
                force=(s * out_dir[0], s * out_dir[1]),
                force_valid=True,
                force_time=t,
                b_c=d.b_c,
                b_j=(d.b_j[0], d.b_j[1]),
                damping_time=t,
            ),
            DT,
        )
        q = o.q_des  # an ideal position loop: the arm is where the setpoint is
        if k < n_out:
            assert math.hypot(*o.x_des) <= reach + 1e-9, (k, o.x_des)
            assert math.hypot(*o.v_des) < 1e-6, (k, o.v_des)  # pushing against the reach: no motion
            assert abs(o.q_des[1]) < 1e-6
        elif leave is None and abs(o.q_des[1]) > math.radians(1.0):
            leave = k - n_out + 1
    print(f"left the stretched pose {leave} ms after the push back")
    assert leave is not None and leave * DT <= 0.020, leave


def test_the_pendant_never_turns_the_hard_layer_off_on_a_real_robot(gains: Gains) -> None:
    from services.common.deploy import load_deploy
    from services.impedance.core import pendant_law

    law = gains.impedance
    assert pendant_law(law, False, simulated=False) is None  # refused: the law stays as started
    assert pendant_law(law, True, simulated=False) is None
    base = pendant_law(law, False, simulated=True)
    assert base is not None and not base.safety.enabled and not base.supervisor_enabled  # the simulated baseline
    # the board baseline from the command line keeps the layer, unless unsafe_baseline
    board = load_deploy().deploy.model_copy(update={"plant": "board"})
    assert board.keeps_layer(False) and law.baseline(keep_layer=True).safety.enabled
    assert not board.model_copy(update={"unsafe_baseline": True}).keeps_layer(False)
    assert not load_deploy().deploy.keeps_layer(False)  # the FMU plant: the simulated baseline
