"""``leadthrough demo`` (what ``make demo`` runs): the paper's experiments end to end.

On the deploy file (default single-host.yaml) in lockstep it builds the FMU if needed, then
runs on the distributed system, one after the other: position tracking; the singularity and
joint-limit experiments with the supervisor and as the baseline (conventional impedance
control, supervisors and safety layer off); the stubborn operator; and a teach -> replay. While
a run goes on, the previous one is analysed and its report drawn in a worker thread. It writes
``out/demo/``: one folder per run (MCAP, service log, figures, index.md), ``summary.json`` and
``index.md`` with the acceptance checks. Between the lockstep and the realtime runs it runs a
small operator study in process (``leadthrough study``: 200 simulated operators under the four
strategies, ``out/demo/study/``).
"""

from __future__ import annotations

import functools
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from leadthrough.experiments import analysis
from leadthrough.experiments.harness import (
    STARTUP_WALL,
    WALL_PER_PLANT,
    Planned,
    RunError,
    RunResult,
    analyse,
    merge_sections,
    plan_experiment,
    run_file_stem,
    run_planned,
    stale_failure,
    summary_section,
)
from leadthrough.experiments.teach import replay, teach
from leadthrough.gains import load_gains
from leadthrough.sandbox import Mode
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.operator.core import load_scenario, resolve_scenario

DEFAULT_OUT = Path("out/demo")
BAR = 30
STUDY_N = 200  # simulated operators of the demo's study (each under the four strategies)
STUDY_SEED = 0
STUDY_WORKERS = 2  # processes: the demo's other runs are over while it goes
STUDY_PLANT_S = 30.0  # its expected wall time [s], in the progress bar's plant-second units


class ProgressBar:
    """A one-line progress bar on the console (one line per step when it is not a terminal)."""

    def __init__(self, stream: TextIO, total: float) -> None:
        self.stream = stream
        self.total = max(total, 1e-9)
        self.done = 0.0
        self.t0 = time.monotonic()
        self.tty = stream.isatty()
        self.label = ""

    def show(self, fraction_of_step: float, weight: float) -> None:
        """Redraw with the current step ``fraction_of_step`` complete."""
        if not self.tty:
            return
        f = min((self.done + fraction_of_step * weight) / self.total, 1.0)
        n = round(f * BAR)
        el = time.monotonic() - self.t0
        self.stream.write(f"\r[{'#' * n}{'.' * (BAR - n)}] {f * 100:3.0f}% {el:5.0f} s  {self.label:<34}")
        self.stream.flush()

    def step(self, label: str) -> None:
        """A new step begins."""
        self.label = label
        if not self.tty:
            self.stream.write(f"[demo {time.monotonic() - self.t0:5.0f} s] {label}\n")
            self.stream.flush()
        self.show(0.0, 0.0)

    def finish_step(self, weight: float, note: str = "") -> None:
        """The current step is over."""
        self.done += weight
        if self.tty:
            self.show(0.0, 0.0)
        if note:
            self.line(f"{self.label}: {note}")

    def line(self, text: str) -> None:
        """A line above the bar."""
        if self.tty:
            self.stream.write("\r" + " " * (BAR + 50) + "\r")
        self.stream.write(text + "\n")
        self.stream.flush()


@dataclass
class Step:
    """One run of the demo."""

    label: str
    plant_s: float
    action: Callable[[Callable[[float], None]], Any]

    @property
    def weight(self) -> float:
        """Expected wall time [s]."""
        return STARTUP_WALL + WALL_PER_PLANT * self.plant_s


def _report(name: str, res: RunResult, planned_deploy: Path, supervisor: bool, title: str) -> dict[str, Any]:
    """Analyse one run and draw its report (runs in the worker thread)."""
    from leadthrough.report.build import make_report

    run = analysis.load_recording(res.mcap)
    metrics = analyse(name, res.mcap, planned_deploy, supervisor, run)
    metrics["wall_s"] = round(res.wall, 1)
    make_report(res.mcap, res.mcap.parent, planned_deploy, title, metrics, run=run, supervised=supervisor)
    return metrics


def _show(bar: ProgressBar, weight: float, fraction: float) -> None:
    bar.show(fraction, weight)


def checks(summary: dict[str, Any], kappa_min: float) -> list[tuple[str, bool, str]]:
    """The issue's acceptance checks on a demo summary: (what, passed, the numbers)."""
    out: list[tuple[str, bool, str]] = []

    def get(*keys: str) -> Any:
        d: Any = summary
        for k in keys:
            if not isinstance(d, dict) or k not in d:
                return None
            d = d[k]
        return d

    s, b = get("singularity", "supervised"), get("singularity", "baseline")
    if s:
        ok = s["cartesian_damping_events"] == 4 and not s["crossed_kappa_low"]
        out.append(
            (
                "singularity supervised: 4 Cartesian damping events, kappa never below the lower band",
                ok,
                f"{s['cartesian_damping_events']} events, min kappa {s['min_kappa']}",
            )
        )
    if b:
        out.append(
            (
                "singularity baseline: kappa goes below the lower band",
                bool(b["crossed_kappa_low"]),
                f"min kappa {b['min_kappa']}",
            )
        )
    rt = get("realtime", "singularity")
    if rt:
        ok = rt["cartesian_damping_events"] == 4 and not rt["crossed_kappa_low"]
        out.append(
            (
                "singularity realtime: 4 Cartesian damping events, kappa never below the lower band",
                ok,
                f"{rt['cartesian_damping_events']} events, min kappa {rt['min_kappa']}, "
                f"deadline misses {rt['deadline_misses']}",
            )
        )
    rt = get("realtime", "joint_limit")
    if rt:
        ok = list(rt["joint_damping_events"]) == [1, 1] and rt["end_stop_contacts"] == 0
        out.append(
            (
                "joint_limit realtime: one joint damping event per joint, no end-stop contact",
                ok,
                f"events {rt['joint_damping_events']}, end-stop contacts {rt['end_stop_contacts']}",
            )
        )
    s, b = get("joint_limit", "supervised"), get("joint_limit", "baseline")
    if s:
        ok = list(s["joint_damping_events"]) == [1, 1] and s["end_stop_contacts"] == 0
        out.append(
            (
                "joint_limit supervised: one joint damping event per joint, no end-stop contact",
                ok,
                f"events {s['joint_damping_events']}, end-stop contacts {s['end_stop_contacts']}",
            )
        )
    if b:
        out.append(
            (
                "joint_limit baseline: at least one end-stop contact",
                b["end_stop_contacts"] >= 1,
                f"end-stop contacts {b['end_stop_contacts']}",
            )
        )
    st = get("stubborn_operator")
    if st:
        ends = st.get("to_range_end_deg", [math.nan, math.nan])
        ok = st["end_stop_contacts"] == 0 and st["min_kappa"] >= kappa_min and min(ends) >= 0.0
        out.append(
            (
                f"stubborn_operator: no end-stop contact, every joint inside its range, kappa >= {kappa_min}",
                ok,
                f"end-stop contacts {st['end_stop_contacts']}, closest to a range end {ends} deg "
                f"(end stops 0.5 deg beyond), min kappa {st['min_kappa']}, safety stops {st.get('safety_stops', 0)}",
            )
        )
    st = get("study", "strategies")
    if st:
        out += study_checks(st)
    pt = get("position_tracking")
    if pt:
        ok = all(v <= 0.25 for v in pt["rms_error_deg"])
        out.append(("position_tracking: rms <= 0.25 deg per joint", ok, f"rms {pt['rms_error_deg']} deg"))
    rp = get("replay")
    if rp:
        ok = rp["path_rms_error_mm"] <= 1.0
        out.append(("replay: path rms <= 1 mm", ok, f"rms {rp['path_rms_error_mm']} mm"))
    for name, section in summary.items():
        if not isinstance(section, dict):
            continue
        nested = set(section) <= {"supervised", "baseline"} or name == "realtime"
        pairs = section.items() if nested else [("", section)]
        for variant, m in pairs:
            if not isinstance(m, dict) or "stale_setpoint_fraction" not in m:
                continue
            why = stale_failure(m)
            fresh = (
                f"stale {100 * m['stale_setpoint_fraction']:.2f} %, chain lag p50/p99 {m['chain_lag_ms']} ms, "
                f"holds {m.get('holds', 0)} ({m.get('hold_s', 0.0):.3f} s), brakes {m.get('brakes', 0)}"
            )
            label = f"{name} {variant}".strip()
            out.append((f"{label}: setpoints fresh in >= 99 % of guiding cycles", why is None, why or fresh))
            braked = int(m.get("brakes", 0))
            out.append((f"{label}: the link watchdog never braked", braked == 0, fresh))
    return out


def study_checks(strategies: dict[str, Any]) -> list[tuple[str, bool, str]]:
    """The operator study's acceptance checks (issue 16), on its results' ``strategies``."""
    out: list[tuple[str, bool, str]] = []
    pred, base = strategies.get("predictive"), strategies.get("baseline")
    if pred:
        r = pred["by_behaviour"]["reactive"]
        if r["runs"]:
            inside = 1.0 - r["crossing_rate"]
            nums = (
                f"{r['runs'] - r['crossings']} of {r['runs']} inside ({100 * inside:.1f} %, crossing rate ci95 "
                f"{r['ci95']}), end stops {r['end_stops']}"
            )
            ok = inside >= 0.95 and r["end_stops"] == 0
            out.append(("study: predictive keeps >= 95 % of reactive pushes inside, no end stop", ok, nums))
    if base:
        r = base["by_behaviour"]["reactive"]
        if r["runs"]:
            nums = f"{r['crossings']} of {r['runs']} cross ({100 * r['crossing_rate']:.1f} %)"
            out.append(
                ("study: the baseline crosses in nearly all reactive pushes (>= 90 %)", r["crossing_rate"] >= 0.9, nums)
            )
    for name, d in strategies.items():
        if name == "baseline" or "below_kappa_min" not in d:
            continue
        nums = (
            f"end stops {d['end_stops']}, below kappa_min {d['below_kappa_min']} of {d['runs']} runs; closest to a "
            f"range end {d.get('closest_to_range_end_deg')} deg, min kappa {d.get('min_kappa')}; "
            f"safety stops {d['safety_stops']} in {d['runs_with_safety_stop']} runs"
        )
        ok = d["end_stops"] == 0 and d["below_kappa_min"] == 0
        out.append((f"study: {name} (hard layer on): no end stop, kappa never below kappa_min", ok, nums))
    for name, d in strategies.items():
        ch = d.get("free_space_change")
        if ch is not None and name != "baseline":
            nums = f"{d['free_space_force_n']:.2f} N ({100 * ch:+.1f} % against the baseline)"
            out.append((f"study: {name} free-space cost within 5 %", abs(ch) <= 0.05, nums))
    return out


def write_index(out: Path, summary: dict[str, Any], runs: list[tuple[str, str, str]], kappa_min: float) -> Path:
    """``out/index.md``: the acceptance checks, the figures of merit and a link per run."""
    ok = checks(summary, kappa_min)
    lines = [
        "# leadthrough demo",
        "",
        "The paper's experiments on the distributed system (one process per service, Zenoh, the ScaraPlant",
        f"FMU) in lockstep. Wall time {summary.get('wall_s', math.nan):.0f} s on {summary.get('machine', '?')}.",
        "",
        "## Acceptance",
        "",
        "| check | result | numbers |",
        "| --- | :---: | --- |",
        *[f"| {what} | {'pass' if passed else '**FAIL**'} | {nums} |" for what, passed, nums in ok],
        "",
        "## Runs",
        "",
    ]
    for stem, title, kind in runs:
        lines.append(f"- [{title}]({stem}/index.md) ({kind})")
    lines += [
        "",
        "## Singularity: supervised against baseline",
        "",
        "| supervised | baseline |",
        "| --- | --- |",
        "| ![](singularity/workspace.png) | ![](singularity-baseline/workspace.png) |",
        "| ![](singularity/kappa.png) | ![](singularity-baseline/kappa.png) |",
        "",
        "![Both on one axis](singularity/overlay.png)",
        "",
        "## Joint limits: supervised against baseline",
        "",
        "| supervised | baseline |",
        "| --- | --- |",
        "| ![](joint_limit/workspace.png) | ![](joint_limit-baseline/workspace.png) |",
        "| ![](joint_limit/joints.png) | ![](joint_limit-baseline/joints.png) |",
        "",
        "![Both on one axis](joint_limit/overlay.png)",
        "",
        "## Operator study (in process: the cores, the operator core and the FMU, no Zenoh)",
        "",
        "![](study/crossing-rate.png)",
        "",
        "![](study/peak-force.png)",
        "",
        "## summary.json",
        "",
        "```json",
        json.dumps(summary, indent=2),
        "```",
        "",
    ]
    path = out / "index.md"
    path.write_text("\n".join(lines))
    return path


def run_demo(
    out: Path | str = DEFAULT_OUT,
    deploy: Path | str = DEFAULT_DEPLOY,
    mode: Mode = "lockstep",
    isolate: bool = True,
    console: TextIO | None = None,
) -> int:
    """Run the whole demo into ``out``; 0 when every run completed."""
    from plant_fmu.build import build_fmu

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    con = console or os.fdopen(os.dup(2), "w")
    t_start = time.monotonic()
    con.write(f"leadthrough demo -> {out}/ (every service a process, Zenoh, the FMU plant, {mode})\n")
    con.flush()
    build_fmu()
    gains = load_gains(load_deploy(deploy).gains_path)
    kappa_min = gains.impedance.safety.kappa_min
    futures: list[tuple[str, str, Future[dict[str, Any]]]] = []
    runs: list[tuple[str, str, str]] = []
    summary: dict[str, Any] = {}
    pool = ThreadPoolExecutor(max_workers=1)

    def experiment(name: str, supervisor: bool, title: str, run_mode: Mode | None = None) -> Step:
        m = run_mode or mode
        suffix = "-realtime" if m != mode else ""
        folder = out / f"{run_file_stem(name, supervisor)}{suffix}"
        p: Planned = plan_experiment(name, folder, supervisor, m, deploy, isolate)

        def _go(progress: Callable[[float], None]) -> None:
            res = run_planned(p, progress)
            fut = pool.submit(_report, name, res, p.deploy, supervisor, title)
            variant = "realtime" if suffix else ("supervised" if supervisor else "baseline")
            futures.append((name, variant, fut))
            kind = "replayed trajectory" if name == "position_tracking" else "hand guiding"
            runs.append((f"{p.stem}{suffix}", title, kind))

        return Step(title, p.opts.duration * (1.0 / WALL_PER_PLANT if suffix else 1.0), _go)

    teach_mcap = out / "teach" / "teach.mcap"
    replay_mcap = out / "replay" / "replay.mcap"
    teach_sc = load_scenario(resolve_scenario("teach"))

    def _teach(progress: Callable[[float], None]) -> None:
        res = teach(teach_mcap, mode=mode, deploy=deploy, isolate=isolate, progress=progress)
        futures.append(("teach", "", pool.submit(_report_teach, res, deploy)))
        runs.append(("teach", "Teaching a pick-and-place path", "hand guiding"))

    def _replay(progress: Callable[[float], None]) -> None:
        section, res = replay(teach_mcap, replay_mcap, 1.0, mode, deploy, isolate, progress)
        summary["replay"] = section
        futures.append(("replay", "", pool.submit(_report_replay, res, teach_mcap, deploy, section)))
        runs.append(("replay", "Replaying the taught path", "replayed trajectory"))

    steps = [
        experiment("position_tracking", True, "Position tracking (Fig. 12)"),
        experiment("singularity", True, "Singularity, supervised (Fig. 13-18)"),
        experiment("singularity", False, "Singularity, baseline"),
        experiment("joint_limit", True, "Joint limits, supervised (Fig. 19-24)"),
        experiment("joint_limit", False, "Joint limits, baseline"),
        experiment("stubborn_operator", True, "Stubborn operator"),
        Step("Teach", teach_sc.duration or 10.0, _teach),
        Step("Replay", (teach_sc.duration or 10.0) + 1.5, _replay),
    ]

    def _study(progress: Callable[[float], None]) -> None:
        from leadthrough.study.runner import run_study, write_study

        res = run_study(STUDY_N, STUDY_SEED, workers=STUDY_WORKERS, progress=lambda d, n: progress(d / n))
        write_study(res, out / "study", STUDY_SEED)
        summary["study"] = {k: v for k, v in res.results.items() if k != "strategies"}
        summary["study"]["strategies"] = {
            name: {k: v for k, v in d.items() if not k.startswith("by_") or k == "by_behaviour"}
            for name, d in res.results["strategies"].items()
        }
        runs.append(("study", f"Operator study: {STUDY_N} simulated operators, four strategies", "in process"))

    steps.append(Step(f"Operator study ({STUDY_N} operators)", STUDY_PLANT_S, _study))
    if mode == "lockstep":  # what a robot runs: the wall clock, every service at its own rate
        steps += [
            experiment("singularity", True, "Singularity, supervised, realtime", "realtime"),
            experiment("joint_limit", True, "Joint limits, supervised, realtime", "realtime"),
        ]
    bar = ProgressBar(con, sum(s.weight for s in steps) + 10.0)
    code = 0
    try:
        for s in steps:
            bar.step(s.label)
            t0 = time.monotonic()
            s.action(functools.partial(_show, bar, s.weight))
            bar.finish_step(s.weight, f"done in {time.monotonic() - t0:.0f} s")
        bar.step("analysis and figures")
        for name, variant, fut in futures:
            metrics = fut.result()
            if name in ("teach", "replay"):
                continue
            if variant == "realtime":
                summary.setdefault("realtime", {})[name] = metrics
                continue
            summary.update(merge_sections(summary, summary_section(name, metrics, variant != "baseline")))
        for name in ("singularity", "joint_limit"):
            _overlay(out, name, deploy)
        bar.finish_step(10.0)
    except RunError as exc:
        bar.line(f"demo: {exc}")
        code = 1
    finally:
        pool.shutdown(wait=True)
    summary["wall_s"] = round(time.monotonic() - t_start, 1)
    summary["machine"] = f"{os.cpu_count()} cores ({platform.machine()}), Python {platform.python_version()}"
    summary["acceptance"] = {what: passed for what, passed, _ in checks(summary, kappa_min)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    index = write_index(out, summary, runs, kappa_min)
    for what, passed, nums in checks(summary, kappa_min):
        bar.line(f"  {'pass' if passed else 'FAIL'}  {what}: {nums}")
    bar.line(f"demo: {summary['wall_s']:.0f} s; summary {out / 'summary.json'}, report {index}")
    return code


def _overlay(out: Path, name: str, deploy: Path | str) -> Path | None:
    """The supervised-and-baseline overlay of experiment ``name`` into ``out/name/overlay.png``
    (None if either recording is missing)."""
    from leadthrough.report.build import overlay_report

    sup = sorted((out / name).glob("*.mcap"))
    base = sorted((out / f"{name}-baseline").glob("*.mcap"))
    if not sup or not base:
        return None
    return overlay_report(sup[0], base[0], out / name, deploy)


def _report_teach(res: RunResult, deploy: Path | str) -> dict[str, Any]:
    from leadthrough.report.build import make_report

    make_report(res.mcap, res.mcap.parent, deploy, "Teaching a pick-and-place path")
    return {}


def _report_replay(res: RunResult, taught: Path, deploy: Path | str, section: dict[str, Any]) -> dict[str, Any]:
    from leadthrough.report.build import make_report

    make_report(res.mcap, res.mcap.parent, deploy, "Replaying the taught path", section, reference=taught)
    return {}


def cli(args: Any) -> int:
    """``leadthrough demo``."""
    try:
        return run_demo(args.out, args.deploy or DEFAULT_DEPLOY, args.mode)
    except KeyboardInterrupt:
        print("demo: interrupted", file=sys.stderr)
        return 130
