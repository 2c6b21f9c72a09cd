"""What a connected teach pendant costs the control loop: realtime guiding with and without it, one run.

Realtime runs of the singularity scenario (the servo path under SCHED_FIFO, as in
``bench.loop`` (e)), every variant in turn, ``--rounds`` times: without a pendant; with
``leadthrough pendant`` on the bus but no page; with its page open in headless Chromium
(Debian's, through Playwright) on the same machine; and the same with the browser at nice +19
(as a browser on the teaching PC would not compete at all). Per run: deadline misses, the
chain's lag (age of the measurement behind the reference, p50/p99) and stale setpoints over
the guiding cycles (from the recording), the pendant's own CPU (its LoopStats), the machine's
busy CPU (/proc/stat, both cores, everything on the machine), the page's redraw rate.

Run: ``python -m bench.pendant`` (writes its figures into docs/benchmarks.md; ``--no-readme`` to print only).
"""

from __future__ import annotations

import argparse
import itertools
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from bench._readme import update_readme
from leadthrough.experiments import analysis
from leadthrough.sandbox import ROOT, free_port, isolated_deploy, start_up, wait_for_line
from services.common.config import DEPLOY_DIR as DEPLOY
from services.recorder.mcap_file import read_messages

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _busy() -> tuple[int, int]:
    """(busy, total) jiffies of the whole machine since boot."""
    f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = f[3] + f[4]
    return sum(f) - idle, sum(f)


def _page(url: str, stop: threading.Event, out: dict[str, float], nice: int) -> None:
    """Keep the pendant's page open in headless Chromium until ``stop``; record its frame rate.
    ``nice``: added to this thread's niceness first, so the browser it starts inherits it."""
    from playwright.sync_api import sync_playwright

    if nice:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), os.getpriority(os.PRIO_PROCESS, 0) + nice)
    with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        ctx = p.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, args=FLAGS, headless=True, viewport={"width": 1440, "height": 780}
        )
        page = ctx.new_page()
        page.goto(url)
        page.wait_for_function("() => window.pendant.state && window.pendant.state.t", timeout=60_000)
        # count over the half seconds in which states came (not the start-up or the stop, when the
        # page is idle and draws nothing)
        samples = [(time.monotonic(), *page.evaluate("() => [window.pendant.draws, window.pendant.updates]"))]
        while not stop.is_set():
            time.sleep(0.5)
            samples.append((time.monotonic(), *page.evaluate("() => [window.pendant.draws, window.pendant.updates]")))
        live = [(b[0] - a[0], b[1] - a[1], b[2] - a[2]) for a, b in itertools.pairwise(samples) if b[2] > a[2]]
        dt = sum(x[0] for x in live) or float("nan")
        out["fps"] = sum(x[1] for x in live) / dt
        out["states_per_s"] = sum(x[2] for x in live) / dt
        ctx.close()


#: The variants: (label, pendant on the bus, its page open in Chromium, niceness added to the browser).
VARIANTS: dict[str, tuple[bool, bool, int]] = {
    "without": (False, False, 0),
    "pendant, no page": (True, False, 0),
    "pendant + page": (True, True, 0),
    "pendant + page, browser at nice +19": (True, True, 19),
}


def one_run(seconds: float, tmp: Path, variant: str) -> dict[str, Any]:
    """One realtime run of the singularity scenario in ``variant`` (see :data:`VARIANTS`)."""
    with_pendant, with_page, nice = VARIANTS[variant]
    tmp.mkdir(parents=True, exist_ok=True)
    dep = isolated_deploy(DEPLOY / "single-host.yaml", tmp, mode="realtime")
    rec = tmp / "run.mcap"
    # the plant waits for every service's token before cycle 0; the page connects meanwhile
    up = start_up(
        dep, "--duration", str(seconds), "--record", str(rec), "--scenario", "singularity", "--state-dir", str(tmp)
    )
    pendant: subprocess.Popen[str] | None = None
    stop = threading.Event()
    page_out: dict[str, float] = {}
    page_thread: threading.Thread | None = None
    try:
        if not up.wait_for("started local/plant", 30):
            raise RuntimeError(up.text)
        if with_pendant:
            port = free_port()
            exe = Path(sys.executable).with_name("leadthrough")
            pendant = subprocess.Popen(
                [str(exe), "pendant", str(dep), "--port", str(port), "--work", str(tmp / "pendant")],
                cwd=ROOT,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
            lines: list[str] = []
            proc = pendant
            threading.Thread(target=lambda: lines.extend(proc.stderr or []), daemon=True).start()
            if not wait_for_line(lines, pendant, "[pendant] http://", 30):
                raise RuntimeError("\n".join(lines))
            if with_page:
                url = f"http://127.0.0.1:{port}/"
                page_thread = threading.Thread(target=_page, args=(url, stop, page_out, nice))
                page_thread.start()
        b0 = _busy()
        code = up.wait(timeout=seconds * 4 + 60)
        b1 = _busy()
    finally:
        stop.set()
        if page_thread is not None:
            page_thread.join(timeout=30)
        if pendant is not None and pendant.poll() is None:
            pendant.send_signal(signal.SIGTERM)
            try:
                pendant.wait(timeout=30)
            except subprocess.TimeoutExpired:
                pendant.kill()
        up.kill_all()
    done = next((ln for ln in up.lines if "plant] done" in ln), "")
    misses = int(done.split("deadline misses ")[1].split(",")[0]) if "deadline misses " in done else -1
    run = analysis.load_recording(rec)
    chain = analysis.chain_figures(run)
    pendant_cpu = [m["cpu_percent"] for t, m in read_messages(rec) if t.endswith("/stats/pendant")][1:]
    return {
        "variant": variant,
        "exit": code,
        "misses": misses,
        "cycles": round(seconds * 1000),
        "chain_lag_ms": chain["chain_lag_ms"],
        "stale": float(chain["stale_setpoint_fraction"]),
        "machine_busy": 100.0 * (b1[0] - b0[0]) / max(b1[1] - b0[1], 1),
        "pendant_cpu": sum(pendant_cpu) / len(pendant_cpu) if pendant_cpu else None,
        **page_out,
    }


def _row(r: dict[str, Any]) -> str:
    pc = "" if r["pendant_cpu"] is None else f"{r['pendant_cpu']:.0f} %"
    fps = f"{r['fps']:.0f} fps, {r['states_per_s']:.0f} states/s" if "fps" in r else ""
    if "fps" in r and r["fps"] != r["fps"]:  # NaN: no state came in any half second sampled
        fps = "no new state while sampled"
    m, n = r["misses"], r["cycles"]
    return (
        f"| {r['variant']} | {m} ({100 * m / n:.2f} %) | {r['chain_lag_ms']} | "
        f"{100 * r['stale']:.2f} % | {r['machine_busy']:.0f} % | {pc} | {fps} |\n"
    )


def main() -> None:
    """Measure and report."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=15.0, help="plant time of each run [s]")
    ap.add_argument("--rounds", type=int, default=1, help="rounds of every variant, alternated")
    ap.add_argument("--no-readme", action="store_true")
    args = ap.parse_args()
    if not Path(CHROMIUM).is_file():
        sys.exit(f"bench.pendant: no {CHROMIUM} (apt-get install chromium)")
    load0 = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="leadthrough-bench-pendant-"))
    rows = []
    for i in range(args.rounds):
        for k, variant in enumerate(VARIANTS):
            r = one_run(args.seconds, tmp / f"{i}-{k}", variant)
            print(r, flush=True)
            rows.append(r)
    body = (
        f"Realtime guiding, singularity scenario, {args.seconds:.0f} s per run, SCHED_FIFO servo path, "
        f"{args.rounds} rounds alternated (`python -m bench.pendant`):\n\n"
        "| pendant | deadline misses | chain lag p50, p99 [ms] | stale setpoints | machine busy (2 cores) "
        "| pendant CPU (of one core) | page |\n| --- | --- | --- | ---: | ---: | ---: | --- |\n"
        + "".join(_row(r) for r in rows)
        + f"\nLoad average before {load0:.1f}, after {os.getloadavg()[0]:.1f} (2 cores)."
    )
    print(body)
    if not args.no_readme:
        update_readme("pendant", body)


if __name__ == "__main__":
    main()
