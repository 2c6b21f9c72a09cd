"""The study's figures: crossing rate against approach speed per strategy, the peak hand force,
the continuous outcomes (closest approach, work) against approach speed, and the operator
model's sensitivity. :func:`write_all` writes every one of them under :data:`FIGURE_FILES`."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from leadthrough.study.results import MAIN, SPEED_BINS, group_of
from leadthrough.study.simulate import RunOutcome

COLOURS = {
    "baseline": "tab:red",
    "layer": "tab:pink",
    "paper": "tab:blue",
    "paper-nolayer": "tab:cyan",
    "predictive": "tab:green",
    "predictive-nolayer": "tab:olive",
    "repulsive": "tab:orange",
}
#: the figures' file names in a study's folder (what report.md links), by what they show
FIGURE_FILES = {
    "crossing rate against approach speed": "crossing-rate.png",
    "peak hand force": "peak-force.png",
    "closest approach and work against approach speed": "outcomes.png",
    "sensitivity of the operator model": "sensitivity.png",
}


def crossing_figure(results: dict[str, Any], path: Path, key: str = "by_speed_reactive") -> Path:
    """Crossing rate (with its Wilson 95 % interval) per approach-speed bin, one line per strategy."""
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for name, d in results["strategies"].items():
        bins = [b for b in d[key] if b["runs"]]
        x = [0.5 * (b["speed"][0] + b["speed"][1]) for b in bins]
        y = [b["crossing_rate"] for b in bins]
        lo = [b["crossing_rate"] - b["ci95"][0] for b in bins]
        hi = [b["ci95"][1] - b["crossing_rate"] for b in bins]
        ax.errorbar(x, y, yerr=[lo, hi], marker="o", capsize=3, label=name, color=COLOURS.get(name))
    who = "reactive operators" if key == "by_speed_reactive" else "all operators"
    ax.set_xlabel("hand approach speed [m/s]")
    ax.set_ylabel("crossing rate (κ below the lower band or a joint past its zone end)")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title(f"Crossing rate against approach speed, {who} (95 % Wilson intervals)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def peak_force_figure(outcomes: Sequence[RunOutcome], path: Path) -> Path:
    """Distributions of the peak hand force per strategy (reactive and stubborn operators side by side)."""
    names = list(dict.fromkeys(r.strategy for r in outcomes))
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 4.0), sharey=True)
    for ax, behaviour in zip(axes, ("reactive", "stubborn"), strict=True):
        data = [[r.peak_force for r in outcomes if r.strategy == n and r.behaviour == behaviour] for n in names]
        keep = [(n, d) for n, d in zip(names, data, strict=True) if d]
        if keep:
            parts = ax.violinplot([d for _, d in keep], showmedians=True)
            for body, (n, _) in zip(parts["bodies"], keep, strict=True):
                body.set_facecolor(COLOURS.get(n, "grey"))
            ax.set_xticks(range(1, len(keep) + 1), [n for n, _ in keep])
        ax.set_title(f"{behaviour} operators", fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    axes[0].set_ylabel("peak hand force [N]")
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _binned_median(x: np.ndarray[Any, Any], y: np.ndarray[Any, Any]) -> tuple[list[float], list[float]]:
    """Median of ``y`` per approach-speed bin (:data:`SPEED_BINS`) at the bins' centres, empty bins left out."""
    xs, ys = [], []
    for a, b in itertools.pairwise(SPEED_BINS):
        sel = (x >= a) & ((x < b) | ((b == SPEED_BINS[-1]) & (x == b))) & np.isfinite(y)
        if sel.any():
            xs.append(0.5 * (a + b))
            ys.append(float(np.median(y[sel])))
    return xs, ys


def outcomes_figure(outcomes: Sequence[RunOutcome], path: Path) -> Path:
    """Closest approach to full reach [mm] (singularity pushes) and the operator's work [J] (every
    push) against approach speed, per strategy, main group: each run a dot, the bins' medians a line."""
    main = [r for r in outcomes if group_of(r) == MAIN]
    names = list(dict.fromkeys(r.strategy for r in main))
    panels = (
        ("reach_mm", "singularity", "closest approach to full reach [mm] (singularity pushes)"),
        ("work_j", None, "operator's work on the arm [J] (every push)"),
    )
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.2))
    for ax, (attr, experiment, label) in zip(axes, panels, strict=True):
        for n in names:
            sel = [r for r in main if r.strategy == n and (experiment is None or r.experiment == experiment)]
            x = np.array([r.speed for r in sel], dtype=float)
            y = np.array([float(getattr(r, attr)) for r in sel], dtype=float)
            c = COLOURS.get(n)
            ax.scatter(x, y, s=6, alpha=0.3, color=c)
            bx, by = _binned_median(x, y)
            ax.plot(bx, by, marker="o", color=c, label=n)
        ax.set_xlabel("hand approach speed [m/s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Continuous outcomes against approach speed (dots: runs; lines: medians per speed bin)", fontsize=10)
    return _save(fig, path)


def sensitivity_figure(doc: dict[str, Any], path: Path) -> Path:
    """One panel per operator-model parameter: the reactive crossing rate (Wilson 95 %) at each
    factor (0.5, 1, 1.5 of the parameter), per strategy (``doc["sensitivity"]``)."""
    sens = doc.get("sensitivity") or {}
    params = list(sens) or ["(no sensitivity runs)"]
    fig, axes = plt.subplots(1, len(params), figsize=(3.6 * len(params), 3.8), sharey=True, squeeze=False)
    for ax, p in zip(axes[0], params, strict=True):
        by_f = sens.get(p, {})
        names = list(dict.fromkeys(n for f in by_f.values() for n in f))
        for k, n in enumerate(names):
            dodge = 0.02 * (k - (len(names) - 1) / 2)  # strategies side by side at each factor
            pts = [
                (float(f) + dodge, e[n])
                for f, e in by_f.items()
                if n in e and e[n]["reactive_crossing_rate"] is not None
            ]
            rate = [e["reactive_crossing_rate"] for _, e in pts]
            lo = [e["reactive_crossing_rate"] - e["ci95"][0] for _, e in pts]
            hi = [e["ci95"][1] - e["reactive_crossing_rate"] for _, e in pts]
            ax.errorbar([f for f, _ in pts], rate, yerr=[lo, hi], marker="o", capsize=3, label=n, color=COLOURS.get(n))
        ax.set_title(p, fontsize=10)
        ax.set_xlabel("factor on the parameter")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("reactive crossing rate")
    if sens:
        axes[0][0].legend(fontsize=8)
    return _save(fig, path)


def write_all(doc: dict[str, Any], outcomes: Sequence[RunOutcome], out: Path) -> list[Path]:
    """Every figure of the study into ``out`` under :data:`FIGURE_FILES`'s names (the sensitivity
    figure only when the document has sensitivity runs)."""
    main = [r for r in outcomes if group_of(r) == MAIN]
    f = list(FIGURE_FILES.values())
    paths = [
        crossing_figure(doc, out / f[0]),
        peak_force_figure(main, out / f[1]),
        outcomes_figure(outcomes, out / f[2]),
    ]
    if doc.get("sensitivity"):
        paths.append(sensitivity_figure(doc, out / f[3]))
    return paths
