"""Attacks from inside the bus (issue 24), with a real certificate, against the real system.

An attacker holding a valid certificate may put on the keys its identity publishes; what it
says there must still be judged. Two attacks, each through a real Zenoh session with the
certificate of the service it impersonates (the ACL lets every put through):

* **a forged epoch** (the sensor's certificate): ForceSamples on ``sensor/force`` of epoch
  2^53 at the start of a run (seq 0..), while the operator guides in lockstep. Adopted, it
  would lock the impedance out of the real stream: a brake, guiding over.
  The epoch comes only from the plant's state, so each is dropped and counted
  (``foreign_epoch``), and the arm goes exactly where the same run without the attack goes
  (lockstep is deterministic: < 1 mm), guiding on after the attack.
* **replay setpoints far from the pose** (the replay service's certificate): every chain
  tick a ``replay`` setpoint 0.5 rad from the measured pose, while nobody touches the arm.
  Followed, the arm would jump there at full torque; each is refused and counted
  (``replay_refused``), said in an Event, and the arm moves less than 1 mm.
"""

from __future__ import annotations

import json
import math
import queue
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import pytest
import zenoh

from contracts import ForceSample, JointSetpoint, Keys
from leadthrough.sandbox import UpRun, isolated_deploy, start_up
from services.common.config import DEPLOY_DIR
from services.common.deploy import LoadedDeploy, load_deploy
from services.common.robot import load_robot
from services.runtime.session import session_config
from tests.svc_util import back_and_forth, read_standard

pytestmark = pytest.mark.slow
KEYS = Keys(load_robot().name)
SECURED = {"certs": "certs", "create": True}
FORGED_EPOCH = 2**53


def _attacker(deploy: LoadedDeploy, identity: str) -> zenoh.Config:
    """A peer session with ``identity``'s valid certificate and no ACL of its own."""
    c = session_config(deploy, "local", mode="peer", identity=identity)
    c.insert_json5("access_control", json.dumps({"enabled": False}))
    return c


def _up(
    tmp: Path, mode: Literal["lockstep", "realtime"], scenario: str, duration: float
) -> tuple[LoadedDeploy, UpRun, Path]:
    tmp.mkdir(parents=True, exist_ok=True)
    dep = isolated_deploy(DEPLOY_DIR / "single-host.yaml", tmp, mode=mode, overrides={"security": SECURED})
    scen = tmp / "scenario.yaml"
    scen.write_text(scenario)
    rec = tmp / "run.mcap"
    args = ["--duration", str(duration), "--scenario", str(scen), "--record", str(rec), "--state-dir", str(tmp / "s")]
    return load_deploy(dep), start_up(dep, *args), rec


def _by_epoch(rec: Path) -> dict[int, dict[str, dict[int, dict[str, Any]]]]:
    """Recorded messages by epoch, topic (below the robot's root) and seq; events and stats by arrival."""
    out: dict[int, dict[str, dict[int, dict[str, Any]]]] = defaultdict(lambda: defaultdict(dict))
    for topic, m in read_standard(rec):
        key = topic.split("/", 2)[-1]
        box = out[int(m["epoch"])][key]
        box[len(box) if key.startswith(("events/", "stats/")) else int(m["seq"])] = m
    return out


def _plant_run(rec: Path) -> tuple[int, dict[str, dict[int, dict[str, Any]]]]:
    """The plant's one run (its epoch and its messages), with what services said at epoch 0."""
    runs = _by_epoch(rec)
    (epoch,) = (e for e in runs if e and "plant/state" in runs[e])
    run = runs[epoch]
    for key, box in runs.get(0, {}).items():
        for i, m in box.items():
            run[key][len(run[key]) if key.startswith(("events/", "stats/")) else i] = m
    return epoch, run


def _events(run: dict[str, dict[int, dict[str, Any]]]) -> list[dict[str, Any]]:
    return [e for k, box in run.items() if k.startswith("events/") for e in box.values()]


def _extra(run: dict[str, dict[int, dict[str, Any]]], service: str, name: str) -> float:
    """The largest ``extra[name]`` in ``service``'s LoopStats."""
    return max((s["extra"].get(name, 0.0) for s in run.get(f"stats/{service}", {}).values()), default=0.0)


def _chain_states(s: zenoh.Session, after: int, n: int) -> Iterator[dict[str, Any]]:
    """The plant's chain states from seq ``after`` on, as the attacker sees them, until the
    caller has taken ``n`` or 120 s have passed."""
    states: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
    s.declare_subscriber(KEYS.plant_state_chain, lambda smp: states.put(json.loads(smp.payload.to_bytes())))
    deadline = time.monotonic() + 120.0
    taken = 0
    while taken < n and time.monotonic() < deadline:
        try:
            m = states.get(timeout=1.0)
        except queue.Empty:
            continue
        if m["seq"] >= after:
            taken += 1
            yield m


def _forge_epoch(deploy: LoadedDeploy, after: int, n: int) -> tuple[int, int]:
    """As the sensor: once the plant passes seq ``after``, ``n`` ForceSamples of epoch 2^53 at
    the start of a run (seq 0, 5, ...), one per chain state, with the measured pose and the
    switch held. Returns (the plant's seq at the first one, how many were sent)."""
    every = deploy.deploy.rates.chain_every
    sent, first = 0, -1
    with zenoh.open(_attacker(deploy, "sensor")) as s:
        for m in _chain_states(s, after, n):
            first = m["seq"] if first < 0 else first
            k = sent * every
            forged = ForceSample(
                epoch=FORGED_EPOCH,
                seq=k,
                time=k / 1000.0,
                force=(0.0, 0.0),
                valid=True,
                q=m["q"],
                enabling=True,
                engaged=True,
            )
            s.put(KEYS.force, forged.model_dump_json())
            sent += 1
    return first, sent


def test_forged_epoch_on_the_force_key_is_dropped_and_guiding_goes_on(tmp_path: Path) -> None:
    scenario = back_and_forth(4)
    _, up0, rec0 = _up(tmp_path / "control", "lockstep", scenario, 5.0)
    try:
        assert up0.wait(240) == 0, up0.text
    finally:
        up0.kill_all()
    deploy, up, rec = _up(tmp_path / "attacked", "lockstep", scenario, 5.0)
    try:
        assert up.wait_for("started local/plant", 60), up.text
        first, sent = _forge_epoch(deploy, 1200, 40)
        assert up.wait(240) == 0, up.text
    finally:
        up.kill_all()
    assert sent == 40 and first >= 1200, (first, sent)
    (_, run0), (epoch, run1) = _plant_run(rec0), _plant_run(rec)
    assert epoch < FORGED_EPOCH
    st0, st1 = run0["plant/state"], run1["plant/state"]
    assert sorted(st0) == sorted(st1) == list(range(5001)), "a run lost states"
    worst = max(math.dist(st0[k]["truth"]["ee"], st1[k]["truth"]["ee"]) for k in st0)
    assert worst < 1e-3, f"the forged epoch moved the arm {worst * 1000:.3f} mm off its path"
    # guiding went on after the attack: the arm moved, driven by the impedance's setpoints
    moved = max(math.dist(st1[first]["truth"]["ee"], st1[k]["truth"]["ee"]) for k in st1 if k > first)
    assert moved > 0.02, f"the arm moved only {moved * 1000:.1f} mm after the attack: guiding stopped"
    guided = [k for k, sp in run1["setpoint"].items() if k > first + 500 and sp["mode"] == "guiding"]
    assert len(guided) > 100, f"only {len(guided)} guiding setpoints of the plant's run after the attack"
    events = _events(run1)
    new_runs = [e for e in events if e["kind"] == "watchdog" and "new run" in e["detail"]]
    assert not new_runs, f"a service adopted the forged epoch: {new_runs[:3]}"
    # dropped, counted and said by the impedance (the operator, the other consumer of the force
    # key, no longer subscribes to it once it has seen the tare)
    said = [e for e in events if e["service"] == "impedance" and "foreign_epoch" in e.get("detail", "")]
    assert said, [e["detail"] for e in events if e["kind"] == "invalid_input"][:20]
    assert _extra(run1, "impedance", "foreign_epoch") >= sent, run1.get("stats/impedance")


def _forge_replay(deploy: LoadedDeploy, after: int, n: int, offset: float) -> int:
    """As the replay: once the plant passes seq ``after``, answer ``n`` chain states with a
    ``replay`` setpoint ``offset`` [rad] from the measured pose on each joint, due at the next
    tick. Returns how many were sent."""
    period = deploy.deploy.rates.chain_period
    sent = 0
    with zenoh.open(_attacker(deploy, "replay")) as s:
        for m in _chain_states(s, after, n):
            q_des = [m["q"][0] + offset, m["q"][1] - offset]
            sp = JointSetpoint(
                epoch=m["epoch"],
                seq=m["seq"],
                time=m["time"] + period,
                source_time=m["time"],
                q_des=q_des,
                qd_des=[0.0, 0.0],
                mode="replay",
            )
            s.put(KEYS.setpoint, sp.model_dump_json())
            sent += 1
    return sent


def test_replay_setpoints_far_from_the_pose_are_refused(tmp_path: Path) -> None:
    hands_off = (DEPLOY_DIR / "scenarios" / "hands_off.yaml").read_text()
    deploy, up, rec = _up(tmp_path, "realtime", hands_off, 4.0)
    try:
        assert up.wait_for("started local/plant", 60), up.text
        sent = _forge_replay(deploy, 500, 300, 0.5)
        assert up.wait(240) == 0, up.text
    finally:
        up.kill_all()
    assert sent == 300, sent
    _, run = _plant_run(rec)
    states = [run["plant/state"][k] for k in sorted(run["plant/state"])]
    x0 = states[0]["truth"]["ee"]
    worst = max(math.dist(x0, s["truth"]["ee"]) for s in states)
    assert worst < 1e-3, f"the forged replay moved the arm {worst * 1000:.2f} mm"
    forged = [sp for sp in run["setpoint"].values() if sp["mode"] == "replay"]
    assert len(forged) > 100, f"the recording holds only {len(forged)} of the forged setpoints"
    # refused, counted and said by the position controller (in the plant's process: servo in_plant)
    loop = "plant" if deploy.deploy.servo == "in_plant" else "position"
    said = [e for e in _events(run) if e["service"] == loop and "replay_refused" in e.get("detail", "")]
    assert said, [e["detail"] for e in _events(run) if e["service"] == loop][:20]
    assert _extra(run, loop, "replay_refused") >= 100, run.get(f"stats/{loop}")
