"""``leadthrough deploy systemd``: units for one host of a deploy file, checked by systemd-analyze."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from leadthrough.sandbox import isolated_deploy
from leadthrough.systemd import write_units
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy


def test_units_of_the_rt_host(tmp_path: Path) -> None:
    dep = load_deploy(isolated_deploy(DEPLOY_DIR / "two-host.yaml", tmp_path, mode="realtime", isolate=False))
    files = {p.name: p.read_text() for p in write_units(dep, "rt", tmp_path / "units")}
    target = files.pop("leadthrough-fum_scara-rt.target")
    router = files.pop("leadthrough-fum_scara-rt-router.service")
    # servo: in_plant (the shipped default): the plant's process runs the position controller
    assert set(files) == {f"leadthrough-fum_scara-{s}.service" for s in ("plant", "sensor")}
    for name in (*files, "leadthrough-fum_scara-rt-router.service"):
        assert name in target
    assert "services.runtime.process router" in router and "--host rt" in router
    plant = files["leadthrough-fum_scara-plant.service"]
    assert "BindsTo=leadthrough-fum_scara-rt-router.service" in plant
    assert "Restart=on-failure" in plant and "RestartSec=0.2" in plant and "StartLimitBurst=6" in plant
    assert "LimitRTPRIO=60" in plant and "CAP_SYS_NICE" in plant  # realtime: the servo path's priority
    assert "LimitRTPRIO=55" in files["leadthrough-fum_scara-sensor.service"]  # the hand chain, below the servo
    assert "LimitRTPRIO=65" in router  # between hosts every message passes the routers: above every service
    assert f"--deploy {dep.path}" in plant
    own = load_deploy(isolated_deploy(DEPLOY_DIR / "two-host.yaml", tmp_path / "p", overrides={"servo": "process"}))
    assert "leadthrough-fum_scara-position.service" in {p.name for p in write_units(own, "rt", tmp_path / "p" / "u")}
    if shutil.which("systemd-analyze") is None:
        pytest.skip("no systemd-analyze to verify the units")
    r = subprocess.run(
        ["systemd-analyze", "verify", *sorted(str(p) for p in (tmp_path / "units").iterdir())],
        capture_output=True,
        text=True,
    )
    problems = [ln for ln in (r.stdout + r.stderr).splitlines() if "leadthrough-" in ln]
    assert r.returncode == 0 and not problems, r.stdout + r.stderr


def test_unknown_host_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="no host named"):
        write_units(load_deploy(DEPLOY_DIR / "two-host.yaml"), "nowhere", tmp_path)
