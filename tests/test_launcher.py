"""The launcher and the command line against a user's mistakes and an adversary's habits.

User mistakes: each gets one clear line and a non-zero exit, before anything starts. The
slow tests run the real system (``leadthrough up`` on an isolated deploy copy): SIGKILL of
the launcher takes its children along, a second ``up`` of the same deploy is refused while
the first goes on undisturbed, Ctrl-C stops cleanly, and a service that keeps crashing stops
the run with the plant braked.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from contracts import Keys
from leadthrough.sandbox import ROOT, UpRun, UpTimeoutError, alive, isolated_deploy, start_up
from services.common.config import DEPLOY_DIR as DEPLOY
from services.common.deploy import load_deploy
from services.common.robot import load_robot
from services.runtime.session import session_config
from tests.svc_util import load_run, read_standard

EXE = Path(sys.executable).with_name("leadthrough")


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(EXE), *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def deploy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return isolated_deploy(DEPLOY / "single-host.yaml", tmp_path_factory.mktemp("mistakes"))


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (("replay", "/nonexistent/taught.mcap"), "no such file"),
        (("up", "{deploy}", "--scenario", "typo"), "guide, hands_off, joint_limit"),
        (("teach", "--out", "/tmp/x.mcap", "--scenario", "typo"), "no scenario 'typo'"),
        (("up", "{deploy}", "--duration", "-1"), "--duration: must be a plant time in [0, 1e6] s"),
        (("up", "{deploy}", "--duration", "inf"), "finite"),
        (("up", "{deploy}", "--seed", "-3"), "--seed"),
        (("up", "{deploy}", "--speed", "0"), "--speed"),
        (("up", "{deploy}", "--q0=3,0"), "joint 1 at 3.0 rad is outside its range"),
        (("up", "{deploy}", "--q0=nan,0"), "finite"),
        (("up", "{deploy}", "--trajectory", "/nonexistent.json"), "no such file"),
        (("up", "{deploy}", "--record", "/proc/none/run.mcap"), "--record"),
        (("up", "{deploy}", "--host", "nohost"), "no host named 'nohost'"),
        (("up", "/nonexistent/deploy.yaml"), "nonexistent"),
        (("replay", "{deploy}", "--speed", "-2"), "--speed"),
        (("status", "{deploy}"), "cannot reach the router of host local"),
    ],
)
def test_user_mistake_one_line_nonzero_exit(deploy: Path, args: tuple[str, ...], says: str) -> None:
    t0 = time.monotonic()
    r = _cli(*(a.format(deploy=deploy) for a in args))
    elapsed = time.monotonic() - t0
    # (the embedded default makes its certificates on first use, and says so once)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("[security] made")]
    assert r.returncode != 0, r.stderr
    assert len(lines) == 1, r.stderr  # one clear line: no traceback, nothing started
    assert says in lines[0], lines[0]
    assert ".rs:" not in r.stderr and "Traceback" not in r.stderr
    assert elapsed < 20.0  # fails fast, before starting services


# ---------------------------------------------------------------------- the real system
@contextlib.contextmanager
def _plant_seqs(dep: Path, seqs: list[int]) -> Iterator[None]:
    """While inside: the seq of every plant state on the bus is appended to ``seqs``."""
    keys = Keys(load_robot(load_deploy(dep).robot_path).name)
    with zenoh.open(session_config(load_deploy(dep), "local", mode="client")) as s:
        sub = s.declare_subscriber(keys.plant_state, lambda smp: seqs.append(json.loads(smp.payload.to_bytes())["seq"]))
        try:
            yield
        finally:
            sub.undeclare()


def _wait_cycling(up: UpRun, seqs: list[int], n: int = 300, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while (not seqs or seqs[-1] < n) and time.monotonic() < deadline:
        assert up.proc.poll() is None, up.text
        time.sleep(0.05)
    assert seqs and seqs[-1] >= n, up.text


def _children(up: UpRun) -> list[int]:
    return [p for pids in up.pids.values() for p in pids]


@pytest.mark.slow
def test_sigkill_of_up_takes_every_child_along(tmp_path: Path) -> None:
    """SIGKILL ``leadthrough up``: within 1 s no child is left, and the recorder, stopped by
    its parent-death signal, still finished a standard MCAP."""
    dep = isolated_deploy(DEPLOY / "single-host.yaml", tmp_path)
    rec = tmp_path / "killed-up.mcap"
    up = start_up(dep, "--record", str(rec), "--state-dir", str(tmp_path / "state"))
    seqs: list[int] = []
    try:
        assert up.wait_for("listening", 60), up.text
        with _plant_seqs(dep, seqs):
            _wait_cycling(up, seqs)
        # the router and every service that is a process of its own (servo: in_plant: not position)
        assert len(up.pids) >= 1 + len(load_deploy(dep).deploy.processes_on("local")), up.pids
        # a wait that times out says what still runs (how a hung stop would show in CI)
        with pytest.raises(UpTimeoutError, match=rf"children still running: .*plant pid={up.pids['plant'][-1]} \("):
            up.wait(0.2)
        os.kill(up.proc.pid, signal.SIGKILL)
        up.proc.wait(timeout=5)
        deadline = time.monotonic() + 1.0
        while any(alive(p) for p in _children(up)) and time.monotonic() < deadline:
            time.sleep(0.02)
        left = [p for p in _children(up) if alive(p)]
    finally:
        up.kill_all()
    assert not left, f"children outlived the launcher by 1 s: {left}"
    run = dict(read_standard(rec))  # finished: summary and counts agree
    assert run


@pytest.mark.slow
def test_second_up_refused_first_undisturbed_then_clean_ctrl_c(tmp_path: Path) -> None:
    """A second ``up`` of the same deploy file: one line, exit != 0, and the first run goes on
    (its plant keeps cycling, no service restarts, every service still up). Then a terminal's
    Ctrl-C stops the first cleanly: exit 0, no "killing", no traceback."""
    dep = isolated_deploy(DEPLOY / "single-host.yaml", tmp_path)
    rec = tmp_path / "first.mcap"
    first = start_up(dep, "--record", str(rec), "--state-dir", str(tmp_path / "state"), new_session=True)
    seqs: list[int] = []
    try:
        assert first.wait_for("listening", 60), first.text
        with _plant_seqs(dep, seqs):
            _wait_cycling(first, seqs)
            second = _cli("up", str(dep), "--state-dir", str(tmp_path / "state2"), timeout=60)
            before = seqs[-1]
            time.sleep(1.0)
            after = seqs[-1]
        status = _cli("status", str(dep))
        assert first.proc.poll() is None, first.text
        os.killpg(first.proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
        code = first.wait(30)
    finally:
        first.kill_all()
    lines = [ln for ln in second.stderr.splitlines() if ln.strip()]
    assert second.returncode != 0 and len(lines) == 1, second.stderr
    assert "already up" in lines[0] and "Traceback" not in second.stderr, lines
    assert after > before  # the first run's loop went on
    assert status.returncode == 0, status.stdout + status.stderr
    assert "exited with" not in first.text and "keeps crashing" not in first.text, first.text
    assert code == 0, first.text
    assert "killing" not in first.text and "Traceback" not in first.text, first.text
    assert not [p for p in _children(first) if alive(p)]
    assert next(read_standard(rec), None) is not None  # the first run's recording is standard MCAP


@pytest.mark.slow
def test_service_that_keeps_crashing_stops_the_run_with_the_plant_braked(tmp_path: Path) -> None:
    """The impedance killed as often as the restart policy allows: ``up`` says so in one line,
    stops the controllers first so the plant brakes (recorded), and exits 1."""
    dep = isolated_deploy(
        DEPLOY / "single-host.yaml",
        tmp_path,
        overrides={"restart": {"max_restarts": 2, "backoff_s": 0.05, "backoff_max_s": 0.1}},
    )
    rec = tmp_path / "crashing.mcap"
    up = start_up(dep, "--record", str(rec), "--state-dir", str(tmp_path / "state"))
    seqs: list[int] = []
    try:
        assert up.wait_for("listening", 60), up.text
        with _plant_seqs(dep, seqs):
            _wait_cycling(up, seqs)
        for n in range(3):  # the first start and two restarts
            deadline = time.monotonic() + 60
            while len(up.pids.get("impedance", [])) < n + 1 and time.monotonic() < deadline:
                time.sleep(0.02)
            pid = up.pids["impedance"][n]
            time.sleep(0.3)
            os.kill(pid, signal.SIGKILL)
        code = up.wait(120)
    finally:
        up.kill_all()
    assert code == 1, up.text
    said = [ln for ln in up.lines if "keeps crashing" in ln]
    assert len(said) == 1 and "impedance" in said[0] and "brakes" in said[0], up.text
    assert "Traceback" not in up.text
    states = load_run(rec)["plant/state"]
    last = states[max(states)]
    assert last["status"]["brake"] and not last["status"]["enabled"], last["status"]
