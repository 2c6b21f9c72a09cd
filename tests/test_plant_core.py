"""Plant-side command watchdog: stale commands mean torque off and brake."""

from __future__ import annotations

import pytest

from services.plant.watchdog import CommandWatchdog


def test_no_command_yet_is_torque_off_and_brake() -> None:
    act, stale = CommandWatchdog(2, 0.010).decide(0.0)
    assert stale and act.torque == (0.0, 0.0) and not act.enable and act.brake


def test_fresh_command_applied_until_10_ms_old() -> None:
    wd = CommandWatchdog(2, 0.010)
    assert wd.accept(5, 0.005, (3.0, -1.0), True, False)
    for t in (0.005, 0.010, 0.015):
        act, stale = wd.decide(t)
        assert not stale and act.torque == (3.0, -1.0) and act.enable and not act.brake
    act, stale = wd.decide(0.0151)
    assert stale and act.torque == (0.0, 0.0) and not act.enable and act.brake


def test_old_or_bad_commands_ignored() -> None:
    wd = CommandWatchdog(2, 0.010)
    wd.accept(5, 0.005, (1.0, 1.0), True, False)
    assert not wd.accept(4, 0.004, (9.0, 9.0), True, False)  # out of order
    assert not wd.accept(5, 0.005, (9.0, 9.0), True, False)  # duplicate
    assert not wd.accept(6, 0.006, (float("nan"), 0.0), True, False)  # NaN never reaches the motors
    assert not wd.accept(7, 0.007, (1.0,), True, False)  # wrong length
    assert wd.decide(0.007)[0].torque == (1.0, 1.0)


def test_bad_timeout_refused() -> None:
    with pytest.raises(ValueError, match="stale_after"):
        CommandWatchdog(2, 0.0)
