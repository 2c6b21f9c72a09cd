"""Loop timing and cost of the distributed system, all figures from one run on this machine.

(a) bare Zenoh ping-pong between two processes (400 B, peers via a local router);
(b) servo round trip plant -> position -> plant: this process plays the plant (at the
    deploy file's realtime plant priority), the real position service answers, cycle after
    cycle on a 1 kHz schedule as the plant runs (a chain tick every ``rates.chain_every``
    states, ten at the shipped 100 Hz chain, which the chain services get too);
(c) chain: at each chain tick the real sensor, supervisor and impedance services answer with
    its setpoint (plant -> sensor -> impedance -> here), while the servo loop goes on;
(d) lockstep real-time factor over 10 s of guiding, every service a separate process
    (``servo: process``), and with the position controller in the plant's process
    (``servo: in_plant``, the shipped default);
(e) realtime guiding (the singularity scenario), servo: in_plant, with SCHED_FIFO and (e')
    without, and (e'') servo: process with SCHED_FIFO: deadline
    misses, cycle-period jitter, whole-system CPU from /proc (every service and the router),
    message events per 1 ms of servo time by topic (every publish and every delivery, recorder
    included, counted by the services themselves), chain lag and stale setpoints;
(f) peak RSS per service (VmHWM) during (d);
(g) the servo hop through the router over plain TCP, mTLS, and mTLS + ACL (``bench/tls.py``);
(i) the floor (``bench/floor.py``): the same message graph on the same sessions with every
    service a bare forwarder (no decoding, no control law), realtime CPU and deadline misses
    and the lockstep real-time factor for both servo placements: what the bus alone costs;
(h) what a connected teach pendant costs: realtime guiding as in (e) without a pendant, and
    with ``leadthrough pendant`` and its page open in headless Chromium (at nice +19, as a
    browser on the teaching PC would not compete, and at normal niceness on this host),
    alternated, ``--page-rounds`` rounds (``bench/pendant.py`` has every variant).

Run: ``python -m bench.loop`` (writes the figures into docs/benchmarks.md; ``--no-readme`` to print only).
``--only e`` runs only (e)'s acceptance row (servo: in_plant, SCHED_FIFO), ``--rounds`` times, and
prints each run's whole-system CPU with its CPU by service and the median over the rounds
(nothing is written into docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import zenoh

from bench import floor as bench_floor
from bench import pendant as bench_pendant
from bench import tls as bench_tls
from bench._readme import percentiles_us, update_readme
from contracts import JointSetpoint, Keys, MotorCommand, PlantState
from leadthrough.experiments import analysis
from leadthrough.sandbox import isolated_deploy, start_up
from services.common.config import DEPLOY_DIR as DEPLOY
from services.common.deploy import load_deploy
from services.common.robot import load_robot
from services.recorder.mcap_file import read_messages
from services.runtime.liveliness import live_on
from services.runtime.process import set_priority
from services.runtime.session import session_config


def _router(deploy_path: Path) -> subprocess.Popen[bytes]:
    p = subprocess.Popen(
        [sys.executable, "-m", "services.runtime.process", "router", "--deploy", str(deploy_path), "--host", "local"]
    )
    time.sleep(1.0)
    return p


def _peer(deploy_path: Path, identity: str) -> zenoh.Session:
    return zenoh.open(session_config(load_deploy(deploy_path), "local", mode="peer", identity=identity))


def bare_ping_pong(deploy_path: Path, n: int) -> list[float]:
    """(a) round trips [s] of a 100 B message to a pong process."""
    keys = Keys(load_robot().name)
    pong = subprocess.Popen([sys.executable, "-m", "bench._echo", str(deploy_path), "peer"])
    rtts: list[float] = []
    with _peer(deploy_path, "plant") as s:
        q: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        sub = s.declare_subscriber(keys.command, lambda m: q.put(m.payload.to_bytes()))
        pub = s.declare_publisher(
            keys.plant_state_servo,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        time.sleep(1.5)
        for _ in range(n + 200):
            t = time.perf_counter()
            pub.put(b"x" * 400)
            q.get(timeout=5)
            rtts.append(time.perf_counter() - t)
        pub.put(b"stop")
        sub.undeclare()
        pub.undeclare()
    pong.wait(timeout=10)
    return rtts[200:]


def _state(seq: int, q: tuple[float, float]) -> bytes:
    return (
        PlantState(epoch=1, seq=seq, time=seq * 1e-3, q=list(q), qd=[0.0, 0.0], force_raw=(0.5, -0.3), source="fmu")
        .model_dump_json()
        .encode()
    )


def service_round_trips(deploy_path: Path, n: int) -> tuple[list[float], list[float]]:
    """(b) state -> command round trips with the real position service; (c) state -> setpoint
    through the real sensor, supervisor and impedance services [s]."""
    keys = Keys(load_robot().name)
    every = load_deploy(deploy_path).deploy.rates.chain_every  # plant cycles per chain tick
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
        # this process: the plant's identity, and the observer's to see the setpoints (the ACL)
        with _peer(deploy_path, "plant") as s, _peer(deploy_path, "observer") as obs:
            q: queue.SimpleQueue[tuple[str, bytes, float]] = queue.SimpleQueue()
            subs = [
                sess.declare_subscriber(
                    key, lambda m: q.put((str(m.key_expr), m.payload.to_bytes(), time.perf_counter()))
                )
                for sess, key in ((s, keys.command), (obs, keys.setpoint))
            ]
            pubs = [
                s.declare_publisher(
                    key,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    priority=zenoh.Priority.REAL_TIME,
                    express=True,
                )
                for key in (keys.plant_state_servo, keys.plant_state_chain)
            ]
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:  # wait for the services' liveliness tokens
                live = live_on(s, keys)
                if {"position", "sensor", "supervisor", "impedance"} <= live:
                    break
                time.sleep(0.2)
            time.sleep(1.0)  # let the subscriptions propagate
            # as the plant runs: consecutive cycles, every `every`-th a chain tick; each state is
            # answered by the position service (the round trip), a chain tick also by the chain,
            # whose setpoint arrives while the servo loop goes on
            sent_at: dict[int, float] = {}
            warm = 300 * every
            start = time.perf_counter()
            for seq in range(warm + every * n):
                payload = _state(seq, (0.0, 1.2))
                wait = start + seq * 1e-3 - time.perf_counter()  # on the plant's 1 kHz schedule
                if wait > 0:
                    time.sleep(wait)
                t0 = time.perf_counter()
                pubs[seq % every == 0].put(payload)
                if seq % every == 0:
                    sent_at[seq] = t0
                got_cmd = None
                deadline = t0 + 2.0
                while got_cmd is None:
                    try:
                        key, data, t = q.get(timeout=max(0.0, deadline - time.perf_counter()))
                    except queue.Empty:
                        if seq < warm:  # warm-up: a first message may be lost while routes settle
                            break
                        raise
                    msg_seq = json.loads(data)["seq"]
                    if key == keys.command:
                        if msg_seq == seq:
                            MotorCommand.model_validate_json(data)
                            got_cmd = t
                    elif msg_seq in sent_at:
                        JointSetpoint.model_validate_json(data)
                        if msg_seq >= warm:
                            chain.append(t - sent_at.pop(msg_seq))
                if seq >= warm and got_cmd is not None:
                    servo.append(got_cmd - t0)
            for sub in subs:
                sub.undeclare()
            for pub in pubs:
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


def _service_pids() -> dict[int, str]:
    out = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if "services.runtime.process " in cmd:
            out[int(pid)] = cmd
    return out


def system_run(
    deploy_path: Path, duration: float, tmp: Path, scenario: str | None = None
) -> tuple[dict[str, str], dict[str, int], dict[str, float], Path]:
    """Run the whole system; return the plant's summary lines, the peak RSS [kB] per service,
    the CPU [% of one core] per service over the middle of the run (from /proc), and the MCAP."""
    rec = tmp / "bench.mcap"
    args = ["--duration", str(duration), "--record", str(rec), "--state-dir", str(tmp)]
    if scenario:
        args += ["--scenario", scenario]
    up = start_up(deploy_path, *args)
    rss: dict[str, int] = {}
    cpu: dict[str, float] = {}
    t_cpu: tuple[float, dict[int, int]] | None = None
    t0 = time.monotonic()
    try:
        while up.proc.poll() is None:
            for name, pids in list(up.pids.items()):
                rss[name] = max(rss.get(name, 0), _rss_kb(pids[-1]))
            now = time.monotonic()
            if t_cpu is None and now - t0 > 5.0:  # after start-up: every process of this run
                mine = {p: c for p, c in _service_pids().items() if str(deploy_path) in c}
                t_cpu = (now, {p: bench_floor.cpu_ticks(p) for p in mine})
                names = {p: c.split("services.runtime.process ")[1].split()[0] for p, c in mine.items()}
            elif t_cpu is not None and not cpu and now - t_cpu[0] > max(3.0, 0.5 * duration - 5.0):
                hz = os.sysconf("SC_CLK_TCK")
                for p, c0 in t_cpu[1].items():
                    used = (bench_floor.cpu_ticks(p) - c0) / hz
                    cpu[names[p]] = cpu.get(names[p], 0.0) + 100.0 * used / (now - t_cpu[0])
            time.sleep(0.2)
    finally:
        up.kill_all()
    lines = {
        "done": next((ln for ln in up.lines if "plant] done" in ln), ""),
        "period": next((ln for ln in up.lines if "plant] cycle period" in ln), ""),
    }
    return lines, rss, cpu, rec


def message_events(mcap: Path) -> tuple[dict[str, float], float]:
    """Message events per 1 ms of servo time by topic (publishes and deliveries, as the
    services counted them in their LoopStats), and the servo time covered [s]."""
    pub: dict[str, dict[str, int]] = {}  # service -> topic -> cumulative publishes (last stats)
    first_pub: dict[str, dict[str, int]] = {}
    rx: dict[str, int] = {}
    t_first: dict[str, float] = {}
    t_last: dict[str, float] = {}
    for topic, m in read_messages(mcap):
        if "/stats/" not in topic:
            continue
        svc = m["service"]
        if svc not in first_pub:  # the first window is start-up: count from its end
            first_pub[svc] = dict(m["published"])
            t_first[svc] = m["time"]
            continue
        pub[svc] = dict(m["published"])
        t_last[svc] = m["time"]
        for pattern, i in m["inputs"].items():
            key = "plant/state/*" if pattern.startswith("plant/state") else pattern
            rx[key] = rx.get(key, 0) + int(i["received"])
    span = max((t_last[s] - t_first[s] for s in t_last), default=0.0)
    out: dict[str, float] = {}
    for svc, topics in pub.items():
        for t, n in topics.items():
            if t.startswith(("stats/", "events/")):
                continue
            key = "plant/state/*" if t.startswith("plant/state") else t
            out[key] = out.get(key, 0.0) + (n - first_pub[svc].get(t, 0))
    for key, n in rx.items():
        if key.startswith(("stats/", "events/")):
            continue
        out[key] = out.get(key, 0.0) + n
    return ({k: v / (span * 1000.0) for k, v in out.items()} if span > 0 else {}), span


def _field(line: str, name: str) -> str:
    return line.split(f"{name} ")[1].split(",")[0].split(";")[0].strip() if f"{name} " in line else "?"


def _same_router(deploy_path: Path, like: Path) -> Path:
    """A copy of ``deploy_path`` whose router endpoints and certificates are those of ``like``
    (one router, one CA for all)."""
    import yaml

    out = deploy_path.with_name(f"{deploy_path.stem}-bench.yaml")
    data = yaml.safe_load(deploy_path.read_text())
    other = load_deploy(like)
    data["hosts"]["local"]["router"] = {"listen": list(other.deploy.hosts["local"].router.listen), "connect": []}
    data["security"] = {**data.get("security", {}), "certs": str(other.certs_dir)}
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def _realtime(dep: Path, seconds: float, tmp: Path, label: str) -> dict[str, object]:
    lines, _, cpu, rec = system_run(dep, seconds, tmp, scenario="singularity")
    n_cycles = round(seconds * 1000)
    misses = int(_field(lines["done"], "deadline misses") or 0)
    run = analysis.load_recording(rec)
    chain = analysis.chain_figures(run)
    events, _ = message_events(rec)
    total_cpu = sum(cpu.values())
    print(
        f"({label}) realtime {seconds:.0f} s: misses {misses} ({100 * misses / n_cycles:.2f} %), "
        f"CPU {total_cpu:.0f} % of one core = {total_cpu / 2:.0f} % of two, "
        f"events {sum(events.values()):.2f} per ms, chain lag {chain['chain_lag_ms']} ms, "
        f"stale {100 * float(chain['stale_setpoint_fraction']):.2f} %; {lines['period'].split('] ')[-1]}"
    )
    return {
        "misses": misses,
        "cycles": n_cycles,
        "cpu": cpu,
        "events": events,
        "chain": chain,
        "period": lines["period"],
    }


def realtime_cpu(seconds: float, rounds: int, tmp: Path) -> list[dict[str, float]]:
    """(e)'s acceptance row alone (realtime guiding, singularity scenario, servo: in_plant,
    SCHED_FIFO), ``rounds`` runs of ``seconds``: each run's line as in :func:`_realtime`, its CPU
    by service [% of one core], and the medians over the runs. Returns the CPU of each run."""
    runs: list[dict[str, float]] = []
    for i in range(rounds):
        (tmp / f"rt-{i}").mkdir()
        rt = isolated_deploy(DEPLOY / "single-host.yaml", tmp / f"rt-{i}", mode="realtime")
        r = _realtime(rt, seconds, tmp / f"rt-{i}", "e")
        cpu: dict[str, float] = r["cpu"]  # type: ignore[assignment]
        runs.append(cpu)
        print("(e) CPU by service (% of one core): " + _by_service(cpu), flush=True)
    totals = [sum(c.values()) for c in runs]
    names = sorted({n for c in runs for n in c})
    median = {n: statistics.median(c.get(n, 0.0) for c in runs) for n in names}
    print(
        f"(e) median of {rounds}: CPU {statistics.median(totals) / 2:.1f} % of two cores "
        f"(runs {', '.join(f'{t / 2:.1f}' for t in totals)}); by service: {_by_service(median)}; "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    return runs


def _by_service(cpu: dict[str, float]) -> str:
    """``name value`` pairs [% of one core], the largest first."""
    return ", ".join(f"{n} {v:.1f}" for n, v in sorted(cpu.items(), key=lambda x: -x[1]))


#: (h): the variants of ``bench/pendant.py`` that answer "what does a connected page cost"
PAGE_VARIANTS = ("without", "pendant + page, browser at nice +19", "pendant + page")


def page_cost(seconds: float, rounds: int, tmp: Path) -> str:
    """(h): realtime guiding without and with a connected pendant page, alternated; the
    docs/benchmarks.md paragraph (per run, and the median of each variant)."""
    if rounds <= 0:
        return "(h) left out (`--page-rounds 0`)."
    if not Path(bench_pendant.CHROMIUM).is_file():
        print(f"(h) left out: no {bench_pendant.CHROMIUM}")
        return f"(h) left out: no {bench_pendant.CHROMIUM} on this machine (`apt-get install chromium`)."
    runs: dict[str, list[dict[str, Any]]] = {v: [] for v in PAGE_VARIANTS}
    for i in range(rounds):
        for k, variant in enumerate(PAGE_VARIANTS):
            r = bench_pendant.one_run(seconds, tmp / f"{i}-{k}", variant)
            runs[variant].append(r)
            m, n = int(r["misses"]), int(r["cycles"])
            print(
                f"(h) {variant}: misses {100 * m / n:.2f} %, chain lag {r['chain_lag_ms']} ms, "
                f"stale {100 * float(r['stale']):.2f} %, page {float(r.get('fps', 0.0)):.0f} fps",
                flush=True,
            )

    rows = ""
    for variant, rs in runs.items():
        miss = [100 * int(r["misses"]) / int(r["cycles"]) for r in rs]
        lag = [r["chain_lag_ms"] for r in rs]
        stale = [100 * float(r["stale"]) for r in rs]
        fps = [float(r["fps"]) for r in rs if "fps" in r]
        rows += (
            f"| {variant} | {', '.join(f'{x:.2f}' for x in miss)} (median {statistics.median(miss):.2f}) | "
            f"{', '.join(str(x) for x in lag)} | {', '.join(f'{x:.2f}' for x in stale)} | "
            f"{', '.join(f'{x:.0f}' for x in fps)} |\n"
        )
    return (
        f"(h) what a connected teach pendant costs: realtime guiding as in (e), {seconds:.0f} s per run, "
        f"{rounds} rounds alternated (the page in headless Chromium on this host):\n\n"
        "| run | deadline misses [%] per run | chain lag p50, p99 [ms] | stale setpoints [%] | page [fps] |\n"
        "| --- | --- | --- | --- | --- |\n" + rows
    )


def main() -> None:
    """Measure and report."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("-n", type=int, default=3000, help="round trips per latency figure")
    ap.add_argument("--guide-seconds", type=float, default=10.0)
    ap.add_argument("--realtime-seconds", type=float, default=15.0)
    ap.add_argument("--tls-n", type=int, default=2000, help="round trips per block in (g)")
    ap.add_argument("--page-rounds", type=int, default=3, help="rounds of (h); 0: leave (h) out")
    ap.add_argument("--floor-seconds", type=float, default=10.0, help="plant time per run of (i) [s]")
    ap.add_argument("--no-readme", action="store_true")
    ap.add_argument("--only", choices=["e"], help="e: only (e)'s SCHED_FIFO row, --rounds times (prints only)")
    ap.add_argument("--rounds", type=int, default=1, help="runs of --only e (the median is printed)")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="leadthrough-bench-"))
    if args.only == "e":
        realtime_cpu(args.realtime_seconds, max(args.rounds, 1), tmp)
        return
    dep = isolated_deploy(DEPLOY / "single-host.yaml", tmp)
    (tmp / "rt").mkdir()
    rt = isolated_deploy(DEPLOY / "single-host.yaml", tmp / "rt", mode="realtime")
    (tmp / "rt-normal").mkdir()
    rt_normal = isolated_deploy(
        DEPLOY / "single-host.yaml", tmp / "rt-normal", mode="realtime", overrides={"priority": {}}
    )
    # the same with the position controller as a process of its own (servo: process)
    own = {"servo": "process"}
    (tmp / "own").mkdir()
    dep_own = isolated_deploy(DEPLOY / "single-host.yaml", tmp / "own", overrides=own)
    (tmp / "rt-own").mkdir()
    rt_own = isolated_deploy(DEPLOY / "single-host.yaml", tmp / "rt-own", mode="realtime", overrides=own)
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
    print(f"(c) chain tick -> setpoint p50 {c50:7.0f} us  p99 {c99:7.0f} us")
    lines, rss, _, _ = system_run(dep_own, args.guide_seconds, tmp / "own")
    wall = float(_field(lines["done"], "wall").rstrip(" s") or "nan")
    rtf = args.guide_seconds / wall
    print(f"(d) lockstep {args.guide_seconds:.0f} s, servo: process: wall {wall:.2f} s, real-time factor {rtf:.2f}")
    lines_in, _, _, _ = system_run(dep, args.guide_seconds, tmp)
    wall_in = float(_field(lines_in["done"], "wall").rstrip(" s") or "nan")
    rtf_in = args.guide_seconds / wall_in
    print(
        f"(d) lockstep {args.guide_seconds:.0f} s, servo: in_plant: wall {wall_in:.2f} s, real-time factor {rtf_in:.2f}"
    )
    e = _realtime(rt, args.realtime_seconds, tmp / "rt", "e")
    e2 = _realtime(rt_normal, args.realtime_seconds, tmp / "rt-normal", "e'")
    e3 = _realtime(rt_own, args.realtime_seconds, tmp / "rt-own", "e''")
    for name, kb in sorted(rss.items()):
        print(f"(f) peak RSS {name:11s} {kb / 1024:6.1f} MB")
    tls = {k: percentiles_us(v) for k, v in bench_tls.measure(args.tls_n, 3).items()}
    g_ratio = tls["mtls+acl"][0] / tls["tcp"][0]
    g_line = f"tcp p50 {tls['tcp'][0]:.0f} us, mTLS + ACL {tls['mtls+acl'][0]:.0f} us: {g_ratio:.2f} x"
    print(f"(g) servo hop via router: {g_line}")
    floor = {(r.mode, r.servo): r for r in bench_floor.measure(args.floor_seconds, tmp / "floor")}
    for r in floor.values():
        print(f"(i) floor: {bench_floor.describe(r)}")
    h_body = page_cost(args.realtime_seconds, args.page_rounds, tmp / "page")
    ev: dict[str, float] = e["events"]  # type: ignore[assignment]
    cpu: dict[str, float] = e["cpu"]  # type: ignore[assignment]
    cpu2: dict[str, float] = e2["cpu"]  # type: ignore[assignment]
    cpu3: dict[str, float] = e3["cpu"]  # type: ignore[assignment]
    ev3: dict[str, float] = e3["events"]  # type: ignore[assignment]

    def _rt_row(label: str, r: dict[str, object], target: str) -> str:
        c: dict[str, float] = r["cpu"]  # type: ignore[assignment]
        ch: dict[str, object] = r["chain"]  # type: ignore[assignment]
        m, n = int(r["misses"]), int(r["cycles"])  # type: ignore[call-overload]
        return (
            f"| {label} | {m} ({100 * m / n:.2f} %), target {target} | {sum(c.values()) / 2:.0f} % | "
            f"{ch['chain_lag_ms']} | {100 * float(ch['stale_setpoint_fraction']):.2f} % | "  # type: ignore[arg-type]
            f"{str(r['period']).split('] ')[-1]} |\n"
        )

    body = (
        "| figure | p50 | p99 | target |\n| --- | ---: | ---: | --- |\n"
        f"| (a) bare Zenoh ping-pong, 2 processes, 400 B | {a50:.0f} µs | {a99:.0f} µs | |\n"
        f"| (b) servo round trip plant → position → plant | {b50:.0f} µs | {b99:.0f} µs | p50 ≤ 1.5 × (a): "
        f"{b50 / a50:.2f} × |\n"
        f"| (c) chain tick → sensor, supervisor → impedance → setpoint | {c50:.0f} µs | {c99:.0f} µs | |\n"
        f"\n(d) lockstep, {args.guide_seconds:.0f} s of guiding: every service its own process (servo: process) "
        f"wall {wall:.2f} s, **real-time factor {rtf:.2f}** (target ≥ 2); the position controller in the plant's "
        f"process (servo: in_plant, the shipped default) wall {wall_in:.2f} s, **real-time factor {rtf_in:.2f}**.\n\n"
        f"(e) realtime guiding, singularity scenario, {args.realtime_seconds:.0f} s:\n\n"
        "| run | deadline misses | CPU (of 2 cores, /proc) | chain lag p50, p99 [ms] | stale setpoints "
        "| cycle period |\n"
        "| --- | --- | ---: | --- | ---: | --- |\n"
        + _rt_row("servo: in_plant, SCHED_FIFO", e, "≤ 0.1 %")
        + _rt_row("servo: in_plant, normal priority", e2, "≤ 0.5 %")
        + _rt_row("servo: process, SCHED_FIFO", e3, "≤ 0.1 %")
        + "\nCPU by service, servo: in_plant, SCHED_FIFO (% of one core; target for the whole system ≤ 50 % of two): "
        + ", ".join(f"{n} {v:.0f}" for n, v in sorted(cpu.items(), key=lambda x: -x[1]))
        + f"; normal priority: {sum(cpu2.values()) / 2:.0f} % of two; servo: process: "
        + ", ".join(f"{n} {v:.0f}" for n, v in sorted(cpu3.items(), key=lambda x: -x[1]))
        + ".\n\n"
        + f"Message events per 1 ms of servo time, servo: in_plant (target ≤ 10, aim 8): **{sum(ev.values()):.2f}**: "
        + ", ".join(f"`{k}` {v:.2f}" for k, v in sorted(ev.items(), key=lambda x: -x[1]) if v > 0)
        + f"; servo: process: **{sum(ev3.values()):.2f}**"
        + ".\n\n"
        + _floor_text(floor, sum(cpu.values()) / 2, rtf, rtf_in, e3)
        + "\n\n(g) what mTLS and the ACL cost the servo hop (through the router, `bench/tls.py`, 3 alternating "
        + f"blocks of {args.tls_n}): plain TCP p50 {tls['tcp'][0]:.0f} µs, p99 {tls['tcp'][1]:.0f} µs; mTLS "
        + f"{tls['mtls'][0]:.0f} µs; mTLS + ACL {tls['mtls+acl'][0]:.0f} µs, p99 {tls['mtls+acl'][1]:.0f} µs: "
        + f"**{g_ratio:.2f} ×** (target ≤ 1.2 ×)"
        + ".\n\n(f) peak RSS per service: "
        + ", ".join(f"{n} {kb / 1024:.0f} MB" for n, kb in sorted(rss.items()))
        + ".\n\n"
        + h_body
        + f"\n\nLoad average before the run {load0:.1f}, after {os.getloadavg()[0]:.1f} (2 cores)."
    )
    if not args.no_readme:
        update_readme("loop", body)


def _floor_text(
    floor: dict[tuple[bench_floor.Mode, str], bench_floor.FloorRun],
    cpu_two: float,
    rtf: float,
    rtf_in: float,
    e3: dict[str, object],
) -> str:
    """(i): the floor's figures beside the system's, target by target."""
    ri, rp = floor["realtime", "in_plant"], floor["realtime", "process"]
    li, lp = floor["lockstep", "in_plant"], floor["lockstep", "process"]
    m3, n3 = int(e3["misses"]), int(e3["cycles"])  # type: ignore[call-overload]
    return (
        f"(i) the floor (`bench/floor.py`, {ri.seconds:g} s per run): the same graph on the same sessions (mTLS, ACL, "
        "router, the deploy file's priorities) with every service a bare forwarder, beside the system above. "
        f"Realtime, servo: in_plant: CPU **{ri.cpu_total / 2:.0f} %** of two cores (the system {cpu_two:.0f} %, "
        f"target ≤ 50 %); servo: process: deadline misses **{100 * rp.plant.misses / rp.plant.cycles:.2f} %** "
        f"(the system {100 * m3 / n3:.2f} %, target ≤ 0.1 %). Lockstep real-time factor, servo: process "
        f"**{lp.rtf:.2f}** (the system {rtf:.2f}, target ≥ 2); servo: in_plant **{li.rtf:.2f}** (the system "
        f"{rtf_in:.2f})."
    )


if __name__ == "__main__":
    main()
