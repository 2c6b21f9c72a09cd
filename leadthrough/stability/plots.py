"""Bode and Nyquist PNGs of the worst case of each loop family (matplotlib, Agg backend)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from leadthrough.stability.check import LoopCase
from leadthrough.stability.margins import frequency_grid, mimo_response, tracked_eigenvalues


def _slug(name: str) -> str:
    return name.replace(" ", "-")


def write_plots(cases: dict[str, LoopCase], out_dir: Path | str) -> list[Path]:
    """Write ``<loop>-bode.png`` and ``<loop>-nyquist.png`` per loop family into ``out_dir``.

    A SISO loop is drawn as is; the 2 x 2 hand loop as its two characteristic loci.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for name, case in cases.items():
        dt = float(case.model.dt)
        w = frequency_grid(dt, 2000, 1e-1)
        g = mimo_response(case.model, w)
        loci = [g[:, 0, 0]] if g.shape[1:] == (1, 1) else list(tracked_eigenvalues(g).T)
        m = case.margins
        title = f"{name}: worst case " + ", ".join(f"{k}={v:.4g}" for k, v in case.case.items())
        fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
        for lw in loci:
            ax1.semilogx(w, 20 * np.log10(np.abs(lw)))
        ax1.axhline(0.0, color="k", lw=0.5)
        ax1.set_ylabel("|L| [dB]")
        for lw in loci:
            ax2.semilogx(w, np.degrees(np.unwrap(np.angle(lw))))
        ax2.axhline(-180.0, color="k", lw=0.5)
        ax2.set_ylabel("arg L [deg]")
        ax2.set_xlabel("ω [rad/s]")
        if math.isfinite(m.crossover):
            for ax in (ax1, ax2):
                ax.axvline(m.crossover, color="r", lw=0.5, ls="--")
        ax1.set_title(
            f"GM {m.gain_margin_db:.1f} dB, PM {m.phase_margin_deg:.1f}°, ω_c {m.crossover:.1f} rad/s, "
            f"delay margin {m.delay_margin * 1e3:.2f} ms, disk α {m.disk_margin:.2f}",
            fontsize=9,
        )
        fig.suptitle(title, fontsize=8)
        fig.tight_layout()
        p = out / f"{_slug(name)}-bode.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

        fig, ax = plt.subplots(figsize=(6, 6))
        for i, lw in enumerate(loci):
            name_i = "L(e^{jωT})" if len(loci) == 1 else f"locus {i + 1}"
            ax.plot(lw.real, lw.imag, label=f"{name_i}, ω > 0")
            ax.plot(lw.real, -lw.imag, ls=":", label="ω < 0")
        ax.plot([-1.0], [0.0], "r+", ms=12)
        theta = np.linspace(0, 2 * np.pi, 200)
        ax.plot(-1 + np.cos(theta), np.sin(theta), color="0.7", lw=0.5)
        ax.set_xlim(-3, 1.5)
        ax.set_ylim(-2.5, 2.5)
        ax.set_aspect("equal")
        ax.set_xlabel("Re L")
        ax.set_ylabel("Im L")
        ax.set_title(f"{name} (zoomed on -1)", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        p = out / f"{_slug(name)}-nyquist.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths
