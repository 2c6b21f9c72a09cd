"""``leadthrough deploy systemd``: units for one host of a deploy file, checked by systemd-analyze."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from leadthrough.sandbox import isolated_deploy
from leadthrough.systemd import HARDENING, exposure, identity_of, write_units
from services.common import security
from services.common.config import DEPLOY_DIR
from services.common.deploy import LoadedDeploy, load_deploy

#: The highest ``systemd-analyze security`` exposure a generated service unit may have. Measured:
#: 1.5 (lockstep), 1.9 (realtime: CAP_SYS_NICE, no RestrictRealtime/PrivateUsers); the units
#: without hardening (root, no sandbox) rate 9.2 "UNSAFE".
MAX_EXPOSURE = 2.0
#: (deploy file, host) of the shipped deploys.
SHIPPED = [("single-host.yaml", "local"), ("two-host.yaml", "rt"), ("two-host.yaml", "supervisory")]


def _analyze_offline() -> str | None:
    """Why ``systemd-analyze security --offline`` cannot run here, or None if it can."""
    exe = shutil.which("systemd-analyze")
    if exe is None:
        return "no systemd-analyze (apt-get install systemd)"
    out = subprocess.run([exe, "--version"], capture_output=True, text=True).stdout
    m = re.match(r"systemd (\d+)", out)
    if not m or int(m.group(1)) < 250:
        return f"systemd-analyze older than 250 has no --offline: {out.splitlines()[:1]}"
    return None


def _deploys(tmp_path: Path) -> list[tuple[LoadedDeploy, str]]:
    """The shipped deploys as they are (lockstep) and in realtime mode (SCHED_FIFO units)."""
    out = []
    for i, (f, host) in enumerate(SHIPPED):
        out.append((load_deploy(DEPLOY_DIR / f), host))
        rt = isolated_deploy(DEPLOY_DIR / f, tmp_path / f"rt{i}", mode="realtime", isolate=False)
        out.append((load_deploy(rt), host))
    return out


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


def test_units_are_hardened_and_load_only_their_own_key(tmp_path: Path) -> None:
    for n, (dep, host) in enumerate(_deploys(tmp_path)):
        files = write_units(dep, host, tmp_path / f"u{n}")
        for p in files:
            if not p.name.endswith(".service"):
                continue
            text = p.read_text()
            lines = text.splitlines()
            name = "router" if p.name.endswith("-router.service") else p.name.split("-")[-1].removesuffix(".service")
            where = f"{dep.path.name} {host} {p.name}"
            for directive in (*HARDENING, "DynamicUser=yes"):
                assert directive in lines, f"{where}: no {directive}"
            assert any(ln.startswith("ProtectHome=") for ln in lines), where
            assert "User=" not in text.replace("DynamicUser=", ""), where
            prio = dep.deploy.priority_of(name)
            caps = [ln for ln in lines if ln.startswith(("CapabilityBoundingSet=", "AmbientCapabilities="))]
            if prio > 0:
                assert caps == ["CapabilityBoundingSet=CAP_SYS_NICE", "AmbientCapabilities=CAP_SYS_NICE"], where
                assert f"LimitRTPRIO={prio}" in lines, where
            else:
                assert caps == ["CapabilityBoundingSet="], where
                assert "RestrictRealtime=yes" in lines and "PrivateUsers=yes" in lines, where
            assert "LimitMEMLOCK" not in text, where
            # its own key, certificate, the CA certificate and the deny list of its host: nothing else
            folder = security.host_dir(dep.certs_dir, host)
            own = security.cert_paths(folder, identity_of(name, host))
            want = {f"LoadCredential={f.name}:{f}" for f in (own.ca, own.cert, own.key, folder / security.DENY_FILE)}
            assert {ln for ln in lines if ln.startswith("LoadCredential=")} == want, where
            assert sum(ln.endswith(".key") for ln in lines if ln.startswith("LoadCredential=")) == 1, where
            if name != "router":
                state = f"/var/lib/leadthrough/fum_scara/{name}"
                assert f"StateDirectory=leadthrough/fum_scara/{name}" in lines, where
                assert f"--state-dir {state}" in text, where
                if name == "recorder":  # its recordings and taught paths, below its working folder
                    assert f"WorkingDirectory={state}" in lines, where


def test_exposure_of_every_unit(tmp_path: Path) -> None:
    why = _analyze_offline()
    if why:
        pytest.skip(why)
    for n, (dep, host) in enumerate(_deploys(tmp_path)):
        files = write_units(dep, host, tmp_path / f"u{n}")
        rated = exposure(files)
        assert len(rated) == sum(p.name.endswith(".service") for p in files)
        over = {u: e for u, e in rated.items() if e > MAX_EXPOSURE}
        assert not over, f"{dep.path.name} {host}: exposure above {MAX_EXPOSURE}: {over}"
    # the threshold tells: the same units without the sandbox (as they were: root, no hardening) fail it
    bare = tmp_path / "bare"
    bare.mkdir()
    for p in files:
        if p.name.endswith(".service"):
            keep = [ln for ln in p.read_text().splitlines() if ln.split("=", 1)[0] not in _SANDBOX]
            (bare / p.name).write_text("\n".join(keep) + "\n")
    assert all(e > MAX_EXPOSURE for e in exposure(bare.iterdir()).values())


#: The directives that make up the sandbox (removed for the comparison above).
_SANDBOX = {ln.split("=", 1)[0] for ln in HARDENING} | {
    "DynamicUser",
    "ProtectHome",
    "CapabilityBoundingSet",
    "AmbientCapabilities",
    "RestrictRealtime",
    "PrivateUsers",
}
