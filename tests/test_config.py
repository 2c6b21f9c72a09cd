"""Config files: bad values are refused with the file and the field named."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from leadthrough.gains import DEFAULT_GAINS, load_gains
from services.common.config import DEPLOY_DIR, ConfigError
from services.common.deploy import load_deploy
from services.common.robot import DEFAULT_ROBOT, load_robot


def _write(tmp: Path, name: str, data: object) -> Path:
    p = tmp / name
    p.write_text(yaml.safe_dump(data), encoding="utf-8")
    return p


def test_shipped_files_load() -> None:
    assert load_robot().dof == 2
    assert load_gains().impedance.mass == (25.0, 25.0)
    for f in ("single-host.yaml", "two-host.yaml"):
        load_deploy(DEFAULT_ROBOT.parents[1] / f)


def test_negative_mass_names_file_and_field(tmp_path: Path) -> None:
    data = yaml.safe_load(DEFAULT_ROBOT.read_text())
    data["links"][1]["mass"] = -1.0
    p = _write(tmp_path, "bad_robot.yaml", data)
    with pytest.raises(ConfigError) as e:
        load_robot(p)
    assert str(p) in str(e.value) and "links[1].mass" in str(e.value)


def test_critical_zone_outside_range_refused(tmp_path: Path) -> None:
    data = yaml.safe_load(DEFAULT_ROBOT.read_text())
    data["joints"][0]["critical_deg"] = [-120.0, 90.0]
    with pytest.raises(ConfigError, match=r"joints\[0\]"):
        load_robot(_write(tmp_path, "r.yaml", data))


def test_gains_typo_and_nan(tmp_path: Path) -> None:
    data = yaml.safe_load(DEFAULT_GAINS.read_text())
    data["impedance"]["masss"] = 3
    with pytest.raises(ConfigError, match=r"impedance\.masss: Extra inputs"):
        load_gains(_write(tmp_path, "g.yaml", data))
    data = yaml.safe_load(DEFAULT_GAINS.read_text())
    data["position"]["joints"][0]["kp"] = float("nan")
    with pytest.raises(ConfigError, match=r"position\.joints\[0\]\.kp"):
        load_gains(_write(tmp_path, "g2.yaml", data))


def test_fuzzy_gap_refused(tmp_path: Path) -> None:
    data = yaml.safe_load(DEFAULT_GAINS.read_text())
    data["supervisor"]["joints"][0]["sets"]["M"]["points"] = [-80.0, -70.0, 70.0, 80.0]
    with pytest.raises(ConfigError, match="no rule fires"):
        load_gains(_write(tmp_path, "g.yaml", data))


def test_unreadable_and_invalid_yaml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_robot(tmp_path / "missing.yaml")
    p = tmp_path / "broken.yaml"
    p.write_text("links: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_robot(p)


def test_deploy_service_on_two_hosts(tmp_path: Path) -> None:
    data = yaml.safe_load((DEFAULT_ROBOT.parents[1] / "two-host.yaml").read_text())
    data["hosts"]["supervisory"]["services"].append("plant")
    data["robot"] = str(DEFAULT_ROBOT)
    data["gains"] = str(DEFAULT_GAINS)
    with pytest.raises(ConfigError, match="plant is placed on both"):
        load_deploy(_write(tmp_path, "d.yaml", data))


def test_deploy_missing_robot_file(tmp_path: Path) -> None:
    data = yaml.safe_load((DEFAULT_ROBOT.parents[1] / "single-host.yaml").read_text())
    p = _write(tmp_path, "d.yaml", data)  # relative robot path does not exist beside it
    with pytest.raises(ConfigError, match="robot: no such file"):
        load_deploy(p)


def test_run_options_round_trip() -> None:
    """Every run option reaches the service processes (the launcher passes them as arguments)."""
    import argparse

    from services.runtime.options import ServiceOptions, add_service_arguments, service_options

    opts = ServiceOptions(
        duration=2.5, record="r.mcap", scenario="s.yaml", seed=3, q0=(-0.5, 1.0), supervisor=False, state_dir="/tmp/x"
    )
    p = argparse.ArgumentParser()
    add_service_arguments(p)
    assert service_options(p.parse_args(opts.to_args())) == opts


def test_routers_below_a_service_are_a_priority_inversion_warning(tmp_path: Path) -> None:
    """Two hosts in realtime: routers must run above every prioritised service (shipped: 65)."""
    shipped = load_deploy(DEPLOY_DIR / "two-host.yaml").deploy
    assert shipped.model_copy(update={"mode": "realtime"}).priority_inversions() == []
    low = shipped.model_copy(update={"mode": "realtime", "priority": {**shipped.priority, "router": 55}})
    (line,) = low.priority_inversions()
    assert "SCHED_FIFO 55" in line and "operator 60" in line and "plant 60" in line and "router: 65" in line
    unset = shipped.model_copy(update={"mode": "realtime", "priority": {"plant": 60}})
    assert "normal priority" in unset.priority_inversions()[0]
    assert low.model_copy(update={"mode": "lockstep"}).priority_inversions() == []
    single = load_deploy(DEPLOY_DIR / "single-host.yaml").deploy.model_copy(update={"mode": "realtime"})
    assert single.priority_inversions() == []  # one host: no routed link to delay, not warned


def test_a_realtime_servo_loop_over_the_bus_is_warned() -> None:
    """Realtime with ``servo: process`` (every cycle a Zenoh round trip) gets a warning naming
    the fix; the shipped deploy files (in_plant) and lockstep do not."""
    for name in ("single-host.yaml", "two-host.yaml", "single-host-board.yaml"):
        shipped = load_deploy(DEPLOY_DIR / name).deploy
        assert shipped.model_copy(update={"mode": "realtime"}).servo_over_bus() == [], name
    own = load_deploy(DEPLOY_DIR / "single-host.yaml").deploy.model_copy(update={"servo": "process"})
    assert own.servo_over_bus() == []  # lockstep: as fast as the round trips go, nothing missed
    (line,) = own.model_copy(update={"mode": "realtime"}).servo_over_bus()
    assert "servo: process in realtime" in line and "servo: in_plant" in line
