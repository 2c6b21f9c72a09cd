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

import dataclasses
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
    RunError,
    RunResult,
    Setup,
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


Line = tuple[str, bool, str]  # one acceptance line: (what, passed, the figures)


@dataclass(frozen=True)
class Check:
    """One acceptance line: ``what`` it promises (``{kappa_min}`` stands for the safety layer's
    floor), the keys ``at`` which its section sits in the summary, ``passed`` (on the section
    and kappa_min [-]) and the ``figures`` it shows. No section there, or ``when`` says no
    on it: no line."""

    what: str
    at: tuple[str, ...]
    passed: Callable[[Any, float], bool]
    figures: Callable[[Any], str]
    when: Callable[[Any], bool] | None = None

    def lines(self, summary: dict[str, Any], kappa_min: float) -> list[Line]:
        """This check's line on ``summary`` (none when it does not apply)."""
        m = _at(summary, self.at)
        if not m or (self.when is not None and not self.when(m)):
            return []
        return [(self.what.format(kappa_min=kappa_min), self.passed(m, kappa_min), self.figures(m))]


@dataclass(frozen=True)
class ForEach:
    """Acceptance lines made for every entry of the section ``at`` (a strategy, a run)."""

    at: tuple[str, ...]
    make: Callable[[dict[str, Any]], list[Line]]

    def lines(self, summary: dict[str, Any], kappa_min: float) -> list[Line]:
        """The lines ``make`` draws from the section (none when it is missing)."""
        m = _at(summary, self.at)
        return self.make(m) if m else []


def _at(summary: dict[str, Any], keys: tuple[str, ...]) -> Any:
    """``summary[k0][k1]...``, or None where a key is missing."""
    d: Any = summary
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _damped(m: dict[str, Any], _: float) -> bool:
    """Four Cartesian damping events, one per push (a push that a hold of the link watchdog turned
    back short of the zone owes none: :mod:`~leadthrough.experiments.pushes`), and kappa never
    below the lower band."""
    p = m.get("pushes")
    if p is None:
        return bool(m["cartesian_damping_events"] == 4 and not m["crossed_kappa_low"])
    explained = p["accounted"] and p["short_after_hold"] <= m.get("holds", 0)
    events_owed = m["cartesian_damping_events"] == 4 - p["short_after_hold"]
    return bool(explained and events_owed and not m["crossed_kappa_low"])


def _pushes_said(m: dict[str, Any]) -> str:
    p = m.get("pushes")
    if p is None:
        return ""
    return f", {p['entered_zone']} of {p['pushes']} pushes into the zone, {p['short_after_hold']} turned back by a hold"


def _per_joint(m: dict[str, Any], _: float) -> bool:
    """One joint damping event per joint and no end-stop contact."""
    return bool(list(m["joint_damping_events"]) == [1, 1] and m["end_stop_contacts"] == 0)


def _joint_figures(m: dict[str, Any]) -> str:
    return f"events {m['joint_damping_events']}, end-stop contacts {m['end_stop_contacts']}"


def _stubborn_held(m: dict[str, Any], kappa_min: float) -> bool:
    """No end-stop contact, kappa at least ``kappa_min``, every joint inside its range."""
    ends = m.get("to_range_end_deg", [math.nan, math.nan])
    return bool(m["end_stop_contacts"] == 0 and m["min_kappa"] >= kappa_min and min(ends) >= 0.0)


def _stubborn_figures(m: dict[str, Any]) -> str:
    ends = m.get("to_range_end_deg", [math.nan, math.nan])
    return (
        f"end-stop contacts {m['end_stop_contacts']}, closest to a range end {ends} deg "
        f"(end stops 0.5 deg beyond), min kappa {m['min_kappa']}, safety stops {m.get('safety_stops', 0)}"
    )


def _kept_inside_figures(r: dict[str, Any]) -> str:
    inside = 1.0 - r["crossing_rate"]
    return (
        f"{r['runs'] - r['crossings']} of {r['runs']} inside ({100 * inside:.1f} %, crossing rate ci95 "
        f"{r['ci95']}), end stops {r['end_stops']}"
    )


def _hard_layer_lines(strategies: dict[str, Any]) -> list[Line]:
    """Per strategy with the hard layer on (not the baseline, not a ``-nolayer`` ablation): no end
    stop, kappa never below kappa_min."""
    out: list[Line] = []
    for name, d in strategies.items():
        if name == "baseline" or name.endswith("-nolayer") or "below_kappa_min" not in d:
            continue
        nums = (
            f"end stops {d['end_stops']}, below kappa_min {d['below_kappa_min']} of {d['runs']} runs; closest to a "
            f"range end {d.get('closest_to_range_end_deg')} deg, min kappa {d.get('min_kappa')}; "
            f"safety stops {d['safety_stops']} in {d['runs_with_safety_stop']} runs"
        )
        ok = d["end_stops"] == 0 and d["below_kappa_min"] == 0
        out.append((f"study: {name} (hard layer on): no end stop, kappa never below kappa_min", ok, nums))
    return out


def _free_space_lines(strategies: dict[str, Any]) -> list[Line]:
    """Per strategy but the baseline: its free-space force within 5 % of the baseline's."""
    out: list[Line] = []
    for name, d in strategies.items():
        ch = d.get("free_space_change")
        if ch is not None and name != "baseline":
            nums = f"{d['free_space_force_n']:.2f} N ({100 * ch:+.1f} % against the baseline)"
            out.append((f"study: {name} free-space cost within 5 %", abs(ch) <= 0.05, nums))
    return out


def _chain_lines(summary: dict[str, Any]) -> list[Line]:
    """Per hand-guided run: setpoints fresh (:func:`stale_failure`) and the link watchdog never braked."""
    out: list[Line] = []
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


_DAMPED = "4 Cartesian damping events, kappa never below the lower band"
_PER_JOINT = "one joint damping event per joint, no end-stop contact"
_REACTIVE = ("by_behaviour", "reactive")

#: The demo's acceptance, one row per line, in the order they print.
ACCEPTANCE: tuple[Check | ForEach, ...] = (
    Check(
        f"singularity supervised: {_DAMPED}",
        ("singularity", "supervised"),
        _damped,
        lambda m: f"{m['cartesian_damping_events']} events, min kappa {m['min_kappa']}{_pushes_said(m)}",
    ),
    Check(
        "singularity baseline: kappa goes below the lower band",
        ("singularity", "baseline"),
        lambda m, _: bool(m["crossed_kappa_low"]),
        lambda m: f"min kappa {m['min_kappa']}",
    ),
    Check(
        f"singularity realtime: {_DAMPED}",
        ("realtime", "singularity"),
        _damped,
        lambda m: (
            f"{m['cartesian_damping_events']} events, min kappa {m['min_kappa']}{_pushes_said(m)}, "
            f"deadline misses {m['deadline_misses']}"
        ),
    ),
    Check(f"joint_limit realtime: {_PER_JOINT}", ("realtime", "joint_limit"), _per_joint, _joint_figures),
    Check(f"joint_limit supervised: {_PER_JOINT}", ("joint_limit", "supervised"), _per_joint, _joint_figures),
    Check(
        "joint_limit baseline: at least one end-stop contact",
        ("joint_limit", "baseline"),
        lambda m, _: bool(m["end_stop_contacts"] >= 1),
        lambda m: f"end-stop contacts {m['end_stop_contacts']}",
    ),
    Check(
        "stubborn_operator: no end-stop contact, every joint inside its range, kappa >= {kappa_min}",
        ("stubborn_operator",),
        _stubborn_held,
        _stubborn_figures,
    ),
    Check(
        "study: predictive keeps >= 95 % of reactive pushes inside, no end stop",
        ("study", "strategies", "predictive", *_REACTIVE),
        lambda r, _: bool(1.0 - r["crossing_rate"] >= 0.95 and r["end_stops"] == 0),
        _kept_inside_figures,
        when=lambda r: bool(r["runs"]),
    ),
    Check(
        "study: the baseline crosses in nearly all reactive pushes (>= 90 %)",
        ("study", "strategies", "baseline", *_REACTIVE),
        lambda r, _: bool(r["crossing_rate"] >= 0.9),
        lambda r: f"{r['crossings']} of {r['runs']} cross ({100 * r['crossing_rate']:.1f} %)",
        when=lambda r: bool(r["runs"]),
    ),
    ForEach(("study", "strategies"), _hard_layer_lines),
    ForEach(("study", "strategies"), _free_space_lines),
    Check(
        "position_tracking: rms <= 0.25 deg per joint",
        ("position_tracking",),
        lambda m, _: all(v <= 0.25 for v in m["rms_error_deg"]),
        lambda m: f"rms {m['rms_error_deg']} deg",
    ),
    Check(
        "replay: path rms <= 1 mm",
        ("replay",),
        lambda m, _: bool(m["path_rms_error_mm"] <= 1.0),
        lambda m: f"rms {m['path_rms_error_mm']} mm",
    ),
    ForEach((), _chain_lines),
)


def checks(summary: dict[str, Any], kappa_min: float) -> list[Line]:
    """The demo's acceptance (:data:`ACCEPTANCE`) on a demo summary: (what, passed, the figures)."""
    return [line for row in ACCEPTANCE for line in row.lines(summary, kappa_min)]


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


class _Demo:
    """One demo while it runs: its steps, the reports a worker thread draws behind them, and the
    summary and list of runs they fill."""

    def __init__(self, out: Path, setup: Setup) -> None:
        self.out = out
        self.setup = setup  # its mode is the demo's (lockstep or realtime)
        self.pool = ThreadPoolExecutor(max_workers=1)
        self.futures: list[tuple[str, str, Future[dict[str, Any]]]] = []
        self.runs: list[tuple[str, str, str]] = []  # (folder, title, kind) for the index
        self.summary: dict[str, Any] = {}
        self.teach_mcap = out / "teach" / "teach.mcap"

    def steps(self) -> list[Step]:
        """Every run of the demo, in order (the realtime runs only after a lockstep demo)."""
        teach_s = load_scenario(resolve_scenario("teach")).duration or 10.0
        steps = [
            self.experiment("position_tracking", True, "Position tracking (Fig. 12)"),
            self.experiment("singularity", True, "Singularity, supervised (Fig. 13-18)"),
            self.experiment("singularity", False, "Singularity, baseline"),
            self.experiment("joint_limit", True, "Joint limits, supervised (Fig. 19-24)"),
            self.experiment("joint_limit", False, "Joint limits, baseline"),
            self.experiment("stubborn_operator", True, "Stubborn operator"),
            Step("Teach", teach_s, self._teach),
            Step("Replay", teach_s + 1.5, self._replay),
            Step(f"Operator study ({STUDY_N} operators)", STUDY_PLANT_S, self._study),
        ]
        if self.setup.mode == "lockstep":  # what a robot runs: the wall clock, every service at its own rate
            steps += [
                self.experiment("singularity", True, "Singularity, supervised, realtime", realtime=True),
                self.experiment("joint_limit", True, "Joint limits, supervised, realtime", realtime=True),
            ]
        return steps

    def experiment(self, name: str, supervisor: bool, title: str, realtime: bool = False) -> Step:
        """The step of experiment ``name`` (``realtime``: on the wall clock, into ``NAME-realtime/``)."""
        suffix = "-realtime" if realtime else ""
        setup = dataclasses.replace(self.setup, mode="realtime") if realtime else self.setup
        p = plan_experiment(name, self.out / f"{run_file_stem(name, supervisor)}{suffix}", supervisor, setup)

        def _go(progress: Callable[[float], None]) -> None:
            res = run_planned(p, progress)
            fut = self.pool.submit(_report, name, res, p.deploy, supervisor, title)
            variant = "realtime" if suffix else ("supervised" if supervisor else "baseline")
            self.futures.append((name, variant, fut))
            kind = "replayed trajectory" if name == "position_tracking" else "hand guiding"
            self.runs.append((f"{p.stem}{suffix}", title, kind))

        return Step(title, p.opts.duration * (1.0 / WALL_PER_PLANT if suffix else 1.0), _go)

    def _teach(self, progress: Callable[[float], None]) -> None:
        res = teach(self.teach_mcap, setup=dataclasses.replace(self.setup, progress=progress))
        self.futures.append(("teach", "", self.pool.submit(_report_teach, res, self.setup.deploy)))
        self.runs.append(("teach", "Teaching a pick-and-place path", "hand guiding"))

    def _replay(self, progress: Callable[[float], None]) -> None:
        replay_mcap = self.out / "replay" / "replay.mcap"
        section, res = replay(self.teach_mcap, replay_mcap, 1.0, dataclasses.replace(self.setup, progress=progress))
        self.summary["replay"] = section
        fut = self.pool.submit(_report_replay, res, self.teach_mcap, self.setup.deploy, section)
        self.futures.append(("replay", "", fut))
        self.runs.append(("replay", "Replaying the taught path", "replayed trajectory"))

    def _study(self, progress: Callable[[float], None]) -> None:
        from leadthrough.study.runner import run_study, write_study
        from leadthrough.study.strategies import HEADLINE

        res = run_study(
            STUDY_N,
            STUDY_SEED,
            strategies=HEADLINE,
            workers=STUDY_WORKERS,
            progress=lambda d, n: progress(d / n),
            extra=False,
        )
        write_study(res, self.out / "study", STUDY_SEED)
        self.summary["study"] = {k: v for k, v in res.results.items() if k != "strategies"}
        self.summary["study"]["strategies"] = {
            name: {k: v for k, v in d.items() if not k.startswith("by_") or k == "by_behaviour"}
            for name, d in res.results["strategies"].items()
        }
        self.runs.append(("study", f"Operator study: {STUDY_N} simulated operators, four strategies", "in process"))

    def run(self, bar: ProgressBar, steps: list[Step]) -> int:
        """Run ``steps``, then gather the reports into the summary; 0 when every run completed."""
        try:
            for s in steps:
                bar.step(s.label)
                t0 = time.monotonic()
                s.action(functools.partial(_show, bar, s.weight))
                bar.finish_step(s.weight, f"done in {time.monotonic() - t0:.0f} s")
            bar.step("analysis and figures")
            self.gather()
            bar.finish_step(10.0)
        except RunError as exc:
            bar.line(f"demo: {exc}")
            return 1
        finally:
            self.pool.shutdown(wait=True)
        return 0

    def gather(self) -> None:
        """Each run's figures of merit into the summary (waiting for its report), then the overlays."""
        for name, variant, fut in self.futures:
            metrics = fut.result()
            if name in ("teach", "replay"):
                continue
            if variant == "realtime":
                self.summary.setdefault("realtime", {})[name] = metrics
                continue
            self.summary.update(merge_sections(self.summary, summary_section(name, metrics, variant != "baseline")))
        for name in ("singularity", "joint_limit"):
            _overlay(self.out, name, self.setup.deploy)


def run_demo(
    out: Path | str = DEFAULT_OUT,
    deploy: Path | str = DEFAULT_DEPLOY,
    mode: Mode = "lockstep",
    isolate: bool = True,
    console: TextIO | None = None,
) -> int:
    """Run the whole demo into ``out``; 0 when every run completed and every acceptance check
    passed, else 1 (the failed checks are printed as FAIL lines)."""
    from plant_fmu.build import build_fmu

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    con = console or os.fdopen(os.dup(2), "w")
    t_start = time.monotonic()
    con.write(f"leadthrough demo -> {out}/ (every service a process, Zenoh, the FMU plant, {mode})\n")
    con.flush()
    build_fmu()
    kappa_min = load_gains(load_deploy(deploy).gains_path).impedance.safety.kappa_min
    demo = _Demo(out, Setup(deploy, mode, isolate))
    steps = demo.steps()
    bar = ProgressBar(con, sum(s.weight for s in steps) + 10.0)
    code = demo.run(bar, steps)
    summary = demo.summary
    summary["wall_s"] = round(time.monotonic() - t_start, 1)
    summary["machine"] = f"{os.cpu_count()} cores ({platform.machine()}), Python {platform.python_version()}"
    summary["acceptance"] = {what: passed for what, passed, _ in checks(summary, kappa_min)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    index = write_index(out, summary, demo.runs, kappa_min)
    failed = 0
    for what, passed, nums in checks(summary, kappa_min):
        bar.line(f"  {'pass' if passed else 'FAIL'}  {what}: {nums}")
        failed += not passed
    bar.line(f"demo: {summary['wall_s']:.0f} s; summary {out / 'summary.json'}, report {index}")
    if failed:  # an acceptance check that fails fails the command (and `make demo`)
        bar.line(f"demo: {failed} acceptance check(s) failed")
    return code or int(failed > 0)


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
