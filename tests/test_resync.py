"""Never trust a message's own clock; resynchronise after a restart or a stall (issue 12).

Against the real system (launcher, router, services, FMU):

* an attacker on an unsecured bus who watches the states (so knows the run's epoch) sends a
  MotorCommand with ``seq`` 1e12 and ``time`` 1e9, commands and setpoints whose time is far
  ahead, PlantStates with a future seq or of another run, while the operator guides: every
  one is dropped and counted by an Event, and the arm goes exactly where the same run without
  the attack goes (lockstep is deterministic: < 1 mm);
* the plant is SIGKILLed while the operator guides in realtime and the launcher restarts it
  (a new run: a new epoch, seq 0, t 0): the services say so, drop the old run's inputs, and the
  first setpoint of the new run is the measured pose; the arm never moves faster than the
  guiding limit;
* the impedance is stopped (SIGSTOP) for 1 s in realtime and resumed: its backlog is passed
  over, not replayed; the setpoints resume at the measured pose, no faster than the limit.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import queue
import signal
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Literal

import pytest
import zenoh

from contracts import JointSetpoint, Keys, MotorCommand, PlantState
from leadthrough.gains import load_gains
from leadthrough.sandbox import UpRun, isolated_deploy, plain_tcp_source, start_up
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy
from services.common.robot import fk2, jac2, load_robot
from services.runtime.session import session_config
from tests.svc_util import back_and_forth, read_standard

pytestmark = pytest.mark.slow
KEYS = Keys(load_robot().name)
ROBOT = load_robot()
L1, L2 = ROBOT.links[0].length, ROBOT.links[1].length
V_MAX = load_gains().impedance.max_speed  # m/s: the guiding limit (the admittance's cap)
REDUCED = load_gains().impedance.reduced_speed  # m/s: the bound on the tool's speed
SCENARIO = back_and_forth(10)


def _by_epoch(rec: Path) -> dict[int, dict[str, dict[int, dict[str, Any]]]]:
    """Recorded messages by epoch, topic (below the robot's root) and seq; events by arrival."""
    out: dict[int, dict[str, dict[int, dict[str, Any]]]] = defaultdict(lambda: defaultdict(dict))
    for topic, m in read_standard(rec):
        key = topic.split("/", 2)[-1]
        box = out[int(m["epoch"])][key]
        box[len(box) if key.startswith("events/") else int(m["seq"])] = m
    return out


def _the_run(rec: Path) -> dict[str, dict[int, dict[str, Any]]]:
    """The one run (epoch) of a recording; what services said before they saw it (epoch 0) joins it."""
    runs = _by_epoch(rec)
    (epoch,) = (e for e in runs if e and "plant/state" in runs[e])
    run = runs[epoch]
    for key, box in runs.get(0, {}).items():
        for i, m in box.items():
            run[key][len(run[key]) if key.startswith("events/") else i] = m
    return run


def _events(run: dict[str, dict[int, dict[str, Any]]]) -> list[dict[str, Any]]:
    return [e for k, box in run.items() if k.startswith("events/") for e in box.values()]


def _tool(q: list[float]) -> tuple[float, float]:
    return fk2(q[0], q[1], L1, L2)


def _tool_speed(st: dict[str, Any]) -> float:
    q, qd = st["q"], st["truth"]["qd"]
    j11, j12, j21, j22 = jac2(q[0], q[1], L1, L2)
    return math.hypot(j11 * qd[0] + j12 * qd[1], j21 * qd[0] + j22 * qd[1])


def _check_setpoints(run: dict[str, dict[int, dict[str, Any]]], every: int, period: float, resumed: int) -> None:
    """Consecutive setpoints move no faster than the guiding limit, or start again at the
    measured pose (the impedance does after a stall of its own); where they resumed after the
    outage (setpoint ``resumed``) the first one is the measured pose."""
    sp, st = run["setpoint"], run["plant/state"]

    def at_pose(b: int) -> float:
        # the state of cycle b, or the nearest recorded one (under load the recorder can miss a
        # plant trace; where setpoints resume the arm is held or braked, at rest)
        near = min((c for c in range(b - 5, b + 6) if c in st), key=lambda c: abs(c - b), default=None)
        return math.dist(_tool(sp[b]["q_des"]), _tool(st[near]["q"])) if near is not None else math.inf

    seqs = sorted(sp)
    steps = [
        (math.dist(_tool(sp[a]["q_des"]), _tool(sp[b]["q_des"])), b)
        for a, b in itertools.pairwise(seqs)
        if b == a + every
    ]
    bad = [(d, b) for d, b in steps if d > 1.02 * V_MAX * period and at_pose(b) > 1e-3]
    assert not bad, f"setpoints jumped (mm, seq): {[(round(d * 1000, 2), b) for d, b in bad[:10]]}"
    assert at_pose(resumed) < 1e-3, f"setpoints resumed at {resumed} {at_pose(resumed) * 1000:.2f} mm from the pose"


def _wait_seq(dep: Path, up: UpRun, target: int, timeout: float = 120.0) -> None:
    """Wait until the plant has published state ``target`` (seen as the read-only observer)."""
    seen = [-1]
    _wait_line(up, "listening")  # the router is up
    with zenoh.open(session_config(load_deploy(dep), "local", mode="client")) as s:
        sub = s.declare_subscriber(
            KEYS.plant_state,
            lambda smp: seen.__setitem__(0, max(seen[0], int(json.loads(smp.payload.to_bytes())["seq"]))),
        )
        deadline = time.monotonic() + timeout
        while seen[0] < target and time.monotonic() < deadline:
            assert up.proc.poll() is None, up.text
            time.sleep(0.02)
        sub.undeclare()
    assert seen[0] >= target, f"the plant reached only {seen[0]}:\n{up.text[-3000:]}"


def _up(
    tmp: Path, mode: Literal["lockstep", "realtime"], *extra: str, insecure: bool = False, duration: float = 10.0
) -> tuple[Path, UpRun, Path]:
    src = DEPLOY_DIR / "single-host.yaml"
    overrides: dict[str, Any] = {"servo": "process"}  # the position service's own inputs are attacked too
    if insecure:  # a source file with tcp/ endpoints: the attacker needs no certificate
        src = plain_tcp_source(tmp, src)
        overrides["security"] = {"insecure_no_tls": True}
    dep = isolated_deploy(src, tmp, mode=mode, overrides=overrides)
    scen = tmp / "scenario.yaml"
    scen.write_text(SCENARIO)
    rec = tmp / "run.mcap"
    args = ["--duration", str(duration), "--scenario", str(scen), "--record", str(rec), "--state-dir", str(tmp / "s")]
    return dep, start_up(dep, *args, *extra), rec


def _attack(deploy_path: Path, n: int) -> int:
    """Watch the states and answer ``n`` of them with forged messages of the right epoch but
    implausible seq or time, with states of a future seq or another run, and with valid JSON of
    extreme numbers (q 1e308, b_j 1e300, time 1e400 and -1) and 100 000 nested ``[``. Returns how
    many states it answered."""
    deploy = load_deploy(deploy_path)
    every = deploy.deploy.rates.chain_every
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps(deploy.deploy.hosts["local"].router.listen))
    states: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
    sent = epoch = seq = 0
    with zenoh.open(c) as s:
        sub = s.declare_subscriber(KEYS.plant_state, lambda smp: states.put(json.loads(smp.payload.to_bytes())))
        deadline = time.monotonic() + 120.0
        while sent < n and time.monotonic() < deadline:
            try:
                m = states.get(timeout=1.0)
            except queue.Empty:
                continue
            try:  # the attacker sees its own forged states too: it answers the plant's only
                real = PlantState.model_validate(m)
            except ValueError:
                continue
            if real.q == [1.5, 2.2] or (sent and (real.epoch != epoch or not seq < real.seq <= seq + 50)):
                continue
            epoch, seq, t = real.epoch, real.seq, real.time
            if seq < 1000:  # once guiding has begun
                continue
            sent += 1
            full = {"torque": [60.0, 30.0], "enable": True}
            s.put(KEYS.command, MotorCommand(epoch=epoch, seq=10**12, time=1e9, **full).model_dump_json())
            s.put(KEYS.command, MotorCommand(epoch=epoch, seq=seq, time=t + 50.0, **full).model_dump_json())
            s.put(KEYS.command, MotorCommand(epoch=epoch - 1, seq=seq, time=t, **full).model_dump_json())
            far = {"q": [1.5, 2.2], "qd": [0.0, 0.0], "force_raw": (0.0, 0.0), "source": "fmu"}
            future = PlantState(epoch=epoch, seq=seq + 100_000, time=t + 100.0, **far).model_dump_json()
            other = PlantState(epoch=epoch - 1, seq=seq + 1, time=t + 0.001, **far).model_dump_json()
            for key in (KEYS.plant_state_servo, KEYS.plant_state_chain):
                s.put(key, future)
                s.put(key, other)
            # valid JSON with extreme numbers (these crashed services before the bounds), and junk
            raw = (
                m_q := json.dumps({**m, "q": [1e308, 1e308]}),
                json.dumps({**m, "time": -1.0}),
                json.dumps({**m, "epoch": epoch}).replace(f'"time": {m["time"]}', '"time": 1e400'),
            )
            for key in (KEYS.plant_state_chain, KEYS.plant_state_servo):
                for payload in raw:
                    s.put(key, payload)
            s.put(KEYS.of("plant/trace"), '{"states": [' + m_q + "]}")
            s.put(KEYS.force, "[" * 100_000)
            if seq % every == 0:
                damping: dict[str, object] = {
                    "schema_version": 1,
                    "epoch": epoch,
                    "seq": seq,
                    "time": t,
                    "kappa": 1.0,
                    "b_c": 0.0,
                }
                damping |= {"b_j": [1e300, 0.0], "singular_zone": False, "joint_zones": [False, False]}
                s.put(KEYS.damping, json.dumps(damping))
                sp = JointSetpoint(
                    epoch=epoch,
                    seq=seq,
                    time=t + 30.0,
                    source_time=t,
                    q_des=[1.5, 2.2],
                    qd_des=[0.0, 0.0],
                    mode="replay",
                )
                s.put(KEYS.setpoint, sp.model_dump_json())
        sub.undeclare()
    return sent


def test_implausible_messages_are_dropped_and_counted(tmp_path: Path) -> None:
    (tmp_path / "control").mkdir()
    (tmp_path / "attacked").mkdir()
    _, up, rec0 = _up(tmp_path / "control", "lockstep", insecure=True, duration=4.0)
    try:
        assert up.wait(240) == 0, up.text
    finally:
        up.kill_all()
    dep, up, rec1 = _up(tmp_path / "attacked", "lockstep", insecure=True, duration=4.0)
    try:
        assert up.wait_for("started local/plant", 60), up.text
        sent = _attack(dep, 300)
        assert up.wait(240) == 0, up.text
    finally:
        up.kill_all()
    assert sent >= 200, f"the attacker answered only {sent} states"
    assert "restart" not in up.text, up.text  # no service exited
    run0, run1 = _the_run(rec0), _the_run(rec1)
    st0, st1 = run0["plant/state"], run1["plant/state"]
    assert sorted(st0) == sorted(st1) == list(range(4001))
    worst = max(math.dist(st0[k]["truth"]["ee"], st1[k]["truth"]["ee"]) for k in st0)
    assert worst < 1e-3, f"the attack moved the arm {worst * 1000:.3f} mm off its path"
    moved = max(math.dist(st0[0]["truth"]["ee"], st0[k]["truth"]["ee"]) for k in st0)
    assert moved > 0.02, "the operator did not guide: the comparison proves nothing"
    assert max(abs(s["applied"]["torque"][0]) for s in st1.values()) < 59.0  # full torque was never applied
    # each kind of rejection is counted by an Event of the service that dropped it
    dropped = [e["detail"] for e in _events(run1) if e["kind"] == "invalid_input"]
    for service, topic, why in (
        ("plant", "position/command", "seq jumps ahead"),
        ("plant", "position/command", "time ahead"),
        ("plant", "position/command", "of another run"),
        ("position", "plant/state/servo", "seq jumps ahead"),
        ("position", "plant/state/servo", "of another run"),
        ("position", "setpoint", "time ahead"),
        ("sensor", "plant/state/chain", "seq jumps ahead"),
        ("supervisor", "plant/state/chain", "of another run"),
        ("sensor", "plant/state/chain", "PlantState: q.0"),  # 1e308
        ("supervisor", "plant/state/chain", "PlantState: time"),  # -1, 1e400
        ("operator", "plant/state/chain", "PlantState: q.0"),
        ("position", "plant/state/servo", "PlantState: time"),
        ("impedance", "supervisor/damping", "DampingCommand: b_j.0"),  # 1e300
        ("impedance", "sensor/force", "ForceSample: : payload longer"),  # 100 000 nested [
        ("recorder", "plant/trace", "PlantTrace"),
    ):
        box = [e for e in _events(run1) if e["service"] == service and e["kind"] == "invalid_input"]
        assert any(e["detail"].startswith(topic) and why in e["detail"] for e in box), (
            service,
            topic,
            why,
            dropped[:30],
        )


def _restarted(up: UpRun, name: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while len(up.pids.get(name, [])) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(up.pids[name]) == 2, f"{name} was not restarted:\n{up.text}"


def _wait_line(up: UpRun, text: str, timeout: float = 120.0) -> None:
    assert up.wait_for(text, timeout), up.text


def test_plant_restart_starts_a_new_run_without_a_jump(tmp_path: Path) -> None:
    dep, up, rec = _up(tmp_path, "realtime", duration=9.0)
    try:
        _wait_seq(dep, up, 3000)  # tared, gripped, guiding
        os.kill(up.pids["plant"][-1], signal.SIGKILL)
        _restarted(up, "plant")
        assert up.wait(120) == 0, up.text
    finally:
        up.kill_all()
    restarts = [ln for ln in up.lines if "restart 1 in" in ln]
    assert len(restarts) == 1 and "plant" in restarts[0], restarts  # only the plant went down
    runs = _by_epoch(rec)
    epochs = sorted(e for e in runs if e and "plant/state" in runs[e])
    assert len(epochs) == 2, f"expected two runs, got {epochs}:\n{up.text[-3000:]}"
    old, new = runs[epochs[0]], runs[epochs[1]]
    assert max(old["plant/state"]) > 2500 and min(new["plant/state"]) == 0
    deploy = load_deploy(dep).deploy
    every, period = deploy.rates.chain_every, deploy.rates.chain_period
    # every consumer of the plant said it followed the new run
    said = {e["service"] for e in _events(new) if e["kind"] == "watchdog" and "new run" in e["detail"]}
    assert {"position", "sensor", "supervisor", "operator", "impedance"} <= said, said
    # the new run's setpoints start at the measured pose and move no faster than the limit,
    # and so does the arm
    _check_setpoints(new, every, period, min(new["setpoint"]))
    fastest = max(_tool_speed(s) for s in new["plant/state"].values())
    assert fastest <= REDUCED, f"the arm moved at {fastest:.3f} m/s after the restart"
    assert any(s["applied"]["seq"] >= 0 and not s["status"]["brake"] for s in new["plant/state"].values())
    # the operator waited for the new run's tare again (it stops receiving the samples after a
    # tare and takes them up again in a new run) and grips again
    assert any(h["engaged"] for h in new["operator/hand"].values()), "the operator never gripped in the new run"


def test_impedance_stopped_for_a_second_resumes_without_a_jump(tmp_path: Path) -> None:
    dep, up, rec = _up(tmp_path, "realtime", duration=9.0)
    try:
        _wait_seq(dep, up, 3000)  # tared, gripped, guiding
        pid = up.pids["impedance"][-1]
        os.kill(pid, signal.SIGSTOP)
        time.sleep(1.0)
        os.kill(pid, signal.SIGCONT)
        assert up.wait(120) == 0, up.text
    finally:
        up.kill_all()
    assert "restart" not in up.text, up.text  # nobody exited
    run = _the_run(rec)
    deploy = load_deploy(dep).deploy
    every, period = deploy.rates.chain_every, deploy.rates.chain_period
    seqs = sorted(run["setpoint"])
    gap, resumed = max((b - a, b) for a, b in itertools.pairwise(seqs))
    assert gap >= 800, f"no 1 s gap in the setpoints (longest {gap} cycles)"
    _check_setpoints(run, every, period, resumed)
    # the position controller braked (or held), and said so, while the setpoints were missing
    said = [e["detail"] for e in _events(run) if e["service"] == "position" and e["kind"] == "watchdog"]
    assert any("hand chain lost" in d or "setpoints stale" in d for d in said), said
    fastest = max(_tool_speed(s) for s in run["plant/state"].values())
    assert fastest <= REDUCED, f"the arm moved at {fastest:.3f} m/s"
