"""Kill test: SIGKILL each service but the plant, in turn, while the operator guides the arm.

After each kill the arm must come to rest (or the brake engage) within 50 ms of plant time
for as long as the service is down, the launcher must restart it, and guiding must resume
with no setpoint jump larger than 1 mm. Where the hand chain went silent (sensor, impedance)
or the position controller restarted, the arm stays braked until the enabling switch is pressed
anew: the simulated operator, seeing the brake, lets go and grips again, as a person would.

The speed check (:func:`setpoint_violations`) measures what the arm is commanded along: a
guiding setpoint answering a state with the motors on and the brake off moves at most
``impedance.max_speed`` per chain period from the setpoint before it. Every other setpoint (idle,
or answering a braked or torque-off state) is a stop: the impedance starts again from the
measured pose there and nobody drives the arm with it (the position controller holds or brakes),
so it must be where the tool is, not within a step of the setpoint before, which led the arm by
the servo's tracking lag (up to 1.6 mm in this scenario).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from contracts import Keys
from leadthrough.gains import load_gains
from leadthrough.sandbox import UpRun, alive, isolated_deploy, start_up
from services.common.config import DEPLOY_DIR as DEPLOY
from services.common.deploy import load_deploy
from services.common.robot import fk2, jac2, load_robot
from services.runtime.liveliness import live_on
from services.runtime.session import session_config
from tests.svc_util import back_and_forth, load_run

pytestmark = pytest.mark.slow

# service -> the topic whose messages stop while it is dead
#: the position controller as a service of its own (the shipped deploy files run it in the
#: plant's process, servo: in_plant): these tests kill its process
OWN_PROCESS = {"servo": "process"}
VICTIMS = {
    "sensor": "sensor/force",
    "supervisor": "supervisor/damping",
    "impedance": "setpoint",
    "position": "applied",  # the commands the plant applied (echoed in its states)
    "operator": "operator/hand",
    "recorder": None,
}
SCENARIO = back_and_forth(15)  # 60 s of back and forth
REST_SPEED = 5e-3  # m/s: "at rest"
HELD_SPEED = 15e-3  # m/s: held against a scripted operator who keeps pulling (guiding speed: 50 mm/s)


def _tool_speed(st: dict[str, Any], l1: float, l2: float) -> float:
    q, qd = st["q"], st["truth"]["qd"]
    j11, j12, j21, j22 = jac2(q[0], q[1], l1, l2)
    return math.hypot(j11 * qd[0] + j12 * qd[1], j21 * qd[0] + j22 * qd[1])


def setpoint_violations(
    sp: dict[int, dict[str, Any]],
    st: dict[int, dict[str, Any]],
    every: int,
    lengths: tuple[float, float],
    step_max: float,
    at_tool: float = 1e-3,
) -> list[tuple[int, int, float, str]]:
    """Setpoints (by seq, recorded ``sp`` and plant states ``st``) that break the no-jump rule:
    ``(previous seq, seq, distance [m], why)``.

    A guiding setpoint the arm may be driven along (its state has the motors on and the brake
    off; a state the recorder missed counts as such) is at most ``step_max`` [m] at the tool
    from the setpoint one chain tick (``every`` cycles) before it. A stop (idle, or the plant
    braked or torque off at its state: the impedance follows the measured pose, the position
    controller holds or brakes the arm) is within ``at_tool`` [m] of the tool instead.
    """
    l1, l2 = lengths

    def x(c: int) -> tuple[float, float]:
        q = sp[c]["q_des"]
        return fk2(q[0], q[1], l1, l2)

    bad = []
    for a, b in itertools.pairwise(sorted(sp)):
        if b != a + every:
            continue
        s = st.get(b)
        driving = sp[b]["mode"] == "guiding" and (s is None or (s["status"]["enabled"] and not s["status"]["brake"]))
        if driving:
            d = math.dist(x(a), x(b))
            if d > step_max:
                bad.append((a, b, d, "guided step faster than the speed limit"))
        elif s is not None:
            d = math.dist(x(b), s["truth"]["ee"])
            if d > at_tool:
                bad.append((a, b, d, f"{sp[b]['mode']} stop not at the tool"))
    return bad


def _wait_seq(seqs: list[int], target: int, up: UpRun, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while (not seqs or seqs[-1] < target) and time.monotonic() < deadline:
        assert up.proc.poll() is None, up.text
        time.sleep(0.02)
    assert seqs and seqs[-1] >= target, f"plant stuck at {seqs[-1] if seqs else None}"


def test_kill_each_service_while_guiding(tmp_path: Path) -> None:
    scen = tmp_path / "scenario.yaml"
    scen.write_text(SCENARIO)
    rec = tmp_path / "kill.mcap"
    dep = isolated_deploy(DEPLOY / "single-host.yaml", tmp_path, overrides=OWN_PROCESS)
    up = start_up(
        dep,
        "--duration",
        "60",
        "--record",
        str(rec),
        "--scenario",
        str(scen),
        "--state-dir",
        str(tmp_path / "state"),
    )
    kills: dict[str, int] = {}
    try:
        deploy = load_deploy(dep)
        keys = Keys(load_robot().name)
        seqs: list[int] = []
        assert up.wait_for("started local/router", 30) and up.wait_for("listening", 30), up.text
        with zenoh.open(session_config(deploy, "local", mode="client")) as s:
            sub = s.declare_subscriber(
                keys.plant_state, lambda smp: seqs.append(json.loads(smp.payload.to_bytes())["seq"])
            )
            target = 1500
            for name in VICTIMS:
                _wait_seq(seqs, target, up)
                pid = up.pids[name][-1]
                kills[name] = seqs[-1]
                os.kill(pid, signal.SIGKILL)
                deadline = time.monotonic() + 60
                while len(up.pids.get(name, [])) < 2 and time.monotonic() < deadline:
                    time.sleep(0.05)
                assert len(up.pids[name]) == 2, f"{name} was not restarted:\n{up.text}"

                # the next victim only once this one is back on the bus (a restart takes seconds)
                while time.monotonic() < deadline and name not in live_on(s, keys):
                    time.sleep(0.1)
                target = seqs[-1] + 2000
            _wait_seq(seqs, target, up)  # guiding goes on after the last restart
            sub.undeclare()
        up.proc.send_signal(signal.SIGTERM)  # the scenario runs longer than needed: stop here
        assert up.wait(60) == 0, up.text
    finally:
        up.kill_all()
    assert not [p for pids in up.pids.values() for p in pids if alive(p)]

    parts = sorted(tmp_path.glob("kill*.mcap"))
    assert len(parts) == 2, parts  # the recorder was killed and wrote a second part
    run = load_run(*parts, killed=(rec,))  # the second part was stopped cleanly: standard MCAP
    robot = load_robot()
    l1, l2 = robot.links[0].length, robot.links[1].length
    st, sp = run["plant/state"], run["setpoint"]
    every = load_deploy(dep).deploy.rates.chain_every
    for name, topic in VICTIMS.items():
        k = kills[name]
        if topic is None:
            continue
        if topic == "applied":  # command k is applied in state k + 1
            have = {s["applied"]["seq"] for s in st.values() if s["applied"]["seq"] >= 0}
            step = 1
        else:
            have, step = set(run[topic]), every
        start = k - 5 * step - (k - 5 * step) % step
        ctx = f"{name} killed at {k}: {topic} seqs {min(have)}..{max(have)} ({len(have)}), states {min(st)}..{max(st)}"
        gap = next((c for c in range(start, max(have) + 1, step) if c not in have), None)
        assert gap is not None, f"no outage in {ctx}"
        back = next((c for c in range(gap, max(have) + 1, step) if c in have), None)
        assert back is not None, f"never back after {gap} in {ctx}"
        # at rest (or braked) within 50 ms of plant time, and held while the service is down
        down = [c for c in range(gap, back) if c in st]
        if len(down) > 50:
            assert any(st[c]["status"]["brake"] or _tool_speed(st[c], l1, l2) < REST_SPEED for c in down[:50]), name
            held = [st[c]["status"]["brake"] or _tool_speed(st[c], l1, l2) < HELD_SPEED for c in down[50:]]
            assert all(held), (name, down[50 + held.index(False)])
        # guiding resumes: the tool moves again after the restart
        later = [c for c in range(back, back + 2500) if c in st]
        assert max(math.dist(st[back]["truth"]["ee"], st[c]["truth"]["ee"]) for c in later) > 0.01, name
        print(f"{name}: killed at {k}, outputs missing from {gap} to {back} ({back - gap} cycles)")
    # no setpoint jump: consecutive guiding setpoints the arm is driven along (a chain period
    # apart) move no faster than the guiding limit, every stop (idle, braked, torque off) is where
    # the tool is, and where setpoints resume after an outage, the first one is where the tool is
    seq_sp = sorted(sp)
    step_max = 1.02 * load_gains().impedance.max_speed * load_deploy(dep).deploy.rates.chain_period
    bad = setpoint_violations(sp, st, every, (l1, l2), step_max)
    assert not bad, bad[:5]
    # and the arm itself: its measured tool speed never above the reduced speed, restarts included
    v_arm = max(_tool_speed(s, l1, l2) for s in st.values() if s.get("truth"))
    assert v_arm <= load_gains().impedance.reduced_speed, v_arm
    print(f"setpoint steps within {step_max * 1e3:.3f} mm per tick; tool speed at most {v_arm * 1e3:.1f} mm/s")
    # (an outage of the chain, not of the recording: the states between were recorded; the
    # recorder's own restart leaves a gap in everything while the arm may be moving)
    resumed = [b for a, b in itertools.pairwise(seq_sp) if b > a + every and all(c in st for c in range(a + 1, b + 1))]
    assert resumed
    for b in resumed:
        assert math.dist(fk2(sp[b]["q_des"][0], sp[b]["q_des"][1], l1, l2), st[b]["truth"]["ee"]) < 1e-3, b


def test_realtime_plant_brakes_when_commands_stop(tmp_path: Path) -> None:
    """Realtime: SIGKILL the position service; within 10 ms of plant time without commands the
    plant turns the torque off and engages the brake; the restarted position service commands
    again and releases the brake once the enabling switch has been pressed anew."""
    dep = isolated_deploy(DEPLOY / "single-host.yaml", tmp_path, mode="realtime", overrides=OWN_PROCESS)
    rec = tmp_path / "rt.mcap"
    up = start_up(dep, "--duration", "10", "--record", str(rec), "--state-dir", str(tmp_path / "state"))
    try:
        assert up.wait_for("listening", 30), up.text
        keys = Keys(load_robot().name)
        seqs: list[int] = []
        with zenoh.open(session_config(load_deploy(dep), "local", mode="client")) as s:
            sub = s.declare_subscriber(
                keys.plant_state, lambda smp: seqs.append(json.loads(smp.payload.to_bytes())["seq"])
            )
            _wait_seq(seqs, 2500, up)
            os.kill(up.pids["position"][-1], signal.SIGKILL)
            sub.undeclare()
        assert up.wait(120) == 0, up.text
    finally:
        up.kill_all()
    run = load_run(rec)
    st = run["plant/state"]
    # the plant's own watchdog (no command applied: seq -1; the position controller may have
    # braked before, when a loaded machine delayed the hand chain's setpoints past its heartbeat)
    # (over the states recorded: under load the recorder can miss a plant trace)
    braked = next(
        c for c in range(2400, max(st)) if c in st and st[c]["status"]["brake"] and st[c]["applied"]["seq"] < 0
    )
    last = max(st[c]["applied"]["seq"] for c in range(2400, braked) if c in st)  # the newest command applied
    # a state the recorder missed before the brake may have applied a newer command (one that
    # answered that state at the latest): judge against the newest such state, a bound that holds
    missed = [c for c in range(last + 1, braked) if c not in st]
    if missed:
        print(f"states {missed[0]}-{missed[-1]} not recorded: the newest command may answer one of them")
        last = max(last, missed[-1])
    t_last = st[last]["time"] if last in st else last / load_deploy(dep).deploy.rates.plant  # its state's time
    assert st[braked]["time"] - t_last <= 0.010 + 0.0025  # 10 ms, the cycle it is noticed in, the next state
    assert not st[braked]["status"]["enabled"]
    back = next(c for c in range(braked, max(st)) if c in st and st[c]["applied"]["seq"] >= 0)
    assert back > braked  # commands again once the restarted position service answers
    # it keeps the arm braked until the operator has released the enabling switch and pressed it
    # again (the simulated operator does, seeing the brake), then releases the brake
    assert any(not st[c]["status"]["brake"] for c in range(back, max(st) + 1) if c in st)
