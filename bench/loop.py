"""Loop timing of the distributed system, all figures from one run on this machine.

(a) bare Zenoh ping-pong between two processes (100 B, peers via a local router);
(b) servo round trip plant -> position -> plant: this process plays the plant (at the
    deploy file's realtime plant priority), the real position service answers;
(c) full cycle: this process publishes state k, the real sensor, supervisor and impedance
    services answer with setpoint k (plant -> sensor -> impedance -> here), then the servo hop;
(d) lockstep real-time factor over 10 s of guiding, every service a separate process;
(e) deadline misses and cycle-period jitter at 1 kHz real time over 30 s;
(f) peak RSS per service (VmHWM) during (d).

Run: ``python -m bench.loop`` (writes the figures into README.md; ``--no-readme`` to print only).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

from bench._readme import percentiles_us, update_readme
from contracts import JointSetpoint, Keys, MotorCommand, PlantState
from leadthrough.sandbox import isolated_deploy, start_up
from services.common.config import DEPLOY_DIR as DEPLOY
from services.common.deploy import load_deploy
from services.common.robot import load_robot
from services.runtime.node import session_config
from services.runtime.process import set_priority

PONG = """
import sys, json, zenoh, queue
c = zenoh.Config()
c.insert_json5("mode", '"peer"'); c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
c.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
with zenoh.open(c) as s:
    q = queue.SimpleQueue()
    sub = s.declare_subscriber("bench/ping", lambda m: q.put(m.payload.to_bytes()))
    pub = s.declare_publisher("bench/pong", congestion_control=zenoh.CongestionControl.BLOCK,
                              priority=zenoh.Priority.REAL_TIME, express=True)
    while True:
        m = q.get()
        pub.put(m)
        if m == b"stop":
            break
    sub.undeclare(); pub.undeclare()
"""


def _router(deploy_path: Path) -> subprocess.Popen[bytes]:
    p = subprocess.Popen(
        [sys.executable, "-m", "services.runtime.process", "router", "--deploy", str(deploy_path), "--host", "local"]
    )
    time.sleep(1.0)
    return p


def _peer(deploy_path: Path) -> zenoh.Session:
    return zenoh.open(session_config(load_deploy(deploy_path), "local", mode="peer"))


def bare_ping_pong(deploy_path: Path, n: int) -> list[float]:
    """(a) round trips [s] of a 100 B message to a pong process."""
    ep = load_deploy(deploy_path).deploy.hosts["local"].router.listen[0]
    pong = subprocess.Popen([sys.executable, "-c", PONG, ep])
    rtts: list[float] = []
    with _peer(deploy_path) as s:
        q: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        sub = s.declare_subscriber("bench/pong", lambda m: q.put(m.payload.to_bytes()))
        pub = s.declare_publisher(
            "bench/ping",
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        time.sleep(1.5)
        for _ in range(n + 200):
            t = time.perf_counter()
            pub.put(b"x" * 100)
            q.get(timeout=5)
            rtts.append(time.perf_counter() - t)
        pub.put(b"stop")
        sub.undeclare()
        pub.undeclare()
    pong.wait(timeout=10)
    return rtts[200:]


def _state(seq: int, q: tuple[float, float]) -> bytes:
    return (
        PlantState(seq=seq, time=seq * 1e-3, q=list(q), qd=[0.0, 0.0], force_raw=(0.5, -0.3), source="fmu")
        .model_dump_json()
        .encode()
    )


def service_round_trips(deploy_path: Path, n: int) -> tuple[list[float], list[float]]:
    """(b) state -> command round trips with the real position service; (c) state -> setpoint
    through the real sensor, supervisor and impedance services [s]."""
    keys = Keys(load_robot().name)
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "services.runtime.process",
                name,
                "--deploy",
                str(deploy_path),
                "--host",
                "local",
                "--state-dir",
                tempfile.mkdtemp(),
            ]
        )
        for name in ("position", "sensor", "supervisor", "impedance")
    ]
    servo: list[float] = []
    chain: list[float] = []
    # this process plays the plant: give it the plant's real-time priority, as the deploy file does
    set_priority("bench", load_deploy(deploy_path).deploy.priority_of("plant"))
    try:
        with _peer(deploy_path) as s:
            q: queue.SimpleQueue[tuple[str, bytes, float]] = queue.SimpleQueue()
            subs = [
                s.declare_subscriber(key, lambda m: q.put((str(m.key_expr), m.payload.to_bytes(), time.perf_counter())))
                for key in (keys.command, keys.setpoint)
            ]
            pub = s.declare_publisher(
                keys.plant_state,
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:  # wait for the services' liveliness tokens
                live = {
                    str(r.ok.key_expr).rsplit("/", 1)[-1]
                    for r in s.liveliness().get(keys.all_alive, timeout=1.0)
                    if r.ok
                }
                if {"position", "sensor", "supervisor", "impedance"} <= live:
                    break
                time.sleep(0.2)
            time.sleep(1.0)  # let the subscriptions propagate
            for seq in range(n + 300):
                payload = _state(seq, (0.0, 1.2))
                t0 = time.perf_counter()
                pub.put(payload)
                got_cmd = got_sp = None
                deadline = t0 + 2.0
                while got_cmd is None or got_sp is None:
                    try:
                        key, data, t = q.get(timeout=max(0.0, deadline - time.perf_counter()))
                    except queue.Empty:
                        if seq < 300:  # warm-up: a first message may be lost while routes settle
                            break
                        raise
                    msg_seq = json.loads(data)["seq"]
                    if msg_seq != seq:
                        continue
                    if key == keys.command:
                        MotorCommand.model_validate_json(data)
                        got_cmd = t
                    else:
                        JointSetpoint.model_validate_json(data)
                        got_sp = t
                if seq >= 300 and got_cmd is not None and got_sp is not None:
                    servo.append(got_cmd - t0)
                    chain.append(got_sp - t0)
            for sub in subs:
                sub.undeclare()
            pub.undeclare()
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=10)
    return servo, chain


def _rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def system_run(deploy_path: Path, duration: float, tmp: Path) -> tuple[dict[str, str], dict[str, int]]:
    """Run the whole system; return the plant's summary lines and the peak RSS [kB] per service."""
    up = start_up(
        deploy_path, "--duration", str(duration), "--record", str(tmp / "bench.mcap"), "--state-dir", str(tmp)
    )
    rss: dict[str, int] = {}
    try:
        while up.proc.poll() is None:
            for name, pids in list(up.pids.items()):
                rss[name] = max(rss.get(name, 0), _rss_kb(pids[-1]))
            time.sleep(0.2)
    finally:
        up.kill_all()
    lines = {
        "done": next((ln for ln in up.lines if "plant] done" in ln), ""),
        "period": next((ln for ln in up.lines if "plant] cycle period" in ln), ""),
    }
    return lines, rss


def _field(line: str, name: str) -> str:
    return line.split(f"{name} ")[1].split(",")[0].split(";")[0].strip() if f"{name} " in line else "?"


def _same_router(deploy_path: Path, like: Path) -> Path:
    """A copy of ``deploy_path`` whose router endpoints are those of ``like`` (one router for all)."""
    out = deploy_path.with_name(f"{deploy_path.stem}-bench.yaml")
    text = deploy_path.read_text()
    ep_new = load_deploy(like).deploy.hosts["local"].router.listen[0].split("/")[-1]
    ep_old = load_deploy(deploy_path).deploy.hosts["local"].router.listen[0].split("/")[-1]
    out.write_text(text.replace(ep_old, ep_new))
    return out


def main() -> None:
    """Measure and report."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("-n", type=int, default=3000, help="round trips per latency figure")
    ap.add_argument("--guide-seconds", type=float, default=10.0)
    ap.add_argument("--realtime-seconds", type=float, default=30.0)
    ap.add_argument("--no-readme", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="leadthrough-bench-"))
    dep = isolated_deploy(DEPLOY / "single-host.yaml", tmp)
    (tmp / "rt").mkdir()
    rt = isolated_deploy(DEPLOY / "single-host.yaml", tmp / "rt", mode="realtime")
    router = _router(dep)
    try:
        a = bare_ping_pong(dep, args.n)
        # the services as they run in realtime (the servo path under SCHED_FIFO), same router
        b, c = service_round_trips(_same_router(rt, dep), args.n)
    finally:
        router.terminate()
        router.wait(timeout=10)
    a50, a99 = percentiles_us(a)
    b50, b99 = percentiles_us(b)
    c50, c99 = percentiles_us(c)
    print(f"(a) bare ping-pong        p50 {a50:7.0f} us  p99 {a99:7.0f} us")
    print(f"(b) servo round trip      p50 {b50:7.0f} us  p99 {b99:7.0f} us  ({b50 / a50:.2f} x (a))")
    print(f"(c) state -> setpoint     p50 {c50:7.0f} us  p99 {c99:7.0f} us")
    lines, rss = system_run(dep, args.guide_seconds, tmp)
    wall = float(_field(lines["done"], "wall").rstrip(" s") or "nan")
    rtf = args.guide_seconds / wall
    print(f"(d) lockstep {args.guide_seconds:.0f} s: wall {wall:.2f} s, real-time factor {rtf:.2f}")
    rt_lines, _ = system_run(rt, args.realtime_seconds, tmp / "rt")
    n_cycles = round(args.realtime_seconds * 1000)
    misses = int(_field(rt_lines["done"], "deadline misses") or 0)
    overruns = _field(rt_lines["done"], "overruns")
    per = rt_lines["period"]
    print(
        f"(e) realtime {args.realtime_seconds:.0f} s: misses {misses} ({100 * misses / n_cycles:.1f} %), "
        f"overruns {overruns}; {per.split('] ')[-1]}"
    )
    for name, kb in sorted(rss.items()):
        print(f"(f) peak RSS {name:11s} {kb / 1024:6.1f} MB")
    body = (
        "| figure | p50 | p99 | target |\n| --- | ---: | ---: | --- |\n"
        f"| (a) bare Zenoh ping-pong, 2 processes | {a50:.0f} µs | {a99:.0f} µs | |\n"
        f"| (b) servo round trip plant → position → plant | {b50:.0f} µs | {b99:.0f} µs | p50 ≤ 1.5 × (a): "
        f"{b50 / a50:.2f} × |\n"
        f"| (c) state k → sensor → impedance → setpoint k | {c50:.0f} µs | {c99:.0f} µs | |\n"
        f"\n(d) lockstep, {args.guide_seconds:.0f} s of guiding, 8 processes: wall {wall:.2f} s, "
        f"**real-time factor {rtf:.2f}** (target ≥ 1.0).\n\n"
        f"(e) realtime 1 kHz, {args.realtime_seconds:.0f} s: **{misses} deadline misses "
        f"({100 * misses / n_cycles:.1f} %)** (target ≤ 1 %), {overruns} overruns; {per.split('] ')[-1]}.\n\n"
        "(f) peak RSS per service (target ≤ 120 MB): "
        + ", ".join(f"{n} {kb / 1024:.0f} MB" for n, kb in sorted(rss.items()))
        + f".\n\nLoad average during the run: {os.getloadavg()[0]:.1f} (2 cores)."
    )
    if not args.no_readme:
        update_readme("loop", body)


if __name__ == "__main__":
    main()
