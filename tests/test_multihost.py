"""Two real hosts: two network namespaces joined by a veth pair, one router per namespace, mTLS.

The test makes both namespaces and the veth pair itself, gives them addresses of a /30 of its
own (traffic goes only between the two namespaces it made), writes a copy of
deploy/two-host.yaml whose routers listen on those addresses, makes the certificates with
``leadthrough certs``, runs ``leadthrough up --host rt`` in one namespace and ``--host
supervisory`` in the other, and removes everything when done. It guides (the default operator
scenario, lockstep) and checks the run against the same run on one host: lockstep is
deterministic, so every joint angle of every cycle must agree.

Needs root and a kernel that allows network namespaces (CI runs as root); skipped with the
reason otherwise.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from leadthrough.sandbox import ROOT, UpRun, isolated_deploy, start_up
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy
from tests.svc_util import load_run

pytestmark = pytest.mark.slow
DURATION = 4.0
N = round(DURATION * 1000)
TAG = f"lt{os.getpid() % 100000}"
NS = {"rt": f"{TAG}rt", "supervisory": f"{TAG}sv"}
SUBNET = f"10.254.{os.getpid() % 250}"
ADDR = {"rt": f"{SUBNET}.1", "supervisory": f"{SUBNET}.2"}


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


def _netns_unavailable() -> str | None:
    """Why this machine cannot run the test, or None."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "needs root to make network namespaces"
    probe = f"{TAG}probe"
    r = _ip("netns", "add", probe)
    if r.returncode != 0:
        return f"the kernel forbids network namespaces here: {r.stderr.strip()}"
    _ip("netns", "del", probe)
    return None


@pytest.fixture(scope="module")
def namespaces() -> Iterator[dict[str, str]]:
    """Two namespaces joined by a veth pair with addresses ADDR; removed afterwards."""
    why = _netns_unavailable()
    if why is not None:
        pytest.skip(why)
    made: list[str] = []
    try:
        for ns in NS.values():
            r = _ip("netns", "add", ns)
            assert r.returncode == 0, r.stderr
            made.append(ns)
        a, b = f"{TAG}a", f"{TAG}b"
        for args in (
            ("link", "add", a, "netns", NS["rt"], "type", "veth", "peer", "name", b, "netns", NS["supervisory"]),
            ("-n", NS["rt"], "addr", "add", f"{ADDR['rt']}/30", "dev", a),
            ("-n", NS["supervisory"], "addr", "add", f"{ADDR['supervisory']}/30", "dev", b),
            ("-n", NS["rt"], "link", "set", a, "up"),
            ("-n", NS["supervisory"], "link", "set", b, "up"),
            ("-n", NS["rt"], "link", "set", "lo", "up"),
            ("-n", NS["supervisory"], "link", "set", "lo", "up"),
        ):
            r = _ip(*args)
            assert r.returncode == 0, f"ip {' '.join(args)}: {r.stderr}"
        ping = subprocess.run(
            ["ip", "netns", "exec", NS["supervisory"], "ping", "-c", "1", "-W", "2", ADDR["rt"]],
            capture_output=True,
            text=True,
        )
        if shutil.which("ping") is not None:
            assert ping.returncode == 0, ping.stdout + ping.stderr
        yield NS
    finally:
        for ns in made:
            _ip("netns", "del", ns)  # takes the veth pair with it


def _deploy(tmp: Path) -> Path:
    """two-host.yaml with its routers on the namespaces' addresses and certificates to be made."""
    data: dict[str, Any] = yaml.safe_load((DEPLOY_DIR / "two-host.yaml").read_text())
    for key in ("robot", "gains"):
        data[key] = str((DEPLOY_DIR / data[key]).resolve())
    data["hosts"]["rt"]["router"] = {"listen": [f"tls/{ADDR['rt']}:7447"]}
    data["hosts"]["supervisory"]["router"] = {
        "listen": [f"tls/{ADDR['supervisory']}:7448"],
        "connect": [f"tls/{ADDR['rt']}:7447"],
    }
    data["security"] = {"certs": "certs", "create": False}  # made below, as on real hosts
    path = tmp / "two-netns.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    load_deploy(path)
    return path


def _up_in(ns: str, deploy: Path, host: str, *args: str) -> UpRun:
    exe = Path(sys.executable).with_name("leadthrough")
    proc = subprocess.Popen(
        ["ip", "netns", "exec", ns, str(exe), "up", str(deploy), "--host", host, *args],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    run = UpRun(proc)
    threading.Thread(target=run._reader, daemon=True).start()
    return run


def test_two_hosts_over_mtls_agree_with_one_host(namespaces: dict[str, str], tmp_path: Path) -> None:
    deploy = _deploy(tmp_path)
    exe = Path(sys.executable).with_name("leadthrough")
    made = subprocess.run([str(exe), "certs", str(deploy), "--out", str(tmp_path / "certs")], capture_output=True)
    assert made.returncode == 0, made.stderr
    rec = tmp_path / "two.mcap"
    common = ("--duration", str(DURATION), "--state-dir", str(tmp_path / "state"))
    rt = _up_in(namespaces["rt"], deploy, "rt", *common)
    sv = _up_in(namespaces["supervisory"], deploy, "supervisory", *common, "--record", str(rec))
    try:
        assert rt.wait(240) == 0, rt.text + "\n---\n" + sv.text
        sv.proc.send_signal(signal.SIGTERM)
        assert sv.wait(30) == 0, sv.text
    finally:
        rt.kill_all()
        sv.kill_all()
    two = load_run(rec)
    # the same on one host
    one_dep = isolated_deploy(DEPLOY_DIR / "single-host.yaml", tmp_path / "one")
    one_rec = tmp_path / "one.mcap"
    one = start_up(one_dep, *common, "--record", str(one_rec))
    try:
        assert one.wait(240) == 0, one.text
    finally:
        one.kill_all()
    single = load_run(one_rec)
    every = load_deploy(DEPLOY_DIR / "two-host.yaml").deploy.rates.chain_every
    assert sorted(two["plant/state"]) == list(range(len(two["plant/state"])))
    for topic in ("setpoint", "sensor/force", "supervisor/damping", "operator/hand"):  # every chain tick
        assert sorted(two[topic]) == list(range(0, every * len(two[topic]), every)), topic
    assert max(two["plant/state"]) == N
    moved = math.dist(two["plant/state"][0]["truth"]["ee"], two["plant/state"][N]["truth"]["ee"])
    assert moved > 0.03, "the arm was not guided"
    worst = max(
        max(abs(a - b) for a, b in zip(two["plant/state"][c]["q"], single["plant/state"][c]["q"], strict=True))
        for c in range(N + 1)
    )
    print(f"two hosts (netns, mTLS) vs one host: moved {moved * 1000:.1f} mm, max |dq| {worst:.3g} rad")
    assert worst == 0.0, f"two-host run differs from the single-host run by {worst} rad"
    # the links were TLS between the namespaces: the supervisory router reached the rt router's address
    assert not any("insecure" in ln for ln in rt.lines + sv.lines)
