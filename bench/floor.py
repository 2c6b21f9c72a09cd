"""The floor under the loop's speed figures: the message graph alone, with nothing else.

One process per service, as the deploy file places them, on the real sessions (the deploy
file's mTLS and ACL, the real keys, through the real router) publishing and receiving the
declared topics at the declared rates with payloads of the real messages' sizes, but with no
decoding, no plausibility check, no control law, no statistics and no recording: each node
only answers what the real one answers (the sensor a chain state with a force sample, the
impedance a force sample and its damping with a setpoint, the plant waits for what it waits
for in lockstep). Every node keeps the runtime's threading (a Zenoh callback that queues,
one loop that takes), so what is left is what zenoh-python and the machine cost.

What it shows: how close to a speed target the real services could come on this machine
with this binding, and so how much of each figure of ``bench/loop.py`` is the services' own
Python (the difference) and how much is the bus (this floor). A target below the floor
cannot be met by making the services leaner; only fewer messages, fewer processes or a
compiled runtime move it.

Figures: (r) realtime, 1 kHz plant, the deploy file's priorities: whole-system CPU from
/proc and the plant's deadline misses; (l) lockstep real-time factor. Each for ``servo:
in_plant`` and ``servo: process``.

Run: ``python -m bench.floor`` (prints; ``bench.loop`` puts its figures in docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import zenoh

from contracts import Keys
from contracts.graph import topic
from leadthrough.sandbox import isolated_deploy
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy
from services.common.robot import load_robot
from services.runtime.process import set_priority
from services.runtime.session import session_config

#: Payload sizes [bytes] of the real messages (JSON), measured from a realtime recording.
SIZES = {
    "plant/state/chain": 670,
    "plant/state/servo": 670,
    "plant/trace": 5 * 670 + 60,
    "position/command": 200,
    "sensor/force": 235,
    "supervisor/damping": 185,
    "setpoint": 210,
    "operator/hand": 182,
}
#: What each service subscribes to (as the real one does) and what it answers with.
INPUTS = {
    "sensor": ("plant/state/chain",),
    "supervisor": ("plant/state/chain",),
    "impedance": ("sensor/force", "supervisor/damping"),
    "operator": ("plant/state/chain", "sensor/force"),
    "position": ("plant/state/chain", "plant/state/servo"),
    "recorder": ("plant/trace", "sensor/force", "supervisor/damping", "setpoint", "operator/hand"),
}
ANSWERS = {
    "sensor": {"plant/state/chain": "sensor/force"},
    "supervisor": {"plant/state/chain": "supervisor/damping"},
    "operator": {"plant/state/chain": "operator/hand"},
    "position": {"plant/state/chain": "position/command", "plant/state/servo": "position/command"},
}
LOCKSTEP_WAIT = 4.0  # s the lockstep plant waits for an input, as the deploy files' lockstep_wait
START = 3.0  # s every node waits after opening its session, for the mesh to form


def _payload(key: str, seq: int) -> bytes:
    return struct.pack("<q", seq) + bytes(SIZES[key] - 8)


def _seq(payload: bytes) -> int:
    return int(struct.unpack_from("<q", payload)[0])


class _Bus:
    """A node's session, one inbox for every input (as the runtime's), cached publishers."""

    def __init__(self, deploy_path: Path, name: str) -> None:
        deploy = load_deploy(deploy_path)
        self.realtime = deploy.deploy.mode == "realtime"
        if self.realtime:
            set_priority(name, deploy.deploy.priority_of(name))
        self.keys = Keys(load_robot(deploy.robot_path).name)
        self.session = zenoh.open(session_config(deploy, "local", identity=name))
        self.inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.name = name

    def subscribe(self, key: str) -> None:
        inbox = self.inbox

        def queued(sample: zenoh.Sample) -> None:
            inbox.put((key, sample.payload.to_bytes()))

        self.session.declare_subscriber(self.keys.of(key), queued)

    def publish(self, key: str, seq: int) -> None:
        pub = self.pubs.get(key)
        if pub is None:
            cc = zenoh.CongestionControl.DROP if self.realtime else zenoh.CongestionControl.BLOCK
            full = self.keys.of(key, self.name) if topic(key).per_service else self.keys.of(key)
            pub = self.pubs[key] = self.session.declare_publisher(
                full, congestion_control=cc, priority=zenoh.Priority.REAL_TIME, express=True
            )
        pub.put(_payload(key, seq))


def _serve(bus: _Bus, seconds: float) -> None:
    """A chain service, the position controller or the recorder: answer until the run is over."""
    for key in INPUTS[bus.name]:
        bus.subscribe(key)
    answers = ANSWERS.get(bus.name, {})
    forces: set[int] = set()
    dampings: set[int] = set()
    received = 0
    end = time.monotonic() + START + 4 * seconds + 30
    while time.monotonic() < end:
        try:
            key, payload = bus.inbox.get(timeout=0.5)
        except queue.Empty:
            continue
        received += len(payload)
        seq = _seq(payload)
        if key in answers:
            bus.publish(answers[key], seq)
        elif bus.name == "impedance":
            (forces if key == "sensor/force" else dampings).add(seq)
            if seq in forces and seq in dampings:
                forces.discard(seq)
                dampings.discard(seq)
                bus.publish("setpoint", seq)


@dataclass
class PlantRun:
    """What the plant measured: wall time [s] of ``cycles`` cycles, realtime deadline misses."""

    wall: float
    cycles: int
    misses: int


def _plant(bus: _Bus, seconds: float, servo: str, every: int, dt: float) -> PlantRun:
    """The clock: states out each cycle (a trace each chain period), in lockstep waiting for
    the command and, at a tick, the setpoint and hand of the tick before (as the real plant)."""
    own = servo == "process"
    for key in (("position/command",) if own else ()) + ("setpoint", "operator/hand"):
        bus.subscribe(key)
    for key in ("plant/state/chain", "plant/state/servo", "plant/trace"):
        bus.publish(key, -1)  # declared before the clock starts, as the real plant's
    got: dict[str, set[int]] = {"position/command": set(), "setpoint": set(), "operator/hand": set()}
    time.sleep(START)

    def take(timeout: float) -> bool:
        try:
            key, payload = bus.inbox.get(timeout=timeout) if timeout > 0 else bus.inbox.get_nowait()
        except queue.Empty:
            return False
        got[key].add(_seq(payload))
        return True

    n = round(seconds / dt)
    misses = 0
    t0 = tick = time.monotonic()
    for k in range(n):
        if k % every == 0:
            bus.publish("plant/state/chain", k)
        elif own:
            bus.publish("plant/state/servo", k)
        if k % every == every - 1:
            bus.publish("plant/trace", k)
        due = (k // every - 1) * every

        def ready(k: int = k, due: int = due) -> bool:
            ok = not own or k in got["position/command"]
            if not bus.realtime and k % every == 0 and due >= 0:
                ok = ok and due in got["setpoint"] and due in got["operator/hand"]
            return ok

        deadline = time.monotonic() + LOCKSTEP_WAIT if not bus.realtime else tick + dt - 0.0002
        while not ready():
            left = deadline - time.monotonic()
            if left <= 0 or not take(left):
                break
        if bus.realtime:
            misses += not ready()
            while take(0.0):
                pass
            tick += dt
            wait = tick - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            elif wait < -dt:
                tick = time.monotonic()
        elif not ready():
            raise SystemExit(f"floor plant: cycle {k}: nothing came in {LOCKSTEP_WAIT} s")
        for s in got.values():
            s.discard(k - 4 * every)
    return PlantRun(time.monotonic() - t0, n, misses)


def node_main(argv: list[str]) -> None:
    """``python -m bench.floor node NAME DEPLOY SECONDS SERVO``: one node of the floor."""
    name, deploy_path, seconds, servo = argv[0], Path(argv[1]), float(argv[2]), argv[3]
    bus = _Bus(deploy_path, name)
    rates = load_deploy(deploy_path).deploy.rates
    if name == "plant":
        r = _plant(bus, seconds, servo, rates.chain_every, 1.0 / rates.plant)
        print(json.dumps(r.__dict__), flush=True)
    else:
        _serve(bus, seconds)
    bus.session.close()


def cpu_ticks(pid: int) -> int:
    """User + system CPU of process ``pid`` so far [clock ticks], from /proc (0: gone)."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0
    return int(f[11]) + int(f[12])


@dataclass
class FloorRun:
    """One floor run: the plant's figures and CPU [% of one core] per process (router too)."""

    mode: Mode
    servo: str
    seconds: float
    plant: PlantRun
    cpu: dict[str, float]

    @property
    def rtf(self) -> float:
        """Plant time over wall time."""
        return self.seconds / self.plant.wall

    @property
    def cpu_total(self) -> float:
        """Whole-system CPU, % of one core."""
        return sum(self.cpu.values())


Mode = Literal["realtime", "lockstep"]


def run(mode: Mode, servo: str, seconds: float, tmp: Path) -> FloorRun:
    """Run the floor graph once (``mode``: realtime | lockstep) and measure it."""
    tmp.mkdir(parents=True, exist_ok=True)
    dep = isolated_deploy(DEPLOY_DIR / "single-host.yaml", tmp, mode=mode, overrides={"servo": servo})
    names = ["recorder", "sensor", "supervisor", "impedance", "operator"] + (["position"] if servo == "process" else [])
    py = sys.executable
    router = subprocess.Popen([py, "-m", "services.runtime.process", "router", "--deploy", str(dep), "--host", "local"])
    procs: dict[str, subprocess.Popen[bytes]] = {}
    try:
        time.sleep(1.0)
        for n in [*names, "plant"]:
            to = subprocess.PIPE if n == "plant" else subprocess.DEVNULL
            procs[n] = subprocess.Popen([py, "-m", "bench.floor", "node", n, str(dep), str(seconds), servo], stdout=to)
        # CPU over the middle of a realtime run (after start-up, before the end)
        time.sleep(START + 1.5 + min(1.0, 0.1 * seconds))
        pids = {**{n: p.pid for n, p in procs.items()}, "router": router.pid}
        c0, t0 = {n: cpu_ticks(p) for n, p in pids.items()}, time.monotonic()
        time.sleep(0.6 * seconds if mode == "realtime" else 0.0)
        hz, dt = os.sysconf("SC_CLK_TCK"), time.monotonic() - t0
        cpu = {n: 100.0 * (cpu_ticks(p) - c0[n]) / hz / dt for n, p in pids.items()} if mode == "realtime" else {}
        try:  # lockstep as slow as real time, or a wait the plant gives up on: its result or an error
            out, _ = procs["plant"].communicate(timeout=START + 2 * seconds + 2 * LOCKSTEP_WAIT + 10)
        except subprocess.TimeoutExpired:
            raise SystemExit(f"floor plant ({mode}, servo: {servo}): no result after {2 * seconds:g} s") from None
        if not out:
            raise SystemExit(f"floor plant ({mode}, servo: {servo}): no result (see its stderr)")
        plant = PlantRun(**json.loads(out.decode().splitlines()[-1]))
    finally:
        for p in [*procs.values(), router]:
            p.kill()
        for p in [*procs.values(), router]:
            p.wait()
    return FloorRun(mode, servo, seconds, plant, cpu)


def measure(seconds: float, tmp: Path) -> list[FloorRun]:
    """Every floor figure: realtime and lockstep, each servo placement."""
    modes: tuple[Mode, ...] = ("realtime", "lockstep")
    return [run(mode, servo, seconds, tmp / f"{mode}-{servo}") for mode in modes for servo in ("in_plant", "process")]


def describe(r: FloorRun) -> str:
    """One line of figures."""
    if r.mode == "realtime":
        miss = 100.0 * r.plant.misses / r.plant.cycles
        by = ", ".join(f"{n} {v:.0f}" for n, v in sorted(r.cpu.items(), key=lambda i: -i[1]) if v >= 0.5)
        return (
            f"realtime, servo: {r.servo}: CPU {r.cpu_total / 2:.0f} % of two cores ({by} % of one), "
            f"deadline misses {r.plant.misses} ({miss:.2f} %)"
        )
    return f"lockstep, servo: {r.servo}: {r.seconds:g} s in {r.plant.wall:.2f} s, real-time factor {r.rtf:.2f}"


def main() -> None:
    """Measure and print."""
    if len(sys.argv) > 1 and sys.argv[1] == "node":
        node_main(sys.argv[2:])
        return
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="plant time per run [s]")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="leadthrough-floor-") as tmp:
        for r in measure(args.seconds, Path(tmp)):
            print(describe(r), flush=True)


if __name__ == "__main__":
    main()
