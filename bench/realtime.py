"""Does hand guiding work in real time here? The acceptance matrix of realtime guiding, one run.

Each row runs the singularity and the joint-limit experiments in ``realtime`` on the real
distributed system (``leadthrough experiment NAME --mode realtime --isolate``) and reports
what the operator would feel and what the issue asks: the damping events, the smallest κ and
whether it crossed the lower band, the end-stop contacts, the fraction of guiding cycles that
ran on stale setpoints and the chain lag; and each experiment's baseline (the supervisor off,
conventional impedance control), which must still cross (κ below the lower band, an end-stop
contact). The last column says which of the targets a row misses. Rows: single host (FMU plant), two hosts, the board
plant (the gateway against the emulator on its own 1 kHz clock), single host with two
busy-loop processes beside it (one per core, normal priority), and single host without
SCHED_FIFO.

Run: ``python -m bench.realtime`` (writes the table into docs/benchmarks.md; ``--no-readme`` to print only;
``--rows single,busy`` for some rows).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench._readme import update_readme
from leadthrough.experiments.harness import run_experiment, run_file_stem
from leadthrough.sandbox import PlantKind, isolated_deploy
from services.common.config import DEPLOY_DIR

#: the most guiding cycles that may run on stale setpoints
STALE_MAX = 0.01


@dataclass(frozen=True)
class Row:
    """One setup: deploy file, plant, busy loops beside, SCHED_FIFO or not."""

    label: str
    deploy: str = "single-host.yaml"
    plant: PlantKind | None = None
    busy: int = 0
    fifo: bool = True


ROWS = {
    "single": Row("single host, FMU plant"),
    "two-host": Row("two hosts (one machine), FMU plant", deploy="two-host.yaml"),
    "board": Row("single host, board plant (emulator)", plant="board"),
    "busy": Row("single host, two busy loops beside", busy=2),
    "no-fifo": Row("single host, no SCHED_FIFO", fifo=False),
}


@contextmanager
def busy_loops(n: int) -> Iterator[None]:
    """``n`` processes spinning at normal priority for as long as the block runs."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def run_row(row: Row, tmp: Path) -> dict[str, dict[str, Any]]:
    """The singularity and joint-limit sections of one row."""
    tmp.mkdir(parents=True, exist_ok=True)
    overrides: dict[str, Any] | None = None if row.fifo else {"priority": {}}
    dep = isolated_deploy(DEPLOY_DIR / row.deploy, tmp, mode="realtime", overrides=overrides)
    out: dict[str, dict[str, Any]] = {}
    with busy_loops(row.busy):
        for name in ("singularity", "joint_limit"):
            for supervisor in (True, False):
                section, _ = run_experiment(
                    name,
                    tmp / run_file_stem(name, supervisor),
                    supervisor,
                    mode="realtime",
                    deploy=dep,
                    isolate=True,
                    plant=row.plant,
                )
                out[run_file_stem(name, supervisor)] = section
    return out


def verdict(r: dict[str, dict[str, Any]]) -> list[str]:
    """What of the issue's realtime acceptance one row misses (empty: it meets all)."""
    s, j = r["singularity"], r["joint_limit"]
    sb, jb = r["singularity-baseline"], r["joint_limit-baseline"]
    checks = [
        ("singularity: 4 damping events", s["cartesian_damping_events"] == 4),
        ("singularity: kappa never below the lower band", not s["crossed_kappa_low"]),
        ("joint limits: [1, 1] damping events", list(j["joint_damping_events"]) == [1, 1]),
        ("joint limits: no end-stop contact", j["end_stop_contacts"] == 0),
        ("singularity baseline crosses the lower band", bool(sb["crossed_kappa_low"])),
        ("joint-limit baseline reaches an end stop", jb["end_stop_contacts"] >= 1),
    ]
    checks += [(f"{k}: stale setpoints <= 1 %", r[k]["stale_setpoint_fraction"] <= STALE_MAX) for k in r]
    checks += [(f"{k}: no brake of the link watchdog", r[k].get("brakes", 0) == 0) for k in r]
    return [what for what, ok in checks if not ok]


def _watchdog(r: dict[str, dict[str, Any]]) -> str:
    """Holds (time held) and brakes of the link watchdog, summed over the row's runs."""
    holds = sum(int(x.get("holds", 0)) for x in r.values())
    held = sum(float(x.get("hold_s", 0.0)) for x in r.values())
    brakes = sum(int(x.get("brakes", 0)) for x in r.values())
    return f"{holds} ({held * 1e3:.0f} ms), {brakes}"


def _fmt(r: dict[str, dict[str, Any]]) -> str:
    s, j = r["singularity"], r["joint_limit"]
    sb, jb = r["singularity-baseline"], r["joint_limit-baseline"]
    miss = verdict(r)
    return (
        f"{s['cartesian_damping_events']}, {s['min_kappa']:.4f}{' CROSSED' if s['crossed_kappa_low'] else ''}, "
        f"{100 * s['stale_setpoint_fraction']:.2f} %, {s['chain_lag_ms']} | "
        f"{j['joint_damping_events']}, {j['end_stop_contacts']}, {100 * j['stale_setpoint_fraction']:.2f} %, "
        f"{j['chain_lag_ms']} | "
        f"{sb['min_kappa']:.4f}{' CROSSED' if sb['crossed_kappa_low'] else ''}, "
        f"{100 * sb['stale_setpoint_fraction']:.2f} % / {jb['end_stop_contacts']}, "
        f"{100 * jb['stale_setpoint_fraction']:.2f} % | {_watchdog(r)} | "
        + ("yes" if not miss else "**no**: " + "; ".join(miss))
    )


def main() -> None:
    """Run the rows; print and write the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated, from {', '.join(ROWS)}")
    ap.add_argument("--keep", metavar="DIR", help="keep each run's recording and log under DIR (default: deleted)")
    ap.add_argument("--no-readme", action="store_true")
    args = ap.parse_args()
    names = [r for r in args.rows.split(",") if r]
    unknown = [r for r in names if r not in ROWS]
    if unknown:
        raise SystemExit(f"bench.realtime: unknown rows {unknown}; rows are {', '.join(ROWS)}")
    load0 = os.getloadavg()[0]
    lines = [
        "| setup | singularity: events, min κ, stale, chain lag p50/p99 [ms] "
        "| joint limits: events, end-stop contacts, stale, chain lag [ms] "
        "| baselines: singularity min κ, stale / joint-limit end-stop contacts, stale "
        "| link watchdog: holds (held), brakes | meets the target |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="leadthrough-rt-") as tmp:
        work = Path(args.keep) if args.keep else Path(tmp)
        for name in names:
            row = ROWS[name]
            r = run_row(row, work / name)
            lines.append(f"| {row.label} | {_fmt(r)} |")
            print(lines[-1], flush=True)
    body = "\n".join(lines) + (
        "\n\nTarget: singularity 4 events and κ never below the lower band; joint limits [1, 1] "
        "events and no end-stop contact; the baselines (supervisor off) still cross: κ below the lower band, "
        "an end-stop contact; stale ≤ 1 % and no brake of the link watchdog in every run (holds: the arm held "
        "at the measured pose on late setpoints, guiding resumed by itself; brakes: guiding needed a fresh press). "
        f"Load average before the run {load0:.1f}, after {os.getloadavg()[0]:.1f} (2 cores); "
        f"{time.monotonic() - t0:.0f} s."
    )
    if not args.no_readme:
        update_readme("realtime", body)


if __name__ == "__main__":
    main()
