"""Two real hosts: two network namespaces joined by a veth pair, one router per namespace, mTLS.

The test makes both namespaces and the veth pair itself, gives them addresses of a /30 of its
own (traffic goes only between the two namespaces it made), writes a copy of
deploy/two-host.yaml whose routers listen on those addresses, makes the certificates with
``leadthrough certs``, runs ``leadthrough up --host rt`` in one namespace and ``--host
supervisory`` in the other, and removes everything when done. It guides (the default operator
scenario, lockstep) and checks the run against the same run on one host: lockstep is
deterministic, so every joint angle of every cycle must agree.

The link-cut test runs the same two hosts in realtime, cuts the veth (``ip link set down``)
while the operator guides, and checks the rt host's fail-safe from the recording: the arm is
braked within 20 ms of the last setpoint and the position controller says why; with the link
back, guiding resumes only after the enabling switch is released and pressed again, with no
jump.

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
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from leadthrough.gains import load_gains
from leadthrough.sandbox import ROOT, UpRun, isolated_deploy, start_up
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy
from services.common.robot import fk2, load_robot
from services.position.core import BRAKE, HOLD
from tests.svc_util import events, load_run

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


def _deploy(tmp: Path, **overrides: Any) -> Path:
    """two-host.yaml with its routers on the namespaces' addresses and certificates to be made;
    ``overrides``: top-level keys replaced (``mode``), and ``services`` per host."""
    data: dict[str, Any] = yaml.safe_load((DEPLOY_DIR / "two-host.yaml").read_text())
    for host, services in overrides.pop("services", {}).items():
        data["hosts"][host]["services"] = services
    data.update(overrides)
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


def _certs_cmd(exe: Path, deploy: Path, tmp: Path) -> list[str]:
    """``leadthrough certs`` for ``deploy`` with the CA put elsewhere (``offline-ca``), as an
    operator moves it offline: ``up`` refuses a readable CA key in ``<certs>-ca`` beside the certs."""
    return [str(exe), "certs", str(deploy), "--out", str(tmp / "certs"), "--ca", str(tmp / "offline-ca")]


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
    made = subprocess.run(_certs_cmd(exe, deploy, tmp_path), capture_output=True)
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


# ---------------------------------------------------------------------------------- link cut
CUT_AT = 3.0  # s of plant time: the link is cut once the operator has been guiding a while
CUT = 0.5  # s of wall time the veth stays down (TCP retransmits resume within ~0.6 s)
CUT_RUN = 14.0  # s of plant time of the whole run
# The operator and the recorder stand at the robot (the rt host), as on a shop floor: the hand
# and its enabling switch stay on the handle through a cut (a hand on the other host would let
# go with its commands), and the recording sees what the rt host did meanwhile.
CUT_PLACEMENT = {
    "rt": ["plant", "position", "sensor", "operator", "recorder"],
    "supervisory": ["supervisor", "impedance"],
}
# The hand chain at real-time priority too (below the servo loop), as on real hosts: at normal
# priority a loaded test machine (the tests run niced) delays setpoints past the 16 ms heartbeat
# and the arm brakes before the cut -- the heartbeat working, but not the cut this test makes.
CUT_PRIORITY = {
    "plant": 60,
    "position": 60,
    "operator": 60,
    "sensor": 55,
    "supervisor": 55,
    "impedance": 55,
    "router": 65,  # every message between the hosts passes both routers: above every service on it
}


# Run inside the rt namespace: prints "plant time, enabling, engaged" of each force sample, so the
# test knows when the operator guides (the test's own namespace cannot reach the routers).
# what the plant says at each chain tick: its time, the enabling switch, and whether the arm is
# guided (switch pressed, brake off). The cut is made while the arm is guided: a loaded machine
# can trip the 16 ms heartbeat before it (the heartbeat working, not the cut this test makes),
# and the operator then re-presses the switch.
WATCH = """
import sys, zenoh
from contracts import Keys, PlantState
from services.common.deploy import load_deploy
from services.common.robot import load_robot
from services.runtime.session import session_config
keys = Keys(load_robot().name)
def show(smp):
    s = PlantState.model_validate_json(smp.payload.to_bytes())
    on = s.status.enabling
    print(f"{s.time:.4f} {int(on)} {int(on and not s.status.brake)}", flush=True)
with zenoh.open(session_config(load_deploy(sys.argv[1]), "rt", mode="client")) as s:
    sub = s.declare_subscriber(keys.plant_state_chain, show)
    sys.stdin.read()
"""


def _watch(ns: str, deploy: Path) -> tuple[subprocess.Popen[str], list[tuple[float, bool, bool]]]:
    proc = subprocess.Popen(
        ["ip", "netns", "exec", ns, sys.executable, "-c", WATCH, str(deploy)],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    seen: list[tuple[float, bool, bool]] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            t, enabling, guided = line.split()
            seen.append((float(t), enabling == "1", guided == "1"))

    threading.Thread(target=read, daemon=True).start()
    return proc, seen


def test_link_cut_holds_then_brakes_and_guiding_resumes_only_after_a_fresh_press(
    namespaces: dict[str, str], tmp_path: Path
) -> None:
    """The veth between the hosts goes down for 0.5 s while the operator guides: the arm is held
    within ``hold_after`` and braked within ``brake_after`` of the newest setpoint that came
    through, and guiding resumes only after the switch is released and pressed again."""
    _check_link_cut(namespaces, tmp_path / "run")


def _check_link_cut(namespaces: dict[str, str], tmp_path: Path) -> None:
    tmp_path.mkdir(parents=True)
    deploy = _deploy(tmp_path, mode="realtime", services=CUT_PLACEMENT, priority=CUT_PRIORITY)
    exe = Path(sys.executable).with_name("leadthrough")
    made = subprocess.run(_certs_cmd(exe, deploy, tmp_path), capture_output=True)
    assert made.returncode == 0, made.stderr
    rec = tmp_path / "cut.mcap"
    state = ("--state-dir", str(tmp_path / "state"))
    veth = f"{TAG}a"  # the rt end of the veth pair
    rt = _up_in(
        namespaces["rt"],
        deploy,
        "rt",
        "--duration",
        str(CUT_RUN),
        *state,
        "--record",
        str(rec),
        "--scenario",
        "link_cut",
    )
    sv = _up_in(namespaces["supervisory"], deploy, "supervisory", "--duration", str(CUT_RUN), *state)
    for host_up in (rt, sv):  # the routers run at the deploy file's priority: check that they do
        assert host_up.wait_for("listening", 60), host_up.text
        assert os.sched_getscheduler(host_up.pids["router"][-1]) == os.SCHED_FIFO, host_up.text
    watch, seen = _watch(namespaces["rt"], deploy)
    try:
        deadline = time.monotonic() + 240
        last = None  # the newest state seen (the watcher goes on appending)
        while time.monotonic() < deadline:
            assert rt.proc.poll() is None and sv.proc.poll() is None, rt.text + "\n---\n" + sv.text
            last = seen[-1] if seen else None
            if last is not None and last[0] >= CUT_AT and last[2]:
                break
            time.sleep(0.005)
        if not seen and watch.poll() is not None:
            assert watch.stderr is not None
            raise AssertionError(f"the watcher failed: {watch.stderr.read()}")
        assert last is not None and last[0] >= CUT_AT and last[2], (
            f"not guiding ({len(seen)} samples: {seen[-3:]})\n{rt.text}\n{sv.text}"
        )
        down = _ip("-n", namespaces["rt"], "link", "set", veth, "down")
        t_cut = last[0]  # plant time, about (the newest plant state seen guided)
        assert down.returncode == 0, down.stderr
        time.sleep(CUT)
        up = _ip("-n", namespaces["rt"], "link", "set", veth, "up")
        t_up = seen[-1][0]
        assert up.returncode == 0, up.stderr
        assert rt.wait(240) == 0, rt.text + "\n---\n" + sv.text
        sv.proc.send_signal(signal.SIGTERM)
        assert sv.wait(30) == 0, sv.text
    finally:
        _ip("-n", namespaces["rt"], "link", "set", veth, "up")  # for the next test in this module
        if watch.stdin is not None:
            watch.stdin.close()
        try:
            watch.wait(10)
        except subprocess.TimeoutExpired:
            watch.kill()
        rt.kill_all()
        sv.kill_all()
    run = load_run(rec)
    st, sp, hand = run["plant/state"], run["setpoint"], run["operator/hand"]
    robot = load_robot()
    l1, l2 = robot.links[0].length, robot.links[1].length
    tiers = load_gains().position.tiers()
    by_time = [st[c] for c in sorted(st)]
    assert by_time[-1]["time"] > t_up + 3.0, "the run ended too soon after the cut"
    guiding = [s for s in by_time if t_cut - 0.05 <= s["time"] <= t_cut]
    assert guiding and guiding[-1]["status"]["enabling"] and not guiding[-1]["status"]["brake"], "not guiding"
    # held within hold_after and braked within brake_after of the newest setpoint that came
    # through to the rt host (the link was cut after it came), and the position controller said
    # why, with how long ago it came
    said = [e for e in events(run) if e["service"] in ("position", "plant") and e["kind"] == "watchdog"]
    lost = next(e for e in said if "link or hand chain lost" in e["detail"] and e["time"] >= guiding[-1]["time"])
    assert lost["detail"].startswith(BRAKE), lost
    assert "brake on" in lost["detail"] and "enabling switch" in lost["detail"], lost
    late = [e for e in said if e["detail"].startswith(HOLD) and guiding[-1]["time"] <= e["time"] <= lost["time"]]
    assert late and late[-1]["value"] <= tiers.hold_after + 0.0011, late  # the first cycle it is late
    assert lost["time"] - late[-1]["time"] == pytest.approx(tiers.brake_after - tiers.hold_after, abs=0.0015)
    t_seen = lost["time"] - lost["value"]  # the plant time the newest setpoint came to the position controller

    # the recording agrees: each state echoes the command the plant applied (its seq: the state it
    # answered, which a late command makes older than the one before) and the age of that command's
    # setpoint's measurement. The last guiding command before the brake followed a recorded
    # setpoint, and the first command that followed it answered the state of t_seen (or, if
    # that command came too late to be applied, one of the next few)
    def src(s: dict[str, Any]) -> tuple[float, float] | None:  # (the command's state time, its setpoint's)
        a = s["applied"]
        if a["seq"] < 0 or a["setpoint_age"] is None or a["seq"] not in st:
            return None
        t_cmd = st[a["seq"]]["time"]
        return t_cmd, t_cmd - a["setpoint_age"]

    followed = [x for s in by_time if s["time"] <= t_seen + 0.005 and (x := src(s)) is not None]
    assert followed, "no command echoed a setpoint before the cut"
    t_sp = followed[-1][1]
    assert any(abs(p["source_time"] - t_sp) < 1e-6 for p in sp.values()), "the Event names no recorded setpoint"
    t_first = min(t_cmd for t_cmd, t_src in followed if abs(t_src - t_sp) < 1e-6)
    assert -1e-6 <= t_first - t_seen <= 0.003, (t_first, t_seen)
    braked = next(s for s in by_time if s["time"] > guiding[-1]["time"] and s["status"]["brake"])
    delay = braked["time"] - t_seen
    print(
        f"link cut at t~{t_cut:.3f} s: newest setpoint came at {t_seen:.3f} s (answering {t_sp:.3f} s), brake on "
        f"at {braked['time']:.3f} s, {delay * 1e3:.1f} ms after it came ({(braked['time'] - t_sp) * 1e3:.1f} ms "
        f"after its measurement, {(braked['time'] - t_cut) * 1e3:.0f} ms after the cut); link up at t~{t_up:.3f} s"
    )
    assert lost["value"] <= tiers.brake_after + 0.0011  # the first cycle the setpoint is lost
    # the cycle the command is sent in, the state that shows it, one late
    assert delay <= tiers.brake_after + 0.004, delay
    # held, not braked, from the hold until the brake: stiff at the measured pose
    between = [s for s in by_time if late[-1]["time"] + 0.0015 < s["time"] < lost["time"]]
    assert between and all(s["applied"]["holding"] and not s["status"]["brake"] for s in between)
    assert not braked["status"]["enabled"]
    # braked all the while the link is down
    assert all(s["status"]["brake"] for s in by_time if braked["time"] <= s["time"] <= t_up)
    # with the link back and the switch still held, the arm stays braked; guiding resumes only
    # after the operator released the switch and pressed it again. (Judged from the brake on: on
    # a loaded machine the watcher's view of the plant lags, so t_up, the newest state it had
    # seen when the link came back, can be before or after the operator's release.)
    resume = next(s for s in by_time if s["time"] > t_up and s["status"]["enabling"] and not s["status"]["brake"])
    between = [s for s in by_time if braked["time"] <= s["time"] < resume["time"]]
    held = [s for s in between if s["status"]["enabling"]]
    released = [s for s in between if not s["status"]["enabling"]]
    assert held and all(s["status"]["brake"] for s in held), "guided under the held switch before a fresh press"
    assert released, "guiding resumed without the enabling switch released"
    assert min(s["time"] for s in released) > max(s["time"] for s in held if s["time"] < released[0]["time"])
    let_go = [h for h in hand.values() if braked["time"] <= h["time"] <= resume["time"] and not h["engaged"]]
    assert let_go, "the operator did not let go"
    idle = [p for p in sp.values() if p["mode"] == "idle" and t_up <= p["source_time"] <= resume["time"]]
    assert idle, "no idle setpoint reached the rt host before guiding resumed"
    t_held = max(s["time"] for s in held) - t_up
    print(
        f"link back: braked under the pressed switch for {t_held:.2f} s more, switch released for "
        f"{len(released)} ms, guiding again at {resume['time']:.3f} s"
    )
    assert any("released" in e["detail"] for e in said if braked["time"] <= e["time"] <= resume["time"])
    again = [e for e in said if "guiding again" in e["detail"] and e["time"] >= resume["time"] - 0.01]
    assert again and again[0]["value"] <= 1e-3, again
    # no jump: the first guiding setpoint followed starts at the tool, and the tool moves smoothly
    first = min(
        (p for p in sp.values() if p["mode"] == "guiding" and p["time"] >= resume["time"] - 0.006),
        key=lambda p: p["time"],
    )
    k = resume["seq"]
    start = fk2(first["q_des"][0], first["q_des"][1], l1, l2)
    gap = math.dist(start, st[k]["truth"]["ee"])
    # (over the states recorded: under load the recorder can miss a plant trace)
    step = max(
        math.dist(st[c]["truth"]["ee"], st[c + 1]["truth"]["ee"])
        for c in range(k - 50, k + 500)
        if c in st and c + 1 in st
    )
    v_max = load_gains().impedance.max_speed
    print(f"resume: first setpoint {gap * 1e3:.3f} mm from the tool, largest tool step {step * 1e3:.3f} mm/ms")
    assert gap <= 1e-3, gap
    assert step <= 2 * v_max * 0.001, step  # never faster than twice the guiding speed limit
    # the arm follows the hand again: the tool travels under guiding (enabling, brake off) after
    # the resume. (Over the rest of the run: on a loaded machine the 16 ms heartbeat can trip
    # again, and the operator then takes 1.8 s to let go and press the switch anew.)
    trips = [e for e in said if "link or hand chain lost" in e["detail"] and e["time"] > resume["time"]]
    guided = [
        math.dist(st[c]["truth"]["ee"], st[c + 1]["truth"]["ee"])
        for c in range(k, max(st))
        if c in st and c + 1 in st and st[c + 1]["status"]["enabling"] and not st[c + 1]["status"]["brake"]
    ]
    print(
        f"after the resume: {len(guided)} guided cycles, tool travel {sum(guided) * 1e3:.1f} mm, "
        f"heartbeat trips {[round(e['time'], 3) for e in trips]}"
    )
    assert sum(guided) >= 0.005, "guiding did not resume"  # 0.1 s of the hand's 5 cm/s
