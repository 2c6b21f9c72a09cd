"""Experiment runner: the paper's experiments on the real distributed system.

``leadthrough experiment NAME --out DIR [--supervisor on|off] [--mode lockstep|realtime]
[--deploy FILE]`` starts the deploy's routers and services through the
:class:`~services.launcher.Launcher` (real processes, real Zenoh, the FMU plant), lets the
simulated operator play the experiment's scenario (``deploy/scenarios/NAME.yaml``: operator
script, start pose, duration), records every topic into ``DIR/NAME[-baseline].mcap``, then
analyses the recording and merges its section into ``DIR/summary.json``.

``position_tracking`` has no operator: a replay process
(:mod:`services.replay.node`) plays the offline joint trajectory through the
position controller alone, the impedance loop disengaged by the replay setpoints' mode.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from leadthrough.experiments import analysis, pushes
from leadthrough.gains import load_gains
from leadthrough.sandbox import Mode, PlantKind, isolated_deploy
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.common.robot import load_robot
from services.launcher import Child, Launcher, service_argv
from services.operator.core import Scenario, load_scenario, resolve_scenario
from services.replay.core import TRACKING_START_DEG, tracking_trajectory
from services.runtime.options import ServiceOptions

Progress = Callable[[float], None]  # called with the fraction [0, 1] of the run's expected wall time
SETTLE = 0.5  # s of plant time after a replayed trajectory ends
WALL_PER_PLANT = 1.6  # expected wall seconds per plant second in lockstep on a busy 2-core machine
STARTUP_WALL = 5.0  # expected wall seconds to start and stop the services


@dataclass(frozen=True)
class Experiment:
    """One of the paper's experiments: its scenario file and whether it has a baseline variant."""

    name: str
    scenario: str
    title: str
    baseline: bool = False
    tracking: bool = False


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment(
            "position_tracking", "hands_off", "Position tracking of an offline trajectory (Fig. 12)", tracking=True
        ),
        Experiment("singularity", "singularity", "Pushing towards the singularity (Fig. 13-18)", baseline=True),
        Experiment("joint_limit", "joint_limit", "Pushing towards the joint ends (Fig. 19-24)", baseline=True),
        Experiment("stubborn_operator", "stubborn", "A stubborn operator against the safety layer"),
        Experiment("stubborn_hard", "stubborn_hard", "A stubborn operator beyond the motors' capacity (250 N)"),
    )
}


class RunError(RuntimeError):
    """The distributed run did not complete (a service gave up, or it was interrupted)."""


@dataclass
class RunResult:
    """A finished run: its recording, log, plant duration [s], wall time [s] and exit code."""

    mcap: Path
    log: Path
    duration: float
    wall: float
    code: int


@dataclass(frozen=True)
class Setup:
    """How a run goes: ``deploy`` (the deploy file), ``mode`` (lockstep or realtime; None: the
    file's own), ``isolate`` (free router ports, so that runs can go side by side), ``plant``
    (None: the file's own; ``"board"``: the board gateway against the FMU-backed board
    emulator), ``progress`` (told the fraction of the expected wall time done) and ``verbose``
    (the children's output on the console instead of in the run's log)."""

    deploy: Path | str = DEFAULT_DEPLOY
    mode: Mode | None = None
    isolate: bool = False
    plant: PlantKind | None = None
    progress: Progress | None = None
    verbose: bool = False

    def deploy_copy(self, work: Path) -> Path:
        """The run's copy of the deploy file, in ``work`` (:func:`~leadthrough.sandbox.isolated_deploy`)."""
        return isolated_deploy(self.deploy, work, mode=self.mode, isolate=self.isolate, plant=self.plant)


DEFAULT_SETUP = Setup()  # the deploy file as it is, quiet, without progress


# ---------------------------------------------------------------------- processes
@contextlib.contextmanager
def _child_output(log: Path) -> Iterator[None]:
    """Send this process's fd 1 and 2 (and so every child's output) to ``log`` meanwhile."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(log, "ab") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
    try:
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])


def run_system(
    deploy_path: Path,
    opts: ServiceOptions,
    log: Path,
    extra: list[tuple[str, list[str]]] | None = None,
    progress: Progress | None = None,
    verbose: bool = False,
) -> RunResult:
    """Run the deploy's hosts until the plant finishes ``opts.duration``; children log to ``log``.

    ``extra`` adds (name, argv) processes on the position controller's host, started just
    before the plant and stopped with the rest. Raises :class:`RunError` unless the plant
    finished its run.
    """
    deploy = load_deploy(deploy_path)
    # the plant waits for the run's own processes too (a replay joining late would miss ticks)
    opts = dataclasses.replace(opts, expect=tuple(name for name, _ in extra or []))
    ln = Launcher(deploy, None, opts, quiet=not verbose)
    host = deploy.deploy.host_of("position")
    at = next((i for i, c in enumerate(ln.services) if c.name == "plant"), len(ln.services))
    for name, argv in extra or []:
        ln.services.insert(at, Child(name, host, argv))
    log.parent.mkdir(parents=True, exist_ok=True)
    log.write_text("")
    expected = STARTUP_WALL + WALL_PER_PLANT * opts.duration
    t0 = time.monotonic()
    stop = threading.Event()

    def _tick() -> None:
        while not stop.wait(0.25):
            if progress is not None:
                progress(min((time.monotonic() - t0) / expected, 0.99))

    ticker = threading.Thread(target=_tick, daemon=True)
    ticker.start()
    try:
        with contextlib.nullcontext() if verbose else _child_output(log):
            code = ln.run()
    finally:
        stop.set()
        ticker.join()
    finished = any(c.name == "plant" and 0 in c.history for c in ln.services)
    wall = time.monotonic() - t0
    if progress is not None:
        progress(1.0)
    if code != 0 or not finished:
        raise RunError(f"run did not complete (launcher exit {code}); see {log}")
    assert opts.record is not None
    return RunResult(Path(opts.record), log, opts.duration, wall, code)


# ---------------------------------------------------------------------- experiments
def _q0_rad(deg: tuple[float, float] | None) -> tuple[float, float] | None:
    return None if deg is None else (math.radians(deg[0]), math.radians(deg[1]))


def run_file_stem(name: str, supervisor: bool) -> str:
    """``NAME`` or ``NAME-baseline``."""
    return name if supervisor else f"{name}-baseline"


@dataclass
class Planned:
    """A run ready to start: its deploy copy, run options and extra processes."""

    name: str
    stem: str
    supervisor: bool
    deploy: Path
    opts: ServiceOptions
    extra: list[tuple[str, list[str]]]
    log: Path


def plan_experiment(
    name: str, out: Path | str, supervisor: bool = True, setup: Setup = DEFAULT_SETUP, max_force: float | None = None
) -> Planned:
    """Everything experiment ``name`` needs to run, with its files in ``out`` (``max_force``
    [N]: the operator pushes at most this, in a copy of the scenario)."""
    if name not in EXPERIMENTS:
        raise KeyError(f"unknown experiment {name!r}; experiments are {', '.join(EXPERIMENTS)}")
    exp = EXPERIMENTS[name]
    out = Path(out)
    work = out / ".run"
    stem = run_file_stem(name, supervisor or not exp.baseline)
    deploy_copy = setup.deploy_copy(work)
    loaded = load_deploy(deploy_copy)
    sc_path = resolve_scenario(exp.scenario)
    sc = load_scenario(sc_path)
    if max_force is not None:
        sc = sc.model_copy(update={"max_force": max_force})
        Scenario.model_validate(sc.model_dump())  # the same bounds as the file's
        sc_path = work / f"{stem}-scenario.yaml"
        sc_path.write_text(yaml.safe_dump(sc.model_dump(mode="json", exclude_defaults=True), sort_keys=False))
    extra: list[tuple[str, list[str]]] = []
    q0 = _q0_rad(sc.q0_deg)
    duration = sc.duration or 10.0
    if exp.tracking:
        traj = tracking_trajectory(1.0 / loaded.deploy.rates.plant)
        tpath = traj.save(work / f"{stem}-trajectory.json")
        extra.append(("replay", replay_argv(deploy_copy, loaded.deploy.host_of("position"), tpath)))
        q0 = _q0_rad(TRACKING_START_DEG)
        duration = traj.t_end + SETTLE
    opts = ServiceOptions(
        duration=duration,
        record=str(out / f"{stem}.mcap"),
        scenario=str(sc_path),
        seed=0,
        q0=q0,
        supervisor=supervisor,
        state_dir=str(work / "state"),
    )
    return Planned(name, stem, supervisor, deploy_copy, opts, extra, out / f"{stem}.log")


def run_planned(p: Planned, progress: Progress | None = None, verbose: bool = False) -> RunResult:
    """Run a planned experiment on the distributed system."""
    return run_system(p.deploy, p.opts, p.log, p.extra, progress, verbose)


def run_experiment(
    name: str,
    out: Path | str,
    supervisor: bool = True,
    mode: Mode | None = None,
    deploy: Path | str = DEFAULT_DEPLOY,
    isolate: bool = False,
    progress: Progress | None = None,
    verbose: bool = False,
    plant: PlantKind | None = None,
    max_force: float | None = None,
) -> tuple[dict[str, Any], RunResult]:
    """Run experiment ``name``, merge its section into ``out/summary.json``; return (section, run).

    ``mode``, ``deploy``, ``isolate``, ``progress``, ``verbose``, ``plant``: as in :class:`Setup`."""
    setup = Setup(deploy, mode, isolate, plant, progress, verbose)
    p = plan_experiment(name, out, supervisor, setup, max_force)
    res = run_planned(p, progress, verbose)
    section = analyse(name, res.mcap, p.deploy, supervisor)
    section["wall_s"] = round(res.wall, 1)
    merge_summary(Path(out) / "summary.json", summary_section(name, section, supervisor))
    return section, res


def replay_argv(deploy_path: Path, host: str, trajectory: Path, speed: float = 1.0) -> list[str]:
    """Command line of the replay service for one run."""
    opts = ServiceOptions(trajectory=str(trajectory), speed=speed)
    return [*service_argv("replay", deploy_path, host), *opts.to_args()]


def analyse(
    name: str, mcap: Path, deploy_path: Path | str, supervisor: bool = True, run: analysis.Recording | None = None
) -> dict[str, Any]:
    """The figures of merit of experiment ``name`` from its recording (``run``: already loaded)."""
    loaded = load_deploy(deploy_path)
    gains = load_gains(loaded.gains_path)
    data = run if run is not None else analysis.load_recording(mcap)
    out: dict[str, Any]
    if name == "position_tracking":
        out = analysis.tracking_metrics(data)
    elif name == "singularity":
        out = analysis.singularity_metrics(data, gains.supervisor)
        links = load_robot(loaded.robot_path).links
        out["pushes"] = pushes.accounting(pushes.pushes(data, gains.supervisor, (links[0].length, links[1].length)))
    elif name == "joint_limit":
        out = analysis.joint_limit_metrics(data, gains.supervisor)
    elif name in ("stubborn_operator", "stubborn_hard"):
        ranges = [(j.range_deg[0], j.range_deg[1]) for j in load_robot(loaded.robot_path).joints]
        kappa_low = gains.supervisor.kappa_bands()[0]
        out = analysis.stubborn_metrics(data, gains.impedance.safety.kappa_min, kappa_low, ranges)
    else:
        raise KeyError(name)
    out["watchdog_events"] = sum(1 for e in data.events if e.get("kind") == "watchdog")
    out.setdefault("safety_stops", analysis.safety_stops(data))
    out["deadline_misses"] = data.deadline_misses
    out["mode"] = loaded.deploy.mode
    if name != "position_tracking":
        out.update(analysis.chain_figures(data))
    return out


#: Guiding cycles that may run on stale setpoints before an experiment fails [-].
STALE_LIMIT = 0.01


def stale_failure(metrics: dict[str, Any]) -> str | None:
    """The line saying why an experiment failed on stale setpoints, or None."""
    f = metrics.get("stale_setpoint_fraction")
    if f is None or f <= STALE_LIMIT:
        return None
    return (
        f"{100 * f:.1f} % of the guiding cycles ran on stale setpoints (limit {100 * STALE_LIMIT:.0f} %): "
        f"the hand chain did not keep up (chain lag p50/p99 {metrics.get('chain_lag_ms')} ms)"
    )


def summary_section(name: str, metrics: dict[str, Any], supervisor: bool) -> dict[str, Any]:
    """``{name: metrics}``, or ``{name: {"supervised"|"baseline": metrics}}`` for experiments with a baseline."""
    exp = EXPERIMENTS.get(name)
    if exp is not None and exp.baseline:
        return {name: {"supervised" if supervisor else "baseline": metrics}}
    return {name: metrics}


def merge_sections(summary: dict[str, Any], section: dict[str, Any]) -> dict[str, Any]:
    """``summary`` with ``section`` merged in: a supervised/baseline pair is merged per variant."""
    out = dict(summary)
    for key, value in section.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and set(value) <= {"supervised", "baseline"}:
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def merge_summary(path: Path, section: dict[str, Any]) -> dict[str, Any]:
    """Merge ``section`` into the JSON file at ``path`` (:func:`merge_sections`) and write it back."""
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        data = {}
    data = merge_sections(data, section)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")
    return data


def cli(args: Any) -> int:
    """``leadthrough experiment``."""
    try:
        section, res = run_experiment(
            args.name,
            args.out,
            supervisor=args.supervisor == "on",
            mode=args.mode,
            deploy=args.deploy or DEFAULT_DEPLOY,
            isolate=args.isolate,
            verbose=args.verbose,
            plant=getattr(args, "plant", None),
            max_force=getattr(args, "max_force", None),
        )
    except RunError as exc:
        print(f"experiment {args.name}: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(summary_section(args.name, section, args.supervisor == "on"), indent=2))
    print(f"recording {res.mcap}, log {res.log}, {res.duration:.1f} s plant time in {res.wall:.1f} s", file=sys.stderr)
    if not getattr(args, "no_report", False):  # drawn by the CLI: leadthrough.report.build.write_figures
        args.figures = (res.mcap, args.name.replace("_", " "), section, args.supervisor == "on", None)
    why = stale_failure(section)
    if why is not None:
        print(f"experiment {args.name}: FAIL: {why}", file=sys.stderr)
        return 1
    return 0
