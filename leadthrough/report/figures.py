"""The report's figures, drawn like the paper's (matplotlib, Agg backend, no pyplot state).

Every function takes a :class:`~leadthrough.experiments.analysis.Recording`, the robot and gains, and
writes one PNG; they use ``matplotlib.figure.Figure`` directly, so they are safe to call from a
worker thread.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from leadthrough.experiments.analysis import FloatArray, Recording, fk_points, reference_at_states, tracking_errors
from leadthrough.gains import Gains
from services.common.robot import RobotConfig

DPI = 90
ZONE_COLOR = "#f4b183"
RANGE_COLOR = "#c00000"


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")  # the legends sit outside the axes: keep them in
    return path


def _legend(ax: Axes, below: bool = False, ncol: int = 1) -> None:
    """The axes' legend outside the plotting area (right of it, or ``below``), so it never
    hides data."""
    if below:
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=ncol, frameon=False)
    else:
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False)


def _rel(run: Recording, t: FloatArray) -> FloatArray:
    """Times relative to the run's first plant state [s]."""
    return t - (run.t[0] if len(run.t) else 0.0)


def _mark_events(ax: Axes, run: Recording, zones: tuple[str, ...]) -> None:
    """Number the supervisor's zone entries on a time axis (paper Fig. 16, 17, 23)."""
    n = 0
    for e in run.events:
        if e.get("kind") == "zone_entered" and e.get("zone") in zones:
            n += 1
            t = float(e["time"]) - (run.t[0] if len(run.t) else 0.0)
            ax.axvline(t, color="0.6", lw=0.8, ls=":")
            ax.annotate(str(n), (t, 1.0), xycoords=("data", "axes fraction"), ha="center", va="bottom", fontsize=8)


def _time_figure(path: Path, title: str, ylabel: str, draw: Callable[[Axes], None]) -> Path:
    """One 7 x 3 in time plot: ``draw`` puts the curves on the axes, then the time axis
    [s], ``ylabel``, ``title``, the grid and the legend."""
    fig = Figure(figsize=(7.0, 3.0))
    ax = fig.add_subplot()
    draw(ax)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    _legend(ax)
    return _save(fig, path)


def force_figure(run: Recording, path: Path) -> Path:
    """Operator force measured by the sensor service (paper Fig. 13 / 19)."""

    def draw(ax: Axes) -> None:
        t = _rel(run, run.tf)
        ax.plot(t, run.force[:, 0], lw=1.0, label="$F_x$")
        ax.plot(t, run.force[:, 1], lw=1.0, label="$F_y$")
        contact = np.hypot(run.contact[:, 0], run.contact[:, 1])
        ax.plot(_rel(run, run.t), contact, "k--", lw=0.7, label="|hand force| (truth)")

    return _time_figure(path, "External force exerted by the operator", "force [N]", draw)


def position_figure(run: Recording, path: Path) -> Path:
    """End-effector position over time, with the hand anchor (paper Fig. 14 / 20)."""

    def draw(ax: Axes) -> None:
        t = _rel(run, run.t)
        ax.plot(t, run.ee[:, 0], lw=1.2, label="x")
        ax.plot(t, run.ee[:, 1], lw=1.2, label="y")
        if len(run.th):
            th = _rel(run, run.th)
            hold = np.where(run.engaged, 1.0, np.nan)
            ax.plot(th, run.anchor[:, 0] * hold, "C0:", lw=0.8, label="hand x")
            ax.plot(th, run.anchor[:, 1] * hold, "C1:", lw=0.8, label="hand y")

    return _time_figure(path, "End-effector position", "position [m]", draw)


def joints_figure(run: Recording, robot: RobotConfig, path: Path) -> Path:
    """Joint angles with the critical zones shaded and the ranges drawn (paper Fig. 15 / 21)."""
    fig = Figure(figsize=(7.0, 4.6))
    t = _rel(run, run.t)
    for i in range(2):
        ax = fig.add_subplot(2, 1, i + 1)
        j = robot.joints[i]
        lo, hi = j.range_deg
        zlo, zhi = j.critical_deg
        ax.axhspan(zhi, hi, color=ZONE_COLOR, alpha=0.5, lw=0)
        ax.axhspan(lo, zlo, color=ZONE_COLOR, alpha=0.5, lw=0, label="critical zone")
        ax.axhline(hi, color=RANGE_COLOR, lw=0.8, ls="--", label="joint range")
        ax.axhline(lo, color=RANGE_COLOR, lw=0.8, ls="--")
        ax.plot(t, np.degrees(run.q[:, i]), "k", lw=1.2, label=f"$\\theta_{i + 1}$")
        ax.set_ylabel(f"joint {i + 1} [deg]")
        ax.set_ylim(lo - 12, hi + 12)
        ax.grid(alpha=0.3)
        _mark_events(ax, run, (f"joint{i + 1}",))
        if i == 0:
            _legend(ax)
    ax.set_xlabel("time [s]")
    return _save(fig, path)


def kappa_figure(run: Recording, gains: Gains, path: Path) -> Path:
    """Dexterity with the fuzzy bands and the safety floor (paper Fig. 16 / 22)."""
    low, high = gains.supervisor.kappa_bands()
    fig = Figure(figsize=(7.0, 3.0))
    ax = fig.add_subplot()
    ax.axhspan(low, high, color=ZONE_COLOR, alpha=0.5, lw=0, label=f"critical zone ({low:g}-{high:g})")
    ax.axhline(gains.impedance.safety.kappa_min, color=RANGE_COLOR, lw=0.8, ls="--", label="safety $\\kappa_{min}$")
    ax.plot(_rel(run, run.td), run.kappa, "k", lw=1.2, label="$\\kappa$")
    ax.set_ylim(0.0, max(0.45, float(run.kappa.max()) * 1.05 if len(run.kappa) else 0.45))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("dexterity $\\kappa$ [-]")
    ax.set_title("Dexterity")
    ax.grid(alpha=0.3)
    _mark_events(ax, run, ("singularity",))
    _legend(ax)
    return _save(fig, path)


def damping_figure(run: Recording, path: Path, applied: bool = True) -> Path:
    """Cartesian damping B_c and joint damping B_j over time (paper Fig. 17 / 23).

    ``applied`` False (the baseline): the supervisors still compute the damping but the
    impedance law does not use it, so it is drawn dashed and grey and labelled as such."""
    fig = Figure(figsize=(7.0, 4.2))
    t = _rel(run, run.td)
    note = "" if applied else " — computed, NOT applied (baseline)"
    style: dict[str, Any] = {"lw": 1.2} if applied else {"lw": 1.0, "ls": "--", "alpha": 0.8}
    ax = fig.add_subplot(2, 1, 1)
    ax.plot(t, run.b_c, "C3" if applied else "0.45", label="$B_c$" + ("" if applied else " (not applied)"), **style)
    ax.set_ylabel("$B_c$ [N s/m]")
    ax.set_title("Cartesian damping (singularity supervisor)" + note)
    ax.grid(alpha=0.3)
    _mark_events(ax, run, ("singularity",))
    if not applied:
        _legend(ax)
    ax = fig.add_subplot(2, 1, 2)
    tail = "" if applied else " (not applied)"
    ax.plot(t, run.b_j[:, 0], "C0" if applied else "0.35", label="$B_{j,1}$" + tail, **style)
    ax.plot(t, run.b_j[:, 1], "C2" if applied else "0.6", label="$B_{j,2}$" + tail, **style)
    ax.set_ylabel("$B_j$ [N m s/rad]")
    ax.set_xlabel("time [s]")
    ax.set_title("Joint damping (joint-limit supervisor)" + note)
    ax.grid(alpha=0.3)
    _legend(ax)
    _mark_events(ax, run, ("joint1", "joint2"))
    return _save(fig, path)


def supervisor_figure(gains: Gains, path: Path) -> Path:
    """The supervisors themselves: each rule base's membership functions over its input, and
    what it outputs, B_c(κ) and B_j(θ_i) (paper Fig. 5-9), with the joint ranges' ends."""
    sup = gains.supervisor
    bases = [("singularity", "dexterity $\\kappa$ [-]", sup.singularity, "$B_c$ [N s/m]")]
    bases += [
        (f"joint {i + 1}", f"$\\theta_{i + 1}$ [deg]", rb, f"$B_{{j,{i + 1}}}$ [N m s/rad]")
        for i, rb in enumerate(sup.joints)
    ]
    fig = Figure(figsize=(4.0 * len(bases), 5.2), layout="constrained")
    axes = fig.subplots(2, len(bases), sharex="col")
    for k, (name, xlabel, rb, ylabel) in enumerate(bases):
        pts = [p for mf in rb.sets.values() for p in mf.points]
        lo, hi = min(pts), max(pts)
        pad = 0.25 * (hi - lo) if name != "singularity" else 0.0
        xs = np.linspace(
            0.0 if name == "singularity" else lo - pad, max(hi * 2.5, 0.3) if name == "singularity" else hi + pad, 600
        )
        top, bottom = axes[0][k], axes[1][k]
        for label, mf in rb.sets.items():
            top.plot(xs, [mf(float(x)) for x in xs], lw=1.4, label=label)
        top.set_ylim(-0.05, 1.1)
        top.set_ylabel("membership [-]")
        top.set_title(f"{name} supervisor: sets")
        top.grid(alpha=0.3)
        _legend(top, below=False)
        f = rb.compile()
        ys = np.array([f(float(x)) for x in xs])
        bottom.plot(xs, ys, "k", lw=1.6, label="output")
        ramp = (ys > 1e-9) & (ys < rb.gain * (1 - 1e-9))  # where the damping rises: the critical zone
        bottom.fill_between(
            xs,
            0,
            1,
            where=ramp,
            transform=bottom.get_xaxis_transform(),
            color=ZONE_COLOR,
            alpha=0.5,
            lw=0,
            label="critical zone",
        )
        if name != "singularity":
            for k_end, edge in enumerate((lo, hi)):
                bottom.axvline(edge, color=RANGE_COLOR, lw=0.8, ls="--", label="joint range" if k_end == 0 else None)
        bottom.set_xlabel(xlabel)
        bottom.set_ylabel(ylabel)
        bottom.set_title(f"{name} supervisor: output (gain {rb.gain:g})")
        bottom.grid(alpha=0.3)
        _legend(bottom, below=False)
    return _save(fig, path)


def overlay_figure(supervised: Recording, baseline: Recording, gains: Gains, robot: RobotConfig, path: Path) -> Path:
    """Supervised and baseline runs of one experiment on the same axes: κ with the critical
    zone and the safety floor, and both joint angles against their ranges."""
    low, high = gains.supervisor.kappa_bands()
    fig = Figure(figsize=(8.0, 6.4), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    ax = axes[0]
    ax.axhspan(low, high, color=ZONE_COLOR, alpha=0.5, lw=0, label="critical zone")
    ax.axhline(gains.impedance.safety.kappa_min, color=RANGE_COLOR, lw=0.8, ls="--", label="safety $\\kappa_{min}$")
    ax.plot(_rel(supervised, supervised.td), supervised.kappa, "k", lw=1.2, label="supervised")
    ax.plot(_rel(baseline, baseline.td), baseline.kappa, "C3", lw=1.0, ls="--", label="baseline")
    ax.set_ylabel("$\\kappa$ [-]")
    ax.set_ylim(0.0, 0.45)
    ax.grid(alpha=0.3)
    _legend(ax)
    for i in range(2):
        ax = axes[i + 1]
        lo, hi = robot.joints[i].range_deg
        zlo, zhi = robot.joints[i].critical_deg
        ax.axhspan(zhi, hi, color=ZONE_COLOR, alpha=0.5, lw=0)
        ax.axhspan(lo, zlo, color=ZONE_COLOR, alpha=0.5, lw=0, label="critical zone")
        ax.axhline(hi, color=RANGE_COLOR, lw=0.8, ls="--", label="joint range")
        ax.axhline(lo, color=RANGE_COLOR, lw=0.8, ls="--")
        ax.plot(_rel(supervised, supervised.t), np.degrees(supervised.q[:, i]), "k", lw=1.2, label="supervised")
        ax.plot(_rel(baseline, baseline.t), np.degrees(baseline.q[:, i]), "C3", lw=1.0, ls="--", label="baseline")
        ax.set_ylabel(f"joint {i + 1} [deg]")
        ax.set_ylim(lo - 12, hi + 12)
        ax.grid(alpha=0.3)
        _legend(ax)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Supervised and baseline runs of the same scenario")
    return _save(fig, path)


def _arc(robot: RobotConfig, q1: FloatArray, q2: FloatArray) -> FloatArray:
    return fk_points(np.stack([np.radians(q1), np.radians(q2)], axis=1), robot)


def workspace_figure(run: Recording, robot: RobotConfig, gains: Gains, path: Path) -> Path:
    """The taught path over the dexterity map, with the singular locus, the joint-limit
    boundaries and the critical zones (paper Fig. 4, 18, 24)."""
    l1, l2 = robot.links[0].length, robot.links[1].length
    reach = l1 + l2
    elbow = 1.0 if len(run.q) == 0 or float(np.median(run.q[:, 1])) >= 0 else -1.0
    (r1lo, r1hi), (r2lo, r2hi) = robot.joints[0].range_deg, robot.joints[1].range_deg
    (z1lo, z1hi), (z2lo, z2hi) = robot.joints[0].critical_deg, robot.joints[1].critical_deg
    n = 321
    xs = np.linspace(-reach * 1.05, reach * 1.05, n)
    X, Y = np.meshgrid(xs, xs)
    c2 = np.clip((X**2 + Y**2 - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1.0, 1.0)
    q2 = elbow * np.arccos(c2)
    q1 = np.arctan2(Y, X) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    q1 = np.degrees(np.arctan2(np.sin(q1), np.cos(q1)))
    f = l1 * l1 + 2 * l2 * l2 + 2 * l1 * l2 * np.cos(q2)
    d = l1 * l2 * np.abs(np.sin(q2))
    smax2 = 0.5 * (f + np.sqrt(np.maximum(f * f - 4 * d * d, 0.0)))
    kappa = d / smax2
    ok = (X**2 + Y**2 - reach**2 <= 0.0) & (q1 >= r1lo) & (q1 <= r1hi)
    ok &= (np.degrees(q2) >= r2lo) & (np.degrees(q2) <= r2hi)
    K = np.where(ok, kappa, np.nan)
    low, high = gains.supervisor.kappa_bands()
    s = 1.0 if elbow > 0 else -1.0
    q1s = np.linspace(r1lo, r1hi, 200)
    q2_end, q2_zone = (r2hi, z2hi) if s > 0 else (r2lo, z2lo)
    q2s = np.linspace(0.0, q2_end, 120)
    ends = ((r1lo, "-", "joint-1 end"), (r1hi, "-", None), (z1lo, ":", "joint-1 zone"), (z1hi, ":", None))
    held = np.where(run.enabling[:, None], run.ee, np.nan) if len(run.ee) else run.ee
    marks: list[tuple[float, float]] = []
    for e in run.events:
        if e.get("kind") == "zone_entered" and e.get("zone") in ("singularity", "joint1", "joint2"):
            i = min(max(int(np.searchsorted(run.t, float(e["time"]))), 0), len(run.t) - 1)
            marks.append((float(run.ee[i, 0]), float(run.ee[i, 1])))

    def draw(ax: Axes) -> Any:
        cf = ax.contourf(X, Y, K, levels=np.linspace(0.0, 0.45, 19), cmap="gray")
        ax.contour(X, Y, K, levels=[low, high], colors=[ZONE_COLOR], linewidths=1.0, linestyles="--")
        sing = _arc(robot, q1s, np.zeros_like(q1s))
        ax.plot(sing[:, 0], sing[:, 1], color="C3", lw=2.0, label="singular locus ($\\theta_2 = 0$)")
        for q1v, style, lab in ends:
            p = _arc(robot, np.full_like(q2s, q1v), q2s)
            ax.plot(p[:, 0], p[:, 1], color="C0", ls=style, lw=1.4, label=lab)
        for q2v, style, lab in ((q2_end, "-", "joint-2 end"), (q2_zone, ":", "joint-2 zone")):
            p = _arc(robot, q1s, np.full_like(q1s, q2v))
            ax.plot(p[:, 0], p[:, 1], color="C2", ls=style, lw=1.4, label=lab)
        ax.plot(run.ee[:, 0], run.ee[:, 1], color="C1", lw=0.8, alpha=0.5)
        ax.plot(held[:, 0], held[:, 1], color="C1", lw=1.8, label="taught path")
        if len(run.ee):
            ax.plot(run.ee[0, 0], run.ee[0, 1], "o", color="C1", ms=6)
        for n, (x, y) in enumerate(marks, 1):
            ax.plot(x, y, "x", color="k", ms=7)
            ax.annotate(str(n), (x, y), xytext=(4, 4), textcoords="offset points", fontsize=9, weight="bold")
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        return cf

    lo_xy = np.nanmin(run.ee, axis=0) if len(run.ee) else np.zeros(2)
    hi_xy = np.nanmax(run.ee, axis=0) if len(run.ee) else np.zeros(2)
    zoom = float((hi_xy - lo_xy).max()) < 0.5 * reach
    fig = Figure(figsize=(11.0, 5.0) if zoom else (6.4, 5.6), layout="constrained")
    ax = fig.add_subplot(1, 2, 1) if zoom else fig.add_subplot()
    cf = draw(ax)
    ax.set_xlim(-reach * 1.08, reach * 1.08)
    ax.set_ylim(-reach * 1.08, reach * 1.08)
    ax.set_title("Taught path in the workspace")
    _legend(ax, below=True, ncol=3)
    if zoom:
        az = fig.add_subplot(1, 2, 2)
        draw(az)
        c = 0.5 * (lo_xy + hi_xy)
        half = 0.5 * float((hi_xy - lo_xy).max()) + 0.04
        az.set_xlim(c[0] - half, c[0] + half)
        az.set_ylim(c[1] - half, c[1] + half)
        az.set_title("close-up; numbers: zone entries")
    fig.colorbar(cf, ax=fig.axes, label="dexterity $\\kappa$", shrink=0.85)
    return _save(fig, path)


def tracking_figure(run: Recording, path: Path) -> Path:
    """Desired and actual joint angles and the tracking error (paper Fig. 12)."""
    t = _rel(run, run.t)
    _, qd = reference_at_states(run)
    te, e = tracking_errors(run)
    fig = Figure(figsize=(7.0, 5.6))
    for i in range(2):
        ax = fig.add_subplot(3, 1, i + 1)
        ax.plot(t, np.degrees(qd[:, i]), "C3", lw=2.2, alpha=0.6, label="desired")
        ax.plot(t, np.degrees(run.q[:, i]), "k", lw=0.9, label="actual")
        ax.set_ylabel(f"joint {i + 1} [deg]")
        ax.grid(alpha=0.3)
        if i == 0:
            _legend(ax)
            ax.set_title("Desired and actual joint angles (position controller alone)")
    ax = fig.add_subplot(3, 1, 3)
    if len(te):
        ax.plot(_rel(run, te), np.degrees(e[:, 0]), lw=0.9, label="joint 1")
        ax.plot(_rel(run, te), np.degrees(e[:, 1]), lw=0.9, label="joint 2")
    ax.set_ylabel("error [deg]")
    ax.set_xlabel("time [s]")
    ax.grid(alpha=0.3)
    _legend(ax)
    return _save(fig, path)


def path_compare_figure(
    taught: FloatArray, replayed: FloatArray, err_t: FloatArray, err: FloatArray, path: Path
) -> Path:
    """Taught against replayed tool path, and the path error over time."""
    fig = Figure(figsize=(8.0, 3.6))
    ax = fig.add_subplot(1, 2, 1)
    ax.plot(taught[:, 0], taught[:, 1], "C1", lw=3.0, alpha=0.5, label="taught")
    ax.plot(replayed[:, 0], replayed[:, 1], "k", lw=0.9, label="replayed")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    _legend(ax)
    ax.grid(alpha=0.3)
    ax.set_title("Tool path")
    ax = fig.add_subplot(1, 2, 2)
    if len(err_t):
        ax.plot(err_t - err_t[0], err * 1000.0, "k", lw=0.9)
    ax.set_xlabel("time into the path [s]")
    ax.set_ylabel("path error [mm]")
    ax.grid(alpha=0.3)
    ax.set_title("Replay error")
    return _save(fig, path)
