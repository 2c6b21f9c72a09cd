"""Build a run's report: PNG figures like the paper's and an ``index.md`` that ties them together.

``leadthrough report RUN.mcap --out DIR`` reads the recording, decides from it what kind of run
it was (a replayed trajectory, or hand guiding) and draws:

* guiding: operator force, end-effector position, joint angles with critical zones and ranges,
  dexterity with the fuzzy bands, Cartesian and joint damping, and the path over the dexterity
  map with the singular locus and the joint-limit boundaries;
* replay: desired and actual joint angles with the tracking error (and, given the taught run
  with ``--reference``, the taught against the replayed tool path).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from leadthrough.experiments import analysis
from leadthrough.gains import Gains, load_gains
from leadthrough.report import figures
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.common.robot import RobotConfig, load_robot

CAPTIONS = {
    "force": "External force exerted by the operator, as the sensor service reports it (paper Fig. 13 / 19).",
    "position": "End-effector position; dotted: the operator's hand while gripping (paper Fig. 14 / 20).",
    "joints": "Joint angles with the critical zones (shaded) and the joint ranges (dashed) (paper Fig. 15 / 21).",
    "kappa": "Dexterity with the singularity supervisor's critical zone and the safety floor (paper Fig. 16 / 22).",
    "damping": "Cartesian damping B_c and joint damping B_j the supervisors command (paper Fig. 17 / 23).",
    "workspace": "The path over the dexterity map (paper Fig. 4) with the singular locus, the joint ends and "
    "zones; numbers mark the zone entries (paper Fig. 18 / 24).",
    "tracking": "Desired and actual joint angles through the position controller alone, and the error (paper Fig. 12).",
    "path": "Taught and replayed tool path, and the path error.",
    "supervisor": "The fuzzy supervisors: membership functions of each rule base over its input, and the damping "
    "they output, B_c(kappa) and B_j(theta) (paper Fig. 5-9).",
    "overlay": "Supervised and baseline runs of the same scenario on one axis.",
}


@dataclass
class Report:
    """What :func:`make_report` wrote: the figures by name and the index file."""

    out: Path
    figures: dict[str, Path] = field(default_factory=dict)
    index: Path | None = None
    kind: str = "guiding"


def _config(deploy: Path | str) -> tuple[RobotConfig, Gains]:
    d = load_deploy(deploy)
    return load_robot(d.robot_path), load_gains(d.gains_path)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def metrics_table(metrics: dict[str, Any]) -> list[str]:
    """A markdown table of a metrics dict (nested dicts flattened as ``a.b``)."""
    rows: list[tuple[str, Any]] = []

    def _walk(prefix: str, d: dict[str, Any]) -> None:
        for k, v in d.items():
            if isinstance(v, dict):
                _walk(f"{prefix}{k}.", v)
            else:
                rows.append((f"{prefix}{k}", v))

    _walk("", metrics)
    return ["| figure of merit | value |", "| --- | ---: |", *[f"| {k} | {_fmt(v)} |" for k, v in rows]]


def make_report(
    mcap: Path | str,
    out: Path | str,
    deploy: Path | str = DEFAULT_DEPLOY,
    title: str | None = None,
    metrics: dict[str, Any] | None = None,
    reference: Path | str | None = None,
    run: analysis.Recording | None = None,
    only: tuple[str, ...] | None = None,
    supervised: bool | None = None,
) -> Report:
    """Write the figures and ``index.md`` of the run in ``mcap`` into ``out``.

    ``run`` skips reading the file again; ``reference`` is the taught run of a replay;
    ``only`` limits the figures drawn (by name); ``supervised``: whether the supervisors'
    damping was applied (None: as the impedance service's loop statistics in the recording say).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot, gains = _config(deploy)
    data = run if run is not None else analysis.load_recording(mcap)
    if len(data.t) == 0:
        raise ValueError(f"{mcap}: no plant states recorded")
    rep = Report(out, kind="replay" if bool(data.sp_replay.any()) else "guiding")

    def want(name: str) -> bool:
        return only is None or name in only

    if rep.kind == "replay":
        if want("tracking"):
            rep.figures["tracking"] = figures.tracking_figure(data, out / "tracking.png")
        if reference is not None and want("path"):
            from leadthrough.experiments.teach import path_errors, taught_path

            traj, tt, ee = taught_path(analysis.load_recording(reference))
            speed = float((metrics or {}).get("speed", 1.0))
            et, err = path_errors(data, traj, tt, ee, speed)
            sel = (data.t >= traj.t0) & (data.t <= traj.t0 + traj.duration / speed)
            rep.figures["path"] = figures.path_compare_figure(ee, data.ee[sel], et, err, out / "path.png")
    else:
        if want("force"):
            rep.figures["force"] = figures.force_figure(data, out / "force.png")
        if want("position"):
            rep.figures["position"] = figures.position_figure(data, out / "position.png")
        if want("joints"):
            rep.figures["joints"] = figures.joints_figure(data, robot, out / "joints.png")
        if want("kappa"):
            rep.figures["kappa"] = figures.kappa_figure(data, gains, out / "kappa.png")
        if want("damping"):
            applied = supervised if supervised is not None else recorded_supervised(Path(mcap))
            rep.figures["damping"] = figures.damping_figure(data, out / "damping.png", applied=applied)
        if want("supervisor"):
            rep.figures["supervisor"] = figures.supervisor_figure(gains, out / "supervisor.png")
    if want("workspace") and rep.kind == "guiding":
        rep.figures["workspace"] = figures.workspace_figure(data, robot, gains, out / "workspace.png")
    rep.index = write_index(rep, data, Path(mcap), title, metrics)
    return rep


def recorded_supervised(mcap: Path) -> bool:
    """Whether the impedance service applied the supervisors' damping in a recorded run (its
    LoopStats say ``extra.supervised``; a recording without it counts as supervised)."""
    from mcap.reader import make_reader

    from services.recorder.mcap_file import finished

    if not finished(mcap):
        return True
    with open(mcap, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = [c.topic for c in summary.channels.values() if c.topic.endswith("/stats/impedance")] if summary else []
        for _, _, message in reader.iter_messages(topics=topics):
            extra = json.loads(message.data).get("extra", {})
            if "supervised" in extra:
                return bool(extra["supervised"])
    return True


def overlay_report(supervised: Path, baseline: Path, out: Path, deploy: Path | str = DEFAULT_DEPLOY) -> Path:
    """The supervised-and-baseline overlay of one experiment's two recordings, into ``out``."""
    robot, gains = _config(deploy)
    return figures.overlay_figure(
        analysis.load_recording(supervised), analysis.load_recording(baseline), gains, robot, out / "overlay.png"
    )


def write_figures(
    mcap: Path,
    deploy: Path | str,
    title: str,
    metrics: dict[str, Any] | None = None,
    supervised: bool | None = None,
    reference: Path | None = None,
) -> Path:
    """The report of a run (figures and ``index.md``) into ``<mcap without .mcap>/``, and the
    supervised-and-baseline overlay there too once both runs of an experiment are beside it;
    returns the index (printed on stderr)."""
    out = mcap.with_suffix("")
    rep = make_report(mcap, out, deploy, title, metrics, reference=reference, supervised=supervised)
    stem = mcap.stem.removesuffix("-baseline")
    sup, base = mcap.with_name(f"{stem}.mcap"), mcap.with_name(f"{stem}-baseline.mcap")
    if sup.is_file() and base.is_file() and sup != base:
        overlay = overlay_report(sup, base, mcap.with_name(stem), deploy)
        print(f"overlay of supervised and baseline: {overlay}", file=sys.stderr)
    print(f"figures: {rep.index}", file=sys.stderr)
    assert rep.index is not None
    return rep.index


def write_index(
    rep: Report, run: analysis.Recording, mcap: Path, title: str | None, metrics: dict[str, Any] | None
) -> Path:
    """``index.md`` of one run's report."""
    ev: dict[str, int] = {}
    for e in run.events:
        if e.get("kind") == "zone_entered":
            z = str(e.get("zone"))
            ev[z] = ev.get(z, 0) + 1
    watchdogs = sum(1 for e in run.events if e.get("kind") == "watchdog")
    lines = [
        f"# {title or mcap.stem}",
        "",
        f"Recording: `{mcap.name}` ({len(run.t)} plant cycles, {run.duration:.2f} s of plant time, "
        f"{'replayed trajectory' if rep.kind == 'replay' else 'hand guiding'}).",
        "",
        f"Zone entries: {', '.join(f'{z} {n}' for z, n in sorted(ev.items())) or 'none'}; "
        f"end-stop contacts: {analysis.rising_edges(run.end_stop)}; minimum kappa: "
        f"{float(run.kappa.min()) if len(run.kappa) else math.nan:.4f}; watchdog events: {watchdogs}.",
        "",
    ]
    if metrics:
        lines += [*metrics_table(metrics), ""]
    for name, p in rep.figures.items():
        lines += [f"![{name}]({p.name})", "", f"*{CAPTIONS.get(name, name)}*", ""]
    path = rep.out / "index.md"
    path.write_text("\n".join(lines))
    return path


def cli(args: Any) -> int:
    """``leadthrough report``."""
    mcap = Path(args.mcap)
    if not mcap.is_file():
        print(f"report: no such file {mcap}", file=sys.stderr)
        return 2
    metrics = None
    if args.summary:
        metrics = json.loads(Path(args.summary).read_text())
    try:
        rep = make_report(mcap, args.out, args.deploy or DEFAULT_DEPLOY, args.title, metrics, args.reference)
    except ValueError as exc:
        print(f"report: {exc}", file=sys.stderr)
        return 1
    for p in rep.figures.values():
        print(p)
    print(rep.index)
    return 0


def peak(values: np.ndarray) -> float:
    """Largest absolute value (0 for an empty array)."""
    return float(np.abs(values).max()) if len(values) else 0.0
