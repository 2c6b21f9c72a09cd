"""What guiding feels like when the machine loses CPU: realtime guiding beside a CPU thief.

A hypervisor's steal or a greedy neighbour takes the CPU in bursts, whatever priority the
services run at. The thief here does the same: one process per core, pinned to it, at a
SCHED_FIFO priority above every service's, spinning for ``duty x period`` of each ``period``
(20 ms) and sleeping the rest, for as long as a run lasts and never longer than its time limit
(each thief ends itself; the bench kills what is left). Without root (no SCHED_FIFO) it runs at
normal priority and says so: a weaker thief.

Each row runs the singularity experiment in realtime (``leadthrough experiment singularity
--mode realtime --isolate``, the real distributed system with the FMU) at one duty, rounds
alternated so drift of the machine hits every duty alike, and reports what the operator feels:

* **brakes**: the link watchdog's brakes (the arm braked under the hand; guiding needs release
  and a fresh press), per minute;
* **holds**: its holds (the arm held at the measured pose on late setpoints; guiding resumes by
  itself), per minute, and the time held (both from the recording:
  :func:`leadthrough.experiments.analysis.link_watchdog`);
* the stale fraction of guiding cycles, the chain lag, the plant's overruns (cycles finished
  past their deadline, from its closing Event);
* the tool speed: its largest value while guiding against the reduced-speed limit
  (``impedance.reduced_speed``; a jump shows as a speed far above it);
* the paper's figures: 4 damping events, κ not below the lower band.

Run: ``python -m bench.steal`` (writes the table into docs/benchmarks.md; ``--no-readme`` to
print only; ``--duties 0,40`` and ``--rounds N`` to choose).
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from bench._readme import update_readme
from leadthrough.experiments.analysis import link_watchdog, load_recording
from leadthrough.experiments.harness import run_experiment
from leadthrough.gains import load_gains
from leadthrough.sandbox import isolated_deploy
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy

PERIOD = 0.020  # s: one burst of the thief and its pause
_OVERRUNS = re.compile(r"\boverruns (\d+)")

# The thief: a loop the bench starts per core. Written out here (not a module of the project:
# nothing the user runs imports it); it checks its arguments, pins itself, takes SCHED_FIFO if
# it may, and stops at its deadline whatever happens.
THIEF = r"""
import os, sys, time
core, prio = int(sys.argv[1]), int(sys.argv[2])
duty, period, limit = float(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
assert 0.0 < duty < 1.0 and 0.001 <= period <= 1.0 and 0.0 < limit <= 3600.0
os.sched_setaffinity(0, {core})
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
except PermissionError:
    pass
end = time.monotonic() + limit
while True:
    t = time.monotonic()
    if t >= end:
        break
    busy_until = t + duty * period
    while time.monotonic() < busy_until:
        pass
    time.sleep((1.0 - duty) * period)
"""


def thief_priority(deploy_path: Path) -> int:
    """A SCHED_FIFO priority above every service's of the deploy file (at most 99)."""
    prios = load_deploy(deploy_path).deploy.priority
    return min(99, max(prios.values(), default=0) + 1)


@contextmanager
def thieves(duty: float, prio: int, limit: float) -> Iterator[str]:
    """One thief per core at ``duty`` (0: none) for at most ``limit`` [s]; yields what it is."""
    if duty <= 0.0:
        yield "none"
        return
    cores = sorted(os.sched_getaffinity(0))
    procs = [
        subprocess.Popen([sys.executable, "-c", THIEF, str(c), str(prio), str(duty), str(PERIOD), str(limit)])
        for c in cores
    ]
    kind = f"SCHED_FIFO {prio}" if os.geteuid() == 0 else "normal priority (not root: a weaker thief)"
    try:
        yield kind
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
            p.wait()


def overruns(events: list[dict[str, Any]]) -> int:
    """The plant's overrun count (cycles it finished past their deadline) from its last Event
    that states it (``... overruns N ...``, at the end of a run); -1 if none did."""
    found = -1
    for e in events:
        m = _OVERRUNS.search(str(e.get("detail", ""))) if e.get("service") == "plant" else None
        if m is not None:
            found = int(m.group(1))
    return found


def measure(mcap: Path, section: dict[str, Any], max_speed: float) -> dict[str, Any]:
    """The figures of one run from its recording and its analysed section."""
    run = load_recording(mcap)
    minutes = max(run.duration, 1e-9) / 60.0
    wd = link_watchdog(run)
    dt = np.diff(run.t)
    guiding = run.enabling.astype(bool)
    speed = np.zeros(0)
    if len(run.t) > 1:
        step = np.linalg.norm(np.diff(run.ee, axis=0), axis=1)
        ok = dt > 0
        speed = np.where(ok, step / np.where(ok, dt, 1.0), 0.0)[guiding[1:]]
    return {
        "brakes_per_min": wd["brakes"] / minutes,
        "holds_per_min": wd["holds"] / minutes,
        "held_s": wd["hold_s"],
        "braked_s": wd["brake_s"],
        "stale": float(section["stale_setpoint_fraction"]),
        "lag": section["chain_lag_ms"],
        "overruns": overruns(run.events),
        "cycles": len(run.t),
        "v_max": float(np.max(speed)) if len(speed) else 0.0,
        "v_p99": float(np.percentile(speed, 99)) if len(speed) else 0.0,
        "events": section["cartesian_damping_events"],
        "crossed": bool(section["crossed_kappa_low"]),
        "max_speed": max_speed,
        "wall_s": float(section.get("wall_s", 0.0)),
    }


def _median(rows: list[dict[str, Any]], k: str) -> float:
    return float(np.median([r[k] for r in rows]))


def main() -> None:
    """Run the duties in alternated rounds; print and write the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duties", default="0,20,40,60", help="CPU taken per core [%%], comma-separated (0-90)")
    ap.add_argument("--rounds", type=int, default=1, help="rounds, each running every duty once (1-10)")
    ap.add_argument("--no-readme", action="store_true")
    args = ap.parse_args()
    try:
        duties = [float(x) / 100.0 for x in args.duties.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"bench.steal: --duties {args.duties!r}: numbers in percent, e.g. 0,20,40,60") from None
    if not duties or not all(0.0 <= d <= 0.9 for d in duties) or not 1 <= args.rounds <= 10:
        raise SystemExit("bench.steal: --duties each 0-90 %, --rounds 1-10")
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    results: dict[float, list[dict[str, Any]]] = {d: [] for d in duties}
    kinds: dict[float, str] = {}
    with tempfile.TemporaryDirectory(prefix="leadthrough-steal-") as tmp:
        work = Path(tmp)
        dep = isolated_deploy(DEPLOY_DIR / "single-host.yaml", work, mode="realtime")
        prio = thief_priority(dep)
        max_speed = load_gains(load_deploy(dep).gains_path).impedance.reduced_speed
        for rnd in range(args.rounds):
            for d in duties:
                out = work / f"r{rnd}-d{int(d * 100)}"
                with thieves(d, prio, limit=300.0) as kind:
                    section, res = run_experiment("singularity", out, True, mode="realtime", deploy=dep, isolate=True)
                kinds[d] = kind
                r = measure(res.mcap, section, max_speed)
                results[d].append(r)
                print(
                    f"round {rnd + 1}, {d * 100:.0f} % taken: brakes {r['brakes_per_min']:.1f}/min, holds "
                    f"{r['holds_per_min']:.1f}/min ({r['held_s'] * 1e3:.0f} ms held), stale "
                    f"{100 * r['stale']:.2f} %, overruns {r['overruns']}, tool speed max {r['v_max']:.3f} m/s, "
                    f"events {r['events']}{' CROSSED' if r['crossed'] else ''}",
                    flush=True,
                )
    lines = [
        "| CPU taken per core | thief | brakes /min | holds /min (held) | stale [%] | chain lag p50, p99 [ms] "
        "| plant overruns | tool speed p99, max [m/s] | damping events, κ |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for d in duties:
        rs = results[d]
        brakes = ", ".join(format(r["brakes_per_min"], ".1f") for r in rs)
        holds = ", ".join("{:.1f} ({:.0f} ms)".format(r["holds_per_min"], 1e3 * r["held_s"]) for r in rs)
        stale = ", ".join(format(100 * r["stale"], ".2f") for r in rs)
        lag = ", ".join(str(r["lag"]) for r in rs)
        overruns = ", ".join("{} / {}".format(r["overruns"], r["cycles"]) for r in rs)
        speed = "{:.3f}, {:.3f}".format(_median(rs, "v_p99"), max(r["v_max"] for r in rs))
        kappa = ", ".join(str(r["events"]) + (" crossed" if r["crossed"] else "") for r in rs)
        lines.append(
            f"| {d * 100:.0f} % | {kinds[d]} | {brakes} | {holds} | {stale} | {lag} | {overruns} | {speed} | {kappa} |"
        )
    body = "\n".join(lines) + (
        f"\n\nThe singularity experiment in realtime (single host, FMU plant, SCHED_FIFO services), "
        f"{args.rounds} round(s) alternating the duties; the thief spins on every core in bursts of "
        f"{PERIOD * 1e3:.0f} ms periods above the services' priority. Brakes: the arm braked under the hand "
        "(release and press again); holds: the arm held at the measured pose on late setpoints, guiding "
        "resumed by itself. Reduced-speed "
        f"limit {max_speed:.2f} m/s. Load average before {load0:.1f}, after {os.getloadavg()[0]:.1f} (2 cores); "
        f"{time.monotonic() - t0:.0f} s."
    )
    print(body)
    if not args.no_readme:
        update_readme("steal", body)


if __name__ == "__main__":
    main()
