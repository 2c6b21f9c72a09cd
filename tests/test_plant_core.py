"""Plant-side command watchdog: stale commands mean torque off and brake; a run's epoch."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from services.common.config import ConfigError
from services.plant.node import draw_epoch
from services.plant.watchdog import CommandWatchdog
from services.runtime.plausible import EPOCH_AHEAD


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


# ---------------------------------------------------------------- a run's epoch
def test_an_epoch_is_newer_than_the_last_run_s_even_with_the_clock_stepped_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    now = 1_700_000_000_000_000  # µs since 1970
    monkeypatch.setattr(time, "time_ns", lambda: now * 1000)
    first = draw_epoch(tmp_path, "arm")
    assert first == now
    assert draw_epoch(tmp_path, "arm") == now + 1  # the same microsecond: still newer
    # the clock stepped back less than EPOCH_AHEAD: the run is still newer, and plausible
    (tmp_path / "arm-epoch.json").write_text(json.dumps({"epoch": now + EPOCH_AHEAD - 1}))
    assert draw_epoch(tmp_path, "arm") == now + EPOCH_AHEAD


def test_a_clock_far_behind_the_last_run_stops_the_plant_and_says_why(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every node refuses an epoch more than EPOCH_AHEAD ahead of its clock: a plant that drew
    one would run unheard for hours (a PC with no battery clock); it refuses to start instead."""
    now = 1_700_000_000_000_000
    monkeypatch.setattr(time, "time_ns", lambda: now * 1000)
    path = tmp_path / "arm-epoch.json"
    path.write_text(json.dumps({"epoch": now + 3600 * 10**6}))  # the clock stepped back an hour
    with pytest.raises(ConfigError) as err:
        draw_epoch(tmp_path, "arm")
    line = str(err.value)
    assert "\n" not in line and "3600.0 s behind" in line and str(path) in line
    assert "NTP" in line and f"delete {path}" in line
    assert json.loads(path.read_text())["epoch"] == now + 3600 * 10**6  # nothing written
