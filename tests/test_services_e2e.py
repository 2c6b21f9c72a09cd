"""End to end: the real distributed system (launcher, router, seven service processes, real
Zenoh, the real FMU) on the shipped deploy files."""

from __future__ import annotations

import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from contracts import Keys
from leadthrough.experiments import analysis
from leadthrough.gains import load_gains, safety_limits
from leadthrough.sandbox import UpRun, alive, isolated_deploy, start_up
from services.common.config import DEPLOY_DIR as DEPLOY
from services.common.deploy import load_deploy
from services.common.robot import PlanarArm, fk2, load_robot
from services.impedance.core import Impedance, ImpedanceInput
from services.recorder.mcap_file import read_messages
from services.runtime.session import session_config
from tests.svc_util import events, load_run, wait_router

pytestmark = pytest.mark.slow
TOPICS = ("plant/state", "operator/hand", "sensor/force", "supervisor/damping", "setpoint")
DURATION = 5.0
N = round(DURATION * 1000)
EVERY = load_deploy(DEPLOY / "single-host.yaml").deploy.rates.chain_every  # plant cycles per chain tick
CHAIN_DT = load_deploy(DEPLOY / "single-host.yaml").deploy.rates.chain_period


def run_path(run: tuple[UpRun, dict[str, Any]]) -> Path:
    """The recording of a :func:`_run`."""
    return Path(run[1]["_path"])


def _run(deploy: Path, tmp: Path, *extra: str, timeout: float = 240.0) -> tuple[UpRun, dict[str, Any]]:
    rec = tmp / "run.mcap"
    deploy = isolated_deploy(deploy, tmp) if deploy.parent == DEPLOY else deploy
    run = start_up(deploy, "--duration", str(DURATION), "--record", str(rec), "--state-dir", str(tmp / "state"), *extra)
    try:
        code = run.wait(timeout)
    finally:
        run.kill_all()
    assert code == 0, run.text
    data: dict[str, Any] = load_run(rec)
    data["_path"] = str(rec)
    return run, data


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory: pytest.TempPathFactory) -> tuple[UpRun, dict[str, Any]]:
    return _run(DEPLOY / "single-host.yaml", tmp_path_factory.mktemp("lockstep"))


def _contiguous(run: dict[str, Any], topic: str, last: int = N - 1) -> None:
    """Every cycle (every chain tick, for the chain's topics) from 0 to at least ``last`` is
    there, with no gap."""
    seqs = sorted(run[topic])
    step = 1 if topic == "plant/state" else EVERY
    last -= last % step
    gaps = sorted(set(range(0, seqs[-1] + 1, step)) - set(seqs))
    assert seqs[0] == 0 and not gaps, f"{topic}: {len(seqs)} messages, gaps at {gaps[:10]}"
    assert seqs[-1] >= last, f"{topic}: ends at {seqs[-1]}"


def test_lockstep_no_cycle_lost(lockstep: tuple[UpRun, dict[str, Any]]) -> None:
    _, run = lockstep
    for topic in TOPICS:
        _contiguous(run, topic)
    assert max(run["plant/state"]) == N


def test_lockstep_recording_is_standard_mcap_with_every_message(lockstep: tuple[UpRun, dict[str, Any]]) -> None:
    """The recording has a summary (``make_reader``); its message count equals what the
    recorder says it wrote, and every plant state published (cycles 0..N: lockstep loses
    none) is in it, once."""
    up, run = lockstep
    path = next(m.group(1) for ln in up.lines if (m := re.search(r"\[recorder\] recording to (\S+)", ln)))
    wrote = next(int(m.group(1)) for ln in up.lines if (m := re.search(r"\[recorder\] wrote (\d+) messages", ln)))
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == wrote
    by_topic = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    keys = Keys(load_robot().name)
    assert by_topic[f"{keys.root}/plant/state"] == N + 1 == len(run["plant/state"])
    for topic in ("sensor/force", "supervisor/damping", "setpoint", "operator/hand"):  # one per chain tick
        assert by_topic[keys.of(topic)] == len(run[topic]) >= N // EVERY, topic


def test_lockstep_last_loop_stats_count_the_whole_run(lockstep: tuple[UpRun, dict[str, Any]]) -> None:
    """Each chain service's last LoopStats is sent as it shuts down: what it says it published
    on its output is every message of that topic the recording holds, to the run's end."""
    _, run = lockstep
    keys = Keys(load_robot().name)
    last: dict[str, dict[str, Any]] = {}
    for topic, m in read_messages(run_path(lockstep)):
        if "/stats/" in topic:
            last[m["service"]] = m
    for service, topic in (("sensor", "sensor/force"), ("supervisor", "supervisor/damping"), ("impedance", "setpoint")):
        said = last[service]["published"].get(keys.of(topic), last[service]["published"].get(topic))
        assert said == len(run[topic]), (service, said, len(run[topic]), last[service]["time"])


def test_lockstep_node_reproduces_the_core(lockstep: tuple[UpRun, dict[str, Any]]) -> None:
    """Feeding the recorded inputs to a fresh impedance core gives the recorded setpoints exactly."""
    _, run = lockstep
    arm = PlanarArm(load_robot())
    imp = Impedance.for_arm(load_gains().impedance, arm, safety_limits(arm.config, load_gains()))
    fo, da, sp = run["sensor/force"], run["supervisor/damping"], run["setpoint"]
    worst = 0.0
    for c in range(0, N, EVERY):
        f, d = fo[c], da[c]
        out = imp.step(
            ImpedanceInput(
                t=f["time"],
                q=(f["q"][0], f["q"][1]),
                force=tuple(f["force"]),
                force_valid=f["valid"] and not f["taring"],
                force_time=f["time"],
                b_c=d["b_c"],
                b_j=(d["b_j"][0], d["b_j"][1]),
                damping_time=d["time"],
                engaged=f["engaged"],
                enabling=f["enabling"] and not f["taring"],
            ),
            CHAIN_DT,
        )
        want = out.q_des
        if sp[c]["mode"] == "idle":  # the node resets the core and sends the measured pose
            imp.reset()
            want = (f["q"][0], f["q"][1])
        worst = max(worst, abs(want[0] - sp[c]["q_des"][0]), abs(want[1] - sp[c]["q_des"][1]))
    waits = [e["detail"] for e in events(run) if e["kind"] == "watchdog"]
    assert worst < 1e-12, f"not deterministic ({worst:.3g} rad); watchdog events: {waits}"


def test_lockstep_follows_hand_with_predicted_lag(lockstep: tuple[UpRun, dict[str, Any]]) -> None:
    _, run = lockstep
    robot = load_robot()
    gains = load_gains()
    l1, l2 = robot.links[0].length, robot.links[1].length
    st, hand = run["plant/state"], run["operator/hand"]
    moved = math.dist(st[0]["truth"]["ee"], st[2000]["truth"]["ee"])
    assert moved > 0.05, "the arm did not follow the hand"
    # servo: the tool tracks the reference the position controller builds from the setpoints
    rec = analysis.load_recording(run_path(lockstep))
    _, ref = analysis.reference_at_states(rec)
    track = [math.dist(rec.ee[i], fk2(ref[i, 0], ref[i, 1], l1, l2)) for i in range(600, N - 1)]
    assert max(track) < 2e-3
    # admittance lag: at constant hand speed v the spring stretches by (B_d v + deadband) / K_h
    lags, predicted = [], []
    for c in range(600, N, EVERY):
        h = hand[c]
        v = math.hypot(*h["anchor_velocity"])
        if (
            not h["engaged"]
            or v == 0.0
            or not all(hand[c - j]["anchor_velocity"] == h["anchor_velocity"] for j in (300, 600))
        ):
            continue  # not yet steady on this segment
        c_at = c + EVERY  # the hand command is for one chain period later
        lags.append(math.dist(h["anchor"], st[c_at]["truth"]["ee"]))
        predicted.append((gains.impedance.damping[0] * v + gains.impedance.force_deadband) / robot.hand.stiffness)
    assert len(lags) > 300 // EVERY
    np.testing.assert_allclose(np.median(lags), np.median(predicted), rtol=0.15)


def test_lockstep_shutdown_fast_and_clean(lockstep: tuple[UpRun, dict[str, Any]]) -> None:
    up, _ = lockstep
    assert up.marks["[up] stopped"] - up.marks["finished the run"] < 2.0
    left = [(s, p) for s, pids in up.pids.items() for p in pids if alive(p)]
    assert not left, f"processes left behind: {left}"


def test_realtime_reports_misses(tmp_path: Path) -> None:
    """Realtime with the position controller as a service of its own: a command that misses
    its cycle's deadline is counted, in every state and in the plant's last line."""
    rt = isolated_deploy(DEPLOY / "single-host.yaml", tmp_path, mode="realtime", overrides={"servo": "process"})
    up, run = _run(rt, tmp_path)
    done = next(ln for ln in up.lines if "plant] done" in ln)
    misses = int(done.split("deadline misses ")[1].split(",")[0])
    print(f"realtime 5 s: {done}")
    last = run["plant/state"][max(run["plant/state"])]
    assert last["status"]["deadline_misses"] == misses
    assert max(run["plant/state"]) == N
    assert misses < N  # reported, and the loop kept running
    assert "[up] WARNING servo: process in realtime" in up.text, up.text  # and up said why to expect them


def test_two_host_on_one_machine(tmp_path: Path) -> None:
    _, run = _run(DEPLOY / "two-host.yaml", tmp_path)
    for topic in TOPICS:
        _contiguous(run, topic)
    assert math.dist(run["plant/state"][0]["truth"]["ee"], run["plant/state"][2000]["truth"]["ee"]) > 0.05


def test_invalid_message_dropped_counted_reported(tmp_path: Path) -> None:
    """Garbage on the force topic: the impedance drops and reports it, the run goes on."""
    rec = tmp_path / "bad.mcap"
    dep = isolated_deploy(DEPLOY / "single-host.yaml", tmp_path)
    up = start_up(dep, "--duration", "3", "--record", str(rec), "--state-dir", str(tmp_path))
    try:
        assert up.wait_for("started local/plant", 60)
        deploy = load_deploy(dep)
        keys = Keys(load_robot().name)
        # as the sensor: the ACL lets only the sensor put ForceSamples
        with zenoh.open(session_config(deploy, "local", mode="client", identity="sensor")) as s:
            states: list[int] = []
            sub = s.declare_subscriber(keys.plant_state, lambda _: states.append(1))
            deadline = time.monotonic() + 60
            while len(states) < 50 and time.monotonic() < deadline:  # the loop is cycling
                time.sleep(0.05)
            sub.undeclare()
            for payload in (
                b"not json",
                b'{"seq": 1, "time": "x"}',
                b'{"seq": 5, "time": 0.0, "force": [NaN, 0], "valid": true, "q": [0, 1]}',
            ):
                s.put(keys.force, payload)
            time.sleep(0.5)
        assert up.wait(180) == 0, up.text
    finally:
        up.kill_all()
    run = load_run(rec)
    bad = [e for e in events(run) if e["kind"] == "invalid_input" and e["service"] == "impedance"]
    assert len(bad) == 3, bad
    assert "finite number" in bad[2]["detail"] and "(dropped 3)" in bad[2]["detail"]
    assert max(run["plant/state"]) == 3000


def test_sigterm_stops_everything(tmp_path: Path) -> None:
    dep = isolated_deploy(DEPLOY / "single-host.yaml", tmp_path)
    up = start_up(dep, "--record", str(tmp_path / "x.mcap"), "--state-dir", str(tmp_path))
    try:
        assert up.wait_for("started local/plant", 60)
        time.sleep(3.0)
        exe = Path(sys.executable).with_name("leadthrough")
        st = subprocess.run([str(exe), "status", str(dep)], capture_output=True, text=True, timeout=60)
        assert st.returncode == 0, st.stdout + st.stderr
        assert {ln.split()[0] for ln in st.stdout.splitlines()[1:] if ln.split()[1] == "up"} == {
            "plant",
            "sensor",
            "supervisor",
            "impedance",
            "operator",
            "recorder",
        }  # and no position: with servo: in_plant (the shipped default) the plant's process runs it
        t0 = time.monotonic()
        up.proc.send_signal(signal.SIGTERM)
        code = up.wait(10)
        elapsed = time.monotonic() - t0
    finally:
        up.kill_all()
    assert code == 0
    assert elapsed < 2.0, f"shutdown took {elapsed:.2f} s:\n" + up.text[-2500:]
    assert not [p for pids in up.pids.values() for p in pids if alive(p)]


def test_up_starts_the_board_emulator(tmp_path: Path) -> None:
    """`plant: board` with `emulator: true` and nothing at the board address: `up` starts the emulator."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    dep = isolated_deploy(
        DEPLOY / "single-host-board.yaml", tmp_path, overrides={"board": {"address": f"127.0.0.1:{port}"}}
    )
    up, run = _run(dep, tmp_path)
    assert any("started local/board-emulator" in ln for ln in up.lines), up.text
    assert run["plant/state"][0]["source"] == "board"
    _contiguous(run, "plant/state", last=N)


def _matched(pub: zenoh.Publisher) -> bool:
    """Whether a subscriber matches ``pub`` (zenoh 1.x returns a MatchingStatus; its stub says bool)."""
    status: Any = pub.matching_status
    return bool(status.matching)


def test_inbox_is_bounded(tmp_path: Path) -> None:
    """A node that does not read its inbox drops (and counts) what exceeds INBOX_LIMIT."""
    from services.runtime.inbox import INBOX_LIMIT
    from services.runtime.node import Node

    dep = isolated_deploy(DEPLOY / "single-host.yaml", tmp_path)
    router = subprocess.Popen(
        [sys.executable, "-c", f"from services.runtime.process import run_router; run_router({str(dep)!r}, 'local')"]
    )
    try:
        wait_router(dep)
        deploy = load_deploy(dep)
        # the impedance subscribes ForceSamples, the sensor may put them (the ACL)
        with (
            Node("impedance", deploy, "local") as node,
            zenoh.open(session_config(deploy, "local", mode="client", identity="sensor")) as s,
        ):
            node.raw_input("sensor/force")
            # every put reaches the node: it is subscribed (as the router knows) and the
            # publisher blocks rather than drops when the link is congested
            pub = s.declare_publisher(node.keys.force, congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 20
            while not _matched(pub) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert _matched(pub), "the node's subscription never reached the publisher"
            for _ in range(INBOX_LIMIT + 500):
                pub.put(b"x")
            deadline = time.monotonic() + 20
            while sum(node.overflow.values()) < 500 and time.monotonic() < deadline:
                time.sleep(0.05)
            pub.undeclare()
            assert node.overflow["sensor/force"] == 500
            assert node.pump(0.1)
    finally:
        router.terminate()
        router.wait(timeout=10)
