"""The plant's safety monitor (services/plant/safety.py), pure: trips, hold, latch, recovery."""

from __future__ import annotations

import math

import pytest

from leadthrough.gains import load_gains, safety_limits
from services.common.robot import load_robot
from services.plant.safety import RECOVERY_PUSH, SafetyMonitor
from services.plant.watchdog import Actuation

GO = Actuation((1.0, -1.0), True, False)
REST = (0.0, 0.0)


@pytest.fixture
def mon() -> SafetyMonitor:
    robot = load_robot()
    lim = safety_limits(robot, load_gains())
    m = SafetyMonitor(lim, (0.325, 0.275), (60.0, 30.0), robot.force_sensor.range)
    assert not m.step((0.3, 1.2), REST, REST, False, GO).stopped  # the run's first reading: well inside
    return m


def _force_for(mon: SafetyMonitor, q: tuple[float, float], joint: int, torque: float) -> tuple[float, float]:
    """The sensor-frame handle force whose joint torques are ``torque`` [N*m] on ``joint``, 0 on the other."""
    a = mon.push_torque(q, (1.0, 0.0))
    b = mon.push_torque(q, (0.0, 1.0))
    want = (torque, 0.0) if joint == 0 else (0.0, torque)
    det = a[0] * b[1] - b[0] * a[1]
    return ((want[0] * b[1] - b[0] * want[1]) / det, (a[0] * want[1] - want[0] * a[1]) / det)


def test_armed_passes_the_command_through(mon: SafetyMonitor) -> None:
    v = mon.step((0.5, 1.0), REST, (3.0, 2.0), True, GO)
    assert v.act is GO and not v.stopped and not v.event


def test_a_push_beyond_the_servo_stops_and_holds_until_a_fresh_press(mon: SafetyMonitor) -> None:
    q = (0.5, 1.0)
    cap = mon.capacity[1]
    assert not mon.step(q, REST, _force_for(mon, q, 1, 0.95 * cap), True, GO).stopped
    v = mon.step(q, REST, _force_for(mon, q, 1, 1.05 * cap), True, GO)
    assert v.stopped and v.act.brake and v.act.enable and v.event.startswith("safety stop: push of")
    assert mon.stops == 1
    # holds while pushed away from where it stopped: the motors push back
    v = mon.step((0.5, 1.01), REST, (0.0, 0.0), True, GO)
    assert v.stopped and v.act.torque[1] < 0
    # the push gone, the switch still held: still stopped; released, then pressed: guiding again
    assert mon.step(q, REST, (0.0, 0.0), True, GO).stopped
    assert mon.step(q, REST, (0.0, 0.0), False, GO).stopped
    v = mon.step(q, REST, (0.0, 0.0), True, GO)
    assert not v.stopped and v.act.brake and "fresh press" in v.event  # braked until the servo takes over
    off = Actuation((0.0, 0.0), False, False)  # the servo's command still from the stop: motors off
    assert mon.step(q, REST, REST, True, off).act.brake
    assert mon.step(q, REST, REST, True, GO).act is GO  # the servo has the motors on: armed
    assert mon.stops == 1


def test_a_press_with_the_arm_moving_does_not_release(mon: SafetyMonitor) -> None:
    q = (0.5, 1.0)
    mon.step(q, REST, _force_for(mon, q, 0, 1.1 * mon.capacity[0]), True, GO)
    mon.step(q, REST, REST, False, GO)
    assert mon.step(q, (0.5, 0.0), REST, True, GO).stopped  # not at rest


@pytest.mark.parametrize("joint, side", [(0, 1), (0, -1), (1, 1), (1, -1)])
def test_a_joint_past_its_monitored_bound_stops(mon: SafetyMonitor, joint: int, side: int) -> None:
    lim = mon.limits
    q = [0.3, 1.2]
    q[joint] = lim.monitored[joint][1] + 1e-4 if side > 0 else lim.monitored[joint][0] - 1e-4
    if joint == 0:
        q[1] = 1.2
    v = mon.step((q[0], q[1]), REST, REST, True, GO)
    assert v.stopped and "past its monitored bound" in v.event


@pytest.mark.parametrize("elbow", [1.0, -1.0])
def test_kappa_below_the_monitored_floor_stops(mon: SafetyMonitor, elbow: float) -> None:
    q2 = elbow * (mon.limits.monitored_floor - 1e-4)
    v = mon.step((0.2, q2), REST, REST, True, GO)
    assert v.stopped and "elbow floor" in v.event
    assert mon.limits.monitored_floor > mon.limits.q2_kappa_min  # it stops before kappa_min


@pytest.mark.parametrize(
    "q, force",
    [((math.nan, 1.0), (0.0, 0.0)), ((0.2, 1.0), (math.inf, 0.0)), ((0.2, 1.0), (0.0, 250.0))],
)
def test_nonsense_or_out_of_range_measurements_stop(
    mon: SafetyMonitor, q: tuple[float, float], force: tuple[float, float]
) -> None:
    v = mon.step(q, REST, force, True, GO)
    assert v.stopped and v.act.brake
    assert all(math.isfinite(t) for t in v.act.torque)


def test_recovery_lets_the_arm_back_in_only(mon: SafetyMonitor) -> None:
    """Stopped past its setpoint bound, the arm may be guided back in; an outward push above
    RECOVERY_PUSH of the servo's capacity stops it again, and the recovery limit never moves out."""
    lim = mon.limits
    q = (0.3, lim.setpoint[1][1] + 0.01)  # joint 2 past its setpoint bound, inside the monitored one
    mon.step(q, REST, _force_for(mon, q, 1, 1.1 * mon.capacity[1]), True, GO)
    mon.step(q, REST, REST, False, GO)
    v = mon.step(q, REST, REST, True, GO)
    assert not v.stopped and "recovery" in v.event
    mon.step(q, REST, REST, True, GO)  # the handover: the servo's command has the motors on
    rec = mon.recovery[2]
    assert rec is not None and rec == pytest.approx(q[1] + 0.002)
    # a light outward push: stopped again
    push = _force_for(mon, q, 1, 1.5 * RECOVERY_PUSH * mon.capacity[1])
    v = mon.step(q, REST, push, True, GO)
    assert v.stopped and "outwards" in v.event
    # released further out (the brake slipped): the recovery limit stays where it was
    q_out = (0.3, q[1] + 0.004)
    mon.step(q_out, REST, REST, False, GO)
    assert not mon.step(q_out, REST, REST, True, GO).stopped
    mon.step(q_out, REST, REST, True, GO)
    assert mon.recovery[2] == rec
    # moving out from there stops; moving in is free and ends the recovery inside the setpoint bound
    assert mon.step(q_out, (0.0, 0.05), REST, True, GO).stopped
    mon.step(q_out, REST, REST, False, GO)
    mon.step(q_out, REST, REST, True, GO)
    mon.step(q_out, REST, REST, True, GO)
    inward = _force_for(mon, q_out, 1, -0.5 * mon.capacity[1])
    for a in (q[1], lim.setpoint[1][1] - 0.001):
        assert not mon.step((0.3, a), (0.0, -0.05), inward, True, GO).stopped
    assert mon.recovery[2] is None


def test_the_elbow_floor_counts_only_while_guiding(mon: SafetyMonitor) -> None:
    """A replay may take the elbow through the stretched arm (nobody at the handle); guiding may not."""
    q = (0.2, 0.5 * mon.limits.monitored_floor)
    assert not mon.step(q, REST, REST, False, GO).stopped
    assert mon.step(q, REST, REST, True, GO).stopped


def test_a_power_off_stands_the_hold_is_the_brake_alone(mon: SafetyMonitor) -> None:
    """With the motors turned off by the plant (a stale command, the pendant's stop) the monitor
    adds the brake and never turns them on."""
    q = (0.5, 1.0)
    v = mon.step(q, REST, _force_for(mon, q, 0, 1.2 * mon.capacity[0]), True, GO, power=False)
    assert v.stopped and v.act == Actuation((0.0, 0.0), False, True)


def test_a_garbage_pose_is_never_a_hold_target(mon: SafetyMonitor) -> None:
    v = mon.step((3000.0, 1.0), REST, REST, True, GO)  # an encoder glitch
    assert v.stopped and v.act == Actuation((0.0, 0.0), False, True)
    assert v.value is None or abs(v.value) <= 1e12
    v = mon.step((0.5, 1.0), REST, (1e300, 0.0), True, GO)
    assert v.value is None or abs(v.value) <= 1e12


def test_the_hold_never_drives_the_arm_far(mon: SafetyMonitor) -> None:
    q = (0.5, 1.0)
    mon.step(q, REST, _force_for(mon, q, 1, 1.2 * mon.capacity[1]), True, GO)
    far = (0.5, 1.2)  # the brake slipped 11 deg: the motors do not chase the old pose
    assert mon.step(far, REST, REST, True, GO).act.torque[1] == 0.0


def test_the_release_is_refused_while_still_pushed(mon: SafetyMonitor) -> None:
    q = (0.5, 1.0)
    hard = _force_for(mon, q, 1, 1.2 * mon.capacity[1])
    mon.step(q, REST, hard, True, GO)
    mon.step(q, REST, hard, False, GO)
    v = mon.step(q, REST, hard, True, GO)
    assert v.stopped and "not released" in v.event


def test_a_restarted_plant_resting_past_a_setpoint_bound_starts_in_recovery() -> None:
    robot = load_robot()
    lim = safety_limits(robot, load_gains())
    mon = SafetyMonitor(lim, (0.325, 0.275), (60.0, 30.0), robot.force_sensor.range)
    q = (0.3, lim.setpoint[1][1] + 0.01)
    assert not mon.step(q, REST, REST, True, GO).stopped
    assert mon.recovery[2] is not None
    push = _force_for(mon, q, 1, 2 * RECOVERY_PUSH * mon.capacity[1])
    assert mon.step(q, REST, push, True, GO).stopped
