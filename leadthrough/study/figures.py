"""The study's figures: crossing rate against approach speed per strategy, and the peak hand force."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from leadthrough.study.simulate import RunOutcome

COLOURS = {"baseline": "tab:red", "paper": "tab:blue", "predictive": "tab:green", "repulsive": "tab:orange"}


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
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
