"""Position controller core: PID response, saturation, anti-windup, fail-safe."""

from __future__ import annotations

import math
import re
from collections.abc import Callable

import pytest

from leadthrough.gains import Gains
from services.position.core import (
    JOINT_SPEED_LIMIT,
    Gate,
    GuidingLatch,
    JointGains,
    LinkTiers,
    PositionConfig,
    PositionController,
    PositionInput,
    ReplayBound,
)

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
    qs, _ = _sim(ctrl, 0.5, 1500, t_sp_stale_after=0.01)
    q_at_stale = qs[int((0.01 + ctrl.cfg.setpoint_timeout) / DT)]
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


# --------------------------------------------------------------------------- guiding latch
TIERS = LinkTiers(hold_after=0.030, brake_after=0.100, horizon=0.050, max_lag=0.1, holds_max=3, holds_window=2.0)
TOL = 0.001
Q = (0.3, 1.2)


def _latch_running() -> GuidingLatch:
    """A latch that has seen the switch released, then guiding: following guiding setpoints."""
    latch = GuidingLatch(TIERS, TOL)
    assert latch.step(0.0, Q, None, -1.0, Q) == Gate(False, True)  # no setpoint yet: braked, silently
    assert latch.step(0.010, Q, "idle", 0.005, Q) == Gate(False, False)  # switch released: brake off, silently
    assert latch.step(0.015, Q, "guiding", 0.015, Q) == Gate(True, False)  # pressed: guiding, silently
    return latch


def _first(gates: list[tuple[int, Gate]], pred: Callable[[Gate], bool]) -> int:
    return next(k for k, g in gates if pred(g))


def test_latch_holds_when_setpoints_are_late_then_brakes_when_they_stay_away() -> None:
    latch = _latch_running()
    t_last = 0.100  # the newest guiding setpoint's time; none comes after it
    assert latch.step(t_last, Q, "guiding", t_last, Q).follow
    gates = [(k, latch.step(t_last + k * DT, Q, "guiding", t_last, Q)) for k in range(1, 140)]
    hold = _first(gates, lambda g: g.hold)
    assert TIERS.hold_after - 1e-9 <= hold * DT <= TIERS.hold_after + DT + 1e-9
    assert all(g == Gate(True, False) for k, g in gates if k < hold)  # extrapolated, silently
    g = gates[hold - 1][1]
    assert not g.follow and not g.brake and "holding the arm" in g.event and g.value == pytest.approx(hold * DT)
    assert re.search(r"newest came 3[01] ms ago", g.event), g.event
    brake = _first(gates, lambda g: g.brake)
    assert TIERS.brake_after - 1e-9 <= brake * DT <= TIERS.brake_after + DT + 1e-9  # lost: from the last arrival
    assert all(g == Gate(False, False, hold=True) for k, g in gates if hold < k < brake)  # held, said once
    g = gates[brake - 1][1]
    assert "link or hand chain lost" in g.event and "(limit 100 ms)" in g.event and "brake on" in g.event
    assert all(g == Gate(False, True) for k, g in gates if k > brake)  # said once
    assert (latch.holds, latch.brakes) == (1, 1)
    assert latch.hold_s == pytest.approx((brake - hold) * DT, abs=2 * DT)
    assert latch.brake_s == pytest.approx((139 - brake) * DT, abs=2 * DT)


def test_latch_resumes_after_a_hold_only_from_a_setpoint_of_the_held_pose() -> None:
    """Late setpoints hold the arm; the ones computed before the hold showed (the impedance had
    not re-anchored yet) or off the pose are passed over; the first computed during the hold
    from the measured pose resumes guiding, without a fresh press."""
    latch = _latch_running()
    latch.step(0.100, Q, "guiding", 0.095, Q, 0.100)
    t_hold = 0.131
    g = latch.step(t_hold, Q, "guiding", 0.095, Q, 0.100)
    assert g.hold and not g.brake and latch.phase == "holding"
    ahead = (Q[0] + 0.01, Q[1])  # where the impedance had got to under the hand meanwhile
    g = latch.step(0.140, Q, "guiding", 0.125, ahead, 0.140)  # came now, computed before the hold
    assert g == Gate(False, False, hold=True)
    g = latch.step(0.150, Q, "guiding", 0.145, (Q[0] + 2 * TOL, Q[1]), 0.150)  # after, but 2 mrad off
    assert g == Gate(False, False, hold=True)
    g = latch.step(0.160, Q, "guiding", 0.155, (Q[0] + 0.0004, Q[1]), 0.160)  # re-anchored: resumes
    assert g.follow and not g.brake and not g.hold and "guiding again after a hold of 29 ms" in g.event
    assert g.value == pytest.approx(0.029)
    assert latch.step(0.161, Q, "guiding", 0.155, Q, 0.160) == Gate(True, False)
    assert (latch.holds, latch.brakes) == (1, 0) and latch.hold_s == pytest.approx(0.029)


def test_latch_brakes_a_hold_that_does_not_resume() -> None:
    latch = _latch_running()
    latch.step(0.100, Q, "guiding", 0.095, Q, 0.100)
    assert latch.step(0.131, Q, "guiding", 0.095, Q, 0.100).hold
    off = (Q[0] + 0.005, Q[1])  # fresh setpoints keep coming, never from the held pose
    gates = [(k, latch.step(0.131 + k * DT, Q, "guiding", 0.131 + k * DT, off, 0.131 + k * DT)) for k in range(1, 120)]
    brake = _first(gates, lambda g: g.brake)
    assert brake * DT == pytest.approx(TIERS.brake_after + DT, abs=1.5 * DT)
    assert "hold not resumed within 100 ms" in gates[brake - 1][1].event
    assert latch.brakes == 1


def test_latch_brakes_when_holds_come_too_often_and_not_when_they_are_rare() -> None:
    def hold_and_resume(latch: GuidingLatch, t: float) -> Gate:
        latch.step(t, Q, "guiding", t - 0.005, Q, t)
        g = latch.step(t + 0.031, Q, "guiding", t - 0.005, Q, t)
        if g.hold:
            assert latch.step(t + 0.040, Q, "guiding", t + 0.035, Q, t + 0.040).follow
        return g

    latch = _latch_running()
    gates = [hold_and_resume(latch, 0.1 + 0.5 * k) for k in range(4)]  # four within 2 s
    assert [g.hold for g in gates] == [True, True, True, False]
    assert gates[3].brake and "link unreliable: 4 holds within 2 s (limit 3)" in gates[3].event
    assert (latch.holds, latch.brakes) == (3, 1)
    # released and pressed again: the count starts over, the next late setpoint holds
    latch.step(2.0, Q, "idle", 2.0, Q)
    assert latch.step(2.01, Q, "guiding", 2.01, Q).follow
    g = hold_and_resume(latch, 2.1)
    assert g.hold and not g.brake and (latch.holds, latch.brakes) == (4, 1)
    latch = _latch_running()
    gates = [hold_and_resume(latch, 0.1 + 0.7 * k) for k in range(10)]  # three within any 2 s
    assert all(g.hold and not g.brake for g in gates) and latch.brakes == 0 and latch.holds == 10


def test_latch_times_the_heartbeat_by_arrival_so_a_slow_live_chain_guides_on() -> None:
    """Setpoints every 10 ms that answer measurements 25 ms old (two hosts, a board plant, a
    busy machine): guiding goes on; when they stop, the hold comes ``hold_after`` after the
    last one came, whatever its lag."""
    latch = _latch_running()
    period, lag = 0.010, 0.025
    seen = 0.1
    for k in range(1, 2000):  # 2 s at 1 kHz
        t = 0.1 + k * DT
        if k % 10 == 0:
            seen = t  # a new setpoint came
        g = latch.step(t, Q, "guiding", seen - lag, Q, seen, seen - lag + period)
        assert g == Gate(True, False), (k, g)
    t_last = seen
    gates = [(k, latch.step(t_last + k * DT, Q, "guiding", t_last - lag, Q, t_last)) for k in range(1, 40)]
    hold = _first(gates, lambda g: g.hold)
    assert hold * DT == pytest.approx(TIERS.hold_after + DT, abs=1.5 * DT)  # from the last arrival
    assert f"measurement {round((hold * DT + lag) * 1e3)} ms old" in gates[hold - 1][1].event


def test_latch_holds_a_setpoint_extrapolated_past_the_horizon() -> None:
    latch = _latch_running()
    t = 0.2
    assert latch.step(t, Q, "guiding", t - 0.06, Q, t, t - 0.05).follow  # 50 ms past its time: still
    g = latch.step(t + DT, Q, "guiding", t - 0.06, Q, t, t - 0.05)
    assert g.hold and "holding the arm" in g.event


def test_latch_brakes_for_a_chain_too_late_to_guide_by() -> None:
    latch = GuidingLatch(TIERS, TOL)
    latch.step(0.0, Q, "idle", 0.0, Q)
    assert latch.step(0.2, Q, "guiding", 0.15, Q, 0.2).follow  # 50 ms late: guides
    g = latch.step(0.205, Q, "guiding", 0.09, Q, 0.205)  # came just now, answers 115 ms ago
    assert g.brake and "too late" in g.event and "115 ms old (limit 100 ms)" in g.event, g.event
    assert g.value == pytest.approx(0.115)


def test_latch_stays_braked_until_the_switch_is_released_and_pressed_again() -> None:
    latch = _latch_running()
    t = 0.2
    assert latch.step(t, Q, "guiding", t - 0.11, Q).brake  # lost: braked
    # the link returns while the operator still holds the switch: guiding setpoints from the
    # measured pose are refused, the arm stays braked, nothing more is said
    for k in range(50):
        g = latch.step(t + k * 0.005, Q, "guiding", t + k * 0.005, Q)
        assert g == Gate(False, True)
    t += 0.25
    g = latch.step(t, Q, "idle", t, Q)  # released
    assert not g.brake and "released" in g.event
    assert latch.step(t + 0.005, Q, "idle", t + 0.005, Q) == Gate(False, False)
    t += 0.1
    g = latch.step(t, Q, "guiding", t, (Q[0] + 0.0004, Q[1] - 0.0003))  # pressed again, from the arm
    assert g.follow and not g.brake and "guiding again" in g.event and "0.40 mrad" in g.event
    assert g.value == pytest.approx(0.0004)
    assert latch.step(t + 0.005, Q, "guiding", t + 0.005, Q) == Gate(True, False)


def test_latch_released_during_a_hold_is_ready() -> None:
    latch = _latch_running()
    latch.step(0.100, Q, "guiding", 0.095, Q, 0.100)
    assert latch.step(0.131, Q, "guiding", 0.095, Q, 0.100).hold
    g = latch.step(0.140, Q, "idle", 0.135, Q, 0.140)
    assert not g.brake and not g.follow and "released during a hold" in g.event and latch.phase == "ready"
    assert latch.step(0.150, Q, "guiding", 0.150, Q).follow  # pressed again: guiding, no brake


def test_latch_refuses_guiding_that_does_not_start_at_the_arm() -> None:
    latch = _latch_running()
    latch.step(0.3, Q, "idle", 0.3, Q)
    g = latch.step(0.31, Q, "guiding", 0.31, (Q[0] + 2 * TOL, Q[1]))  # a jump of 2 mrad
    assert g.brake and not g.follow and "2.0 mrad" in g.event and "refused" in g.event
    assert latch.step(0.315, Q, "guiding", 0.315, Q) == Gate(False, True)  # still needs the switch released
    nan = latch.step(0.32, Q, "idle", 0.32, Q)
    assert not nan.brake
    for bad in ((math.nan, Q[1]), (Q[0], math.nan), (Q[0], math.inf)):  # refused, no figure to tell
        latch.step(0.32, Q, "idle", 0.32, Q)
        g = latch.step(0.325, Q, "guiding", 0.325, bad)
        assert g.brake and not g.follow and g.value is None


def test_latch_restarted_controller_refuses_guiding_until_released() -> None:
    """A (re)started controller finds the operator guiding: refused and braked, said once."""
    latch = GuidingLatch(TIERS, TOL)
    g = latch.step(0.5, Q, "guiding", 0.5, Q)
    assert g.brake and "without a fresh press" in g.event
    assert latch.step(0.505, Q, "guiding", 0.505, Q) == Gate(False, True)
    assert "released" in latch.step(0.6, Q, "idle", 0.6, Q).event
    assert latch.step(0.7, Q, "guiding", 0.7, Q).follow


def test_latch_idle_arm_is_held_while_late_and_braked_when_lost() -> None:
    latch = _latch_running()
    latch.step(0.4, Q, "idle", 0.4, Q)
    assert latch.step(0.45, Q, "idle", 0.4, Q) == Gate(False, False)  # late, but the arm is held anyway
    assert latch.step(0.5, Q, "idle", 0.4, Q) == Gate(False, False)  # 100 ms: not yet
    g = latch.step(0.501, Q, "idle", 0.4, Q)
    assert g.brake and "link or hand chain lost" in g.event


def test_latch_replay_drives_unbraked_and_guiding_then_needs_a_fresh_press() -> None:
    latch = GuidingLatch(TIERS, TOL)  # held since the start: a replay still drives, no brake
    assert latch.step(0.1, Q, "hold", 0.1, Q) == Gate(True, False)
    assert latch.step(0.2, Q, "replay", 0.2, Q) == Gate(True, False)
    assert latch.step(0.3, Q, "hold", 0.2, Q) == Gate(True, False)  # its end, stale: the controller holds
    g = latch.step(0.31, Q, "guiding", 0.31, Q)  # the operator held the switch through the replay
    assert g.brake and "without a fresh press" in g.event
    latch = _latch_running()
    latch.step(0.1, Q, "replay", 0.1, Q)
    assert latch.step(0.2, Q, "guiding", 0.2, Q).brake
    latch.step(0.3, Q, "idle", 0.3, Q)
    assert latch.step(0.31, Q, "guiding", 0.31, Q).follow


def test_latch_takes_a_setpoint_due_within_rounding_as_fresh() -> None:
    latch = _latch_running()
    t = 1.005
    assert latch.step(t, Q, "guiding", t + 1e-12, Q) == Gate(True, False)  # plant time k * dt vs a sum of periods
    g = latch.step(t, Q, "guiding", math.nan, Q)  # a NaN time is never fresh
    assert g.brake and g.value is None


def test_latch_rejects_nonsense_settings() -> None:
    with pytest.raises(ValueError):
        GuidingLatch(TIERS, 0.0)
    with pytest.raises(ValueError):
        GuidingLatch(TIERS, math.inf)
    bad = (
        {"hold_after": 0.0},
        {"hold_after": math.nan},
        {"brake_after": 0.02},  # not above hold_after
        {"horizon": -1.0},
        {"holds_max": 0},
        {"holds_window": math.inf},
    )
    for kw in bad:
        with pytest.raises(ValueError):
            LinkTiers(**kw)


# ---------------------------------------------------------------- the replay's step bound
V = (10.0, 10.0)  # rad/s
BOUND_TOL = 0.01  # rad
PERIOD = 0.005  # s, the chain period
HORIZON = 0.020  # s, setpoint_timeout


def _bound() -> ReplayBound:
    return ReplayBound(V, BOUND_TOL, PERIOD, HORIZON)


def test_replay_bound_takes_a_replay_that_starts_at_the_arm_and_follows_it() -> None:
    b = _bound()
    q = [0.3, 1.2]
    assert b.check(1.0, q, q, [0.0, 0.0], 1.0) is None
    for k in range(1, 200):  # a 5 rad/s sweep of joint 1, the arm 3 mrad behind it
        t = 1.0 + k * PERIOD
        want = [0.3 + 5.0 * k * PERIOD, 1.2]
        assert b.check(t, [want[0] - 0.003, 1.2], want, [5.0, 0.0], t) is None


def test_replay_bound_refuses_a_setpoint_far_from_the_measured_pose() -> None:
    b = _bound()
    q = (0.3, 1.2)
    far = b.check(1.0, q, (0.3, 1.7), (0.0, 0.0), 1.0)
    assert far is not None and far.joint == 1 and far.off == pytest.approx(0.5)
    assert far.allowed == pytest.approx(V[1] * PERIOD + BOUND_TOL)  # a replay's first: one period
    assert "refused" not in far.text() and "mrad from the measured pose on joint 2" in far.text()
    # just inside and just outside the first step
    step = V[0] * PERIOD + BOUND_TOL
    assert b.check(1.0, q, (0.3 + 1.01 * step, 1.2), (0.0, 0.0), 1.0) is not None
    assert b.check(1.0, q, (0.3 + 0.99 * step, 1.2), (0.0, 0.0), 1.0) is None


def test_replay_bound_allows_no_longer_step_after_a_long_silence_or_refusals() -> None:
    """The allowed step grows with the time since the last accepted setpoint, never past
    ``horizon``; after a refusal it is a replay's first again (the arm was held meanwhile): a
    forged stream cannot wait its way to a jump."""
    b = _bound()
    q = (0.0, 1.0)
    assert b.check(0.0, q, q, (0.0, 0.0), 0.0) is None
    why = b.check(10.0, q, (0.5, 1.0), (0.0, 0.0), 10.0)  # 10 s of silence
    assert why is not None and why.allowed == pytest.approx(V[0] * HORIZON + BOUND_TOL) and why.dt == HORIZON
    for k in range(1, 400):  # 2 s of forged setpoints 0.5 rad away, every one refused
        t = 10.0 + k * PERIOD
        why = b.check(t, q, (0.5, 1.0), (0.0, 0.0), t)
        assert why is not None and why.dt == PERIOD
    nearly = V[0] * HORIZON  # a step the horizon would have allowed
    assert b.check(13.0, q, (nearly, 1.0), (0.0, 0.0), 13.0) is not None


def test_replay_bound_refuses_a_speed_beyond_the_limit_and_nonsense() -> None:
    """A setpoint at the arm with a huge velocity would have the reference run away between ticks."""
    b = _bound()
    q = (0.0, 1.0)
    why = b.check(0.0, q, q, (0.0, 1e4), 0.0)
    assert why is not None and why.speed and why.joint == 1 and "rad/s" in why.text()
    assert b.check(0.0, q, (math.nan, 1.0), (0.0, 0.0), 0.0) is not None
    assert b.check(0.0, q, q, (math.inf, 0.0), 0.0) is not None
    assert b.check(math.nan, q, q, (0.0, 0.0), 0.0) is not None
    assert b.check(0.0, q, (1e300, 1.0), (0.0, 0.0), 0.0) is not None
    assert b.last is None  # nothing of it was accepted
    # the reference it gives now counts, not where it was: 10 ms late at 2 rad/s is on the arm
    assert b.check(0.010, (0.02, 1.0), (0.0, 1.0), (2.0, 0.0), 0.0) is None
    with pytest.raises(ValueError):
        b.check(0.0, (0.0,), q, (0.0, 0.0), 0.0)
    for bad in ((), (0.0, 1.0), (math.inf, 1.0)):
        with pytest.raises(ValueError):
            ReplayBound(bad, BOUND_TOL, PERIOD, HORIZON)
    with pytest.raises(ValueError):
        ReplayBound(V, BOUND_TOL, HORIZON, PERIOD)  # a period longer than the horizon


def test_joint_speed_limit_from_the_gains_or_the_default() -> None:
    one = [JointGains(kp=1.0, ki=0.0, kd=0.0)] * 2
    assert PositionConfig(joints=one).speed_limits() == (JOINT_SPEED_LIMIT, JOINT_SPEED_LIMIT)
    assert PositionConfig(joints=one, joint_speed_max=[3.0, 4.0]).speed_limits() == (3.0, 4.0)
    for bad in ([0.0, 1.0], [-1.0, 1.0], []):
        with pytest.raises(ValueError):
            PositionConfig(joints=one, joint_speed_max=bad)
