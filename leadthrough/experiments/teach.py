"""Teach -> replay: record a path while guiding, then have the robot play it back alone.

``leadthrough teach --out path.mcap`` runs the system with the simulated operator guiding the
tool along a scenario (default ``deploy/scenarios/teach.yaml``) and records the run. The taught
path is the measured joint motion while the operator held the handle (enabling switch held).

``leadthrough replay path.mcap [--speed S]`` starts the system again at the taught path's first
pose, with nobody at the handle, and a replay process plays the taught joint path through the
position controller (JointSetpoint mode 'replay': the impedance loop is disengaged). The path
error is the distance between the replayed tool point and the taught one at the same point of
the path (time-aligned, scaled by the speed), rms and max [mm].
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from leadthrough.experiments import analysis
from leadthrough.experiments.harness import (
    DEFAULT_SETUP,
    SETTLE,
    RunError,
    RunResult,
    Setup,
    merge_summary,
    replay_argv,
    run_system,
)
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.operator.core import load_scenario, resolve_scenario
from services.replay.core import TRACKING_HOLD, Trajectory
from services.runtime.options import ServiceOptions

DEFAULT_TEACH = "teach"


def teach(out: Path | str, scenario: str = DEFAULT_TEACH, setup: Setup = DEFAULT_SETUP) -> RunResult:
    """Record a guiding run with ``scenario`` into the MCAP file ``out``."""
    out = Path(out)
    work = out.parent / ".run"
    deploy_copy = setup.deploy_copy(work)
    sc_path = resolve_scenario(scenario)
    sc = load_scenario(sc_path)
    q0 = None if sc.q0_deg is None else (math.radians(sc.q0_deg[0]), math.radians(sc.q0_deg[1]))
    opts = ServiceOptions(
        duration=sc.duration or 10.0,
        record=str(out),
        scenario=str(sc_path),
        q0=q0,
        state_dir=str(work / "state"),
    )
    return run_system(deploy_copy, opts, out.with_suffix(".log"), progress=setup.progress, verbose=setup.verbose)


def taught_path(run: analysis.Recording) -> tuple[Trajectory, np.ndarray, np.ndarray]:
    """(joint trajectory [rad] resampled every 1 ms from the grip to the release, its times [s],
    its tool points [m]) of a taught run."""
    held = np.flatnonzero(run.enabling)
    if len(held) < 2:
        raise ValueError(f"{run.path}: nobody held the handle: no taught path")
    i0, i1 = int(held[0]), int(held[-1])
    t = run.t[i0 : i1 + 1]
    dt = float(np.median(np.diff(run.t))) if len(run.t) > 1 else 0.001
    tt = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    q = np.stack([np.interp(tt, t, run.q[i0 : i1 + 1, j]) for j in range(2)], axis=1)
    ee = np.stack([np.interp(tt, t, run.ee[i0 : i1 + 1, j]) for j in range(2)], axis=1)
    return Trajectory(TRACKING_HOLD, dt, q), tt, ee


def path_errors(
    replayed: analysis.Recording, traj: Trajectory, taught_t: np.ndarray, taught_ee: np.ndarray, speed: float
) -> tuple[np.ndarray, np.ndarray]:
    """(t [s], error [m]) of the replayed tool point against the taught one, over the replay."""
    t = replayed.t
    sel = (t >= traj.t0) & (t <= traj.t0 + traj.duration / speed)
    tau = taught_t[0] + (t[sel] - traj.t0) * speed
    ref = np.stack([np.interp(tau, taught_t, taught_ee[:, j]) for j in range(2)], axis=1)
    err = np.hypot(replayed.ee[sel, 0] - ref[:, 0], replayed.ee[sel, 1] - ref[:, 1])
    return t[sel], err


def replay(
    taught: Path | str, out: Path | str | None = None, speed: float = 1.0, setup: Setup = DEFAULT_SETUP
) -> tuple[dict[str, Any], RunResult]:
    """Play the taught path of ``taught`` back; return (the replay summary, the run)."""
    if not speed > 0:
        raise ValueError("speed must be positive")
    taught = Path(taught)
    out_path = Path(out) if out is not None else taught.with_name(f"{taught.stem}-replay.mcap")
    work = out_path.parent / ".run"
    src = analysis.load_recording(taught)
    traj, tt, ee = taught_path(src)
    deploy_copy = setup.deploy_copy(work)
    loaded = load_deploy(deploy_copy)
    tpath = traj.save(work / f"{out_path.stem}-trajectory.json")
    first = traj.q[0]
    opts = ServiceOptions(
        duration=traj.t0 + traj.duration / speed + SETTLE,
        record=str(out_path),
        scenario=str(resolve_scenario("hands_off")),
        q0=(float(first[0]), float(first[1])),
        state_dir=str(work / "state"),
    )
    argv = replay_argv(deploy_copy, loaded.deploy.host_of("position"), tpath, speed)
    log = out_path.with_suffix(".log")
    res = run_system(deploy_copy, opts, log, [("replay", argv)], setup.progress, setup.verbose)
    rep = analysis.load_recording(res.mcap)
    _, err = path_errors(rep, traj, tt, ee, speed)
    length = float(np.hypot(*np.diff(ee, axis=0).T).sum())
    section = {
        "path_rms_error_mm": round(float(np.sqrt((err**2).mean())) * 1000.0, 4) if len(err) else math.nan,
        "path_max_error_mm": round(float(err.max()) * 1000.0, 4) if len(err) else math.nan,
        "speed": speed,
        "taught_duration_s": round(traj.duration, 3),
        "taught_length_m": round(length, 4),
        "samples": len(err),
        "tracking": analysis.tracking_metrics(rep),
        "wall_s": round(res.wall, 1),
    }
    return section, res


def _setup(args: Any) -> Setup:
    """The :class:`Setup` of ``leadthrough teach`` and ``replay``'s options."""
    return Setup(args.deploy or DEFAULT_DEPLOY, args.mode, args.isolate, verbose=args.verbose)


def teach_cli(args: Any) -> int:
    """``leadthrough teach``."""
    from services.operator.core import check_scenario

    check_scenario(args.scenario)  # fail fast (ConfigError: one line) before starting anything
    try:
        res = teach(args.out, args.scenario, _setup(args))
    except RunError as exc:
        print(f"teach: {exc}", file=sys.stderr)
        return 1
    traj, _, ee = taught_path(analysis.load_recording(res.mcap))
    length = float(np.hypot(*np.diff(ee, axis=0).T).sum())
    print(f"taught path: {traj.duration:.2f} s, {length:.3f} m, recorded in {res.mcap} (log {res.log})")
    if not getattr(args, "no_report", False):
        args.figures = (res.mcap, "Teaching a path", None, None, None)  # drawn by the CLI (write_figures)
    return 0


def replay_cli(args: Any) -> int:
    """``leadthrough replay``."""
    if not Path(args.path).is_file():
        print(f"replay: no such file {args.path} (the taught run's MCAP, from `leadthrough teach`)", file=sys.stderr)
        return 2
    try:
        section, res = replay(args.path, args.out, args.speed, _setup(args))
    except (RunError, ValueError, OSError) as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 1
    if args.summary:
        merge_summary(Path(args.summary), {"replay": section})
    print(json.dumps({"replay": section}, indent=2))
    print(f"replay recorded in {res.mcap} (log {res.log})", file=sys.stderr)
    if not getattr(args, "no_report", False):
        args.figures = (res.mcap, "Replaying the taught path", section, None, Path(args.path))  # drawn by the CLI
    return 0
