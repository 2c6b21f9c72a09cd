"""The strategies the study compares on the same operators, each built from the one gains file.

The ablations take the warnings and the hard safety layer apart:

* ``baseline``: conventional impedance control, supervisors and safety layer off (the paper's
  comparison, :meth:`leadthrough.gains.Gains.baseline`).
* ``layer``: supervisors off, the safety layer on (what the layer does on its own; the real
  robot's baseline, ``ImpedanceConfig.baseline(keep_layer=True)``).
* ``paper``: the paper's two fuzzy supervisors, damping from kappa and theta alone, with the
  safety layer (the shipped gains, ``supervisor.predictive.enabled`` false).
* ``paper-nolayer``: the paper's supervisors, the safety layer off.
* ``predictive``: the paper's supervisors plus our time-to-boundary rule bases
  (``supervisor.predictive`` in deploy/gains.yaml, see services/supervisor/core.py), so a fast
  approach raises the damping earlier, with the safety layer.
* ``predictive-nolayer``: the same rules, the safety layer off.
* ``repulsive``: no damping supervisor; instead a virtual repulsive force is added to the
  measured hand force before the admittance, after Dimeas, Moulianitis, Papakonstantinou and
  Aspragathos, "Manipulator performance constraints in Cartesian admittance control for
  human-robot cooperation", IEEE ICRA 2016: inside a critical region of a performance index
  (here kappa between the singularity FLC's bands, and each joint between its zone start and
  end) a force along the index's Cartesian gradient pushes the tool back out, rising from zero
  at the region's edge to ``force_max`` at its critical end as a power of the depth
  (:class:`Repulsion`). The safety layer stays on, as for ``paper``.

Predictive's and repulsive's parameters are tuned with the same effort on a tuning seed
(:mod:`leadthrough.study.tuning`); the choice lives in ``tuned.json`` next to this module and
is applied here: :class:`PredictivePoint` as a modification of the gains'
``supervisor.predictive`` (the shipped point changes nothing), :class:`RepulsivePoint` as the
repulsive force's size and shape. Without that file the shipped rules and a 40 N quadratic
force are used.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

from leadthrough.gains import Gains, check_fallback_damping
from services.common.robot import jac2, kappa2
from services.supervisor.core import PredictiveConfig
from services.supervisor.fuzzy import MembershipFunction

Strategy = Literal["baseline", "layer", "paper", "paper-nolayer", "predictive", "predictive-nolayer", "repulsive"]
STRATEGIES: tuple[Strategy, ...] = (
    "baseline",
    "layer",
    "paper",
    "paper-nolayer",
    "predictive",
    "predictive-nolayer",
    "repulsive",
)
#: The strategies the held-out sets run.
HEADLINE: tuple[Strategy, ...] = ("baseline", "paper", "predictive", "repulsive")
#: The tuned parameters (written by ``python -m leadthrough.study.tuning``).
TUNED_FILE = Path(__file__).with_name("tuned.json")


@dataclass(frozen=True)
class PredictivePoint:
    """A point of the predictive rules' parameters: ``gain_scale`` [-] multiplies every
    time-to-boundary rule base's gain; ``soon_later`` [s] are the breakpoints (full damping
    below the first, none above the second) of each rule base's ``soon`` and ``later`` sets."""

    gain_scale: float = 1.0
    soon_later: tuple[float, float] = (0.15, 0.5)

    def apply(self, p: PredictiveConfig) -> PredictiveConfig:
        """``p`` with this point's gains and breakpoints (its ``enabled`` flag kept)."""
        lo, hi = self.soon_later
        if not (self.gain_scale >= 0.0 and 0.0 < lo < hi):
            raise ValueError(f"need gain_scale >= 0 and 0 < soon < later, got {self}")

        def base(rb: Any) -> Any:
            if not {"soon", "later"} <= set(rb.sets):
                raise ValueError(f"a predictive rule base has sets {sorted(rb.sets)}, not 'soon' and 'later'")
            sets = dict(rb.sets)
            sets["soon"] = MembershipFunction(shape="ramp_down", points=[lo, hi])
            sets["later"] = MembershipFunction(shape="ramp_up", points=[lo, hi])
            return rb.model_copy(update={"gain": rb.gain * self.gain_scale, "sets": sets})

        return p.model_copy(update={"singularity": base(p.singularity), "joints": [base(j) for j in p.joints]})

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {"gain_scale": self.gain_scale, "soon_later_s": list(self.soon_later)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PredictivePoint:
        """The point of :meth:`to_dict`."""
        lo, hi = d["soon_later_s"]
        return cls(float(d["gain_scale"]), (float(lo), float(hi)))


@dataclass(frozen=True)
class RepulsivePoint:
    """A point of the repulsive force's parameters: ``force_max`` [N] at the critical end,
    ``exponent`` [-] of its rise with the depth into the region (1 linear, 2 quadratic)."""

    force_max: float = 40.0
    exponent: float = 2.0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {"force_max": self.force_max, "exponent": self.exponent}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RepulsivePoint:
        """The point of :meth:`to_dict`."""
        return cls(float(d["force_max"]), float(d.get("exponent", 2.0)))


@dataclass(frozen=True)
class Tuned:
    """The tuned choice: ``predictive`` None keeps the gains' own rules."""

    predictive: PredictivePoint | None = None
    repulsive: RepulsivePoint = RepulsivePoint()


def load_tuned(path: Path = TUNED_FILE) -> Tuned:
    """The choice in a ``tuned.json`` (the untuned defaults when the file does not exist)."""
    if not path.exists():
        return Tuned()
    doc = json.loads(path.read_text())
    return Tuned(PredictivePoint.from_dict(doc["predictive"]), RepulsivePoint.from_dict(doc["repulsive"]))


@lru_cache(maxsize=1)
def _tuned_file() -> Tuned:
    return load_tuned()


_override: list[Tuned] = []


@contextmanager
def tuned_as(choice: Tuned) -> Iterator[None]:
    """Within the block, the strategies use ``choice`` instead of ``tuned.json``'s (the tuning
    evaluates its grid points this way; process-local)."""
    _override.append(choice)
    try:
        yield
    finally:
        _override.pop()


def current_tuned() -> Tuned:
    """The choice in force: the innermost :func:`tuned_as`, else ``tuned.json``'s."""
    return _override[-1] if _override else _tuned_file()


def _with_layer(g: Gains, on: bool) -> Gains:
    imp = g.impedance
    return g.model_copy(
        update={"impedance": imp.model_copy(update={"safety": imp.safety.model_copy(update={"enabled": on})})}
    )


def _predictive(gains: Gains) -> Gains:
    g = gains.with_predictive(True)
    point = current_tuned().predictive
    if point is None:
        return g
    assert g.supervisor.predictive is not None  # with_predictive(True) raises otherwise
    sup = g.supervisor.model_copy(update={"predictive": point.apply(g.supervisor.predictive)})
    try:  # the gains file's own check: the fallback damping must still cover the supervisors
        check_fallback_damping(g.impedance, sup)
    except ValueError as exc:
        raise ValueError(f"predictive point {point}: {exc}") from None
    return g.model_copy(update={"supervisor": sup})


def strategy_gains(name: Strategy, gains: Gains) -> Gains:
    """The gains a strategy runs with (from the shipped ``gains``; see the module docstring)."""
    if name not in STRATEGIES:
        raise ValueError(f"unknown strategy {name!r}; strategies are {', '.join(STRATEGIES)}")
    paper = gains.with_predictive(False) if gains.supervisor.predictive else gains
    if name == "baseline":
        return paper.baseline()
    if name == "layer":
        return paper.model_copy(update={"impedance": paper.impedance.baseline(keep_layer=True)})
    if name == "repulsive":  # the repulsive force replaces the damping supervisors
        return paper.model_copy(update={"impedance": paper.impedance.model_copy(update={"supervisor_enabled": False})})
    g = _predictive(gains) if name.startswith("predictive") else paper
    return _with_layer(g, not name.endswith("-nolayer"))


def strategy_repulsion(name: Strategy, gains: Gains, lengths: tuple[float, float]) -> Repulsion | None:
    """The repulsive force a strategy adds (the tuned one for ``repulsive``), None for the others."""
    if name not in STRATEGIES:
        raise ValueError(f"unknown strategy {name!r}; strategies are {', '.join(STRATEGIES)}")
    if name != "repulsive":
        return None
    point = current_tuned().repulsive
    return repulsion_for(gains, lengths, point.force_max, point.exponent)


@dataclass(frozen=True)
class Repulsion:
    """Virtual repulsive force near the singularity and the joint ends (after Dimeas et al. 2016).

    ``kappa_band`` (critical, threshold) [-]; ``joint_zones`` per joint (zone start, zone end)
    [rad] of |theta|; ``force_max`` [N] at the critical end; ``exponent`` [-] of its rise with the
    depth into the region; ``lengths`` [m]; ``dls_epsilon`` [m/rad] damping of the Jacobian
    inverse (as the impedance core's).
    """

    kappa_band: tuple[float, float]
    joint_zones: tuple[tuple[float, float], tuple[float, float]]
    lengths: tuple[float, float]
    force_max: float = 40.0
    dls_epsilon: float = 0.02
    exponent: float = 2.0

    def __call__(self, q: tuple[float, float], force: tuple[float, float]) -> tuple[float, float]:
        """The hand force ``force`` [N] plus the repulsive force at joint angles ``q`` [rad]."""
        fx, fy = self.force(q)
        return force[0] + fx, force[1] + fy

    def force(self, q: tuple[float, float]) -> tuple[float, float]:
        """The repulsive force [N] (base frame) at joint angles ``q`` [rad]."""
        l1, l2 = self.lengths
        j11, j12, j21, j22 = jac2(q[0], q[1], l1, l2)
        # a generalised joint torque tau, mapped to the tool as F = J^-T tau (damped least squares)
        tau = [0.0, 0.0]
        lo, hi = self.kappa_band
        e = self.exponent
        kappa = kappa2(q[1], l1, l2)
        if kappa < hi:
            s = min((hi - kappa) / (hi - lo), 1.0)
            h = 1e-6
            dk = (kappa2(q[1] + h, l1, l2) - kappa2(q[1] - h, l1, l2)) / (2 * h)  # d kappa / d q2
            tau[1] += math.copysign(1.0, dk) * s**e  # towards larger kappa
        for i, (start, end) in enumerate(self.joint_zones):
            a = abs(q[i])
            if a > start:
                s = min((a - start) / (end - start), 1.0)
                tau[i] -= math.copysign(1.0, q[i]) * s**e  # back towards the middle of the range
        if tau == [0.0, 0.0]:
            return 0.0, 0.0
        # F = J^-T tau with J^-1 = J^T (J J^T + lam^2 I)^-1; then scaled to the force magnitude the
        # strongest term asks for (the direction from J^-T, the size from the index)
        a11 = j11 * j11 + j12 * j12
        a12 = j11 * j21 + j12 * j22
        a22 = j21 * j21 + j22 * j22
        f = a11 + a22
        d = j11 * j22 - j12 * j21
        smin2 = 0.5 * (f - math.sqrt(max(f * f - 4 * d * d, 0.0)))
        eps2 = self.dls_epsilon**2
        lam2 = eps2 - smin2 if smin2 < eps2 else 0.0
        a11 += lam2
        a22 += lam2
        da = a11 * a22 - a12 * a12
        i11, i12, i22 = a22 / da, -a12 / da, a11 / da
        # J^-T tau = (J^T A^-1)^T tau = A^-1 J tau
        jt = (j11 * tau[0] + j12 * tau[1], j21 * tau[0] + j22 * tau[1])
        fx, fy = i11 * jt[0] + i12 * jt[1], i12 * jt[0] + i22 * jt[1]
        n = math.hypot(fx, fy)
        if n <= 0.0:
            return 0.0, 0.0
        size = self.force_max * min(math.hypot(tau[0], tau[1]), 1.0)
        return fx / n * size, fy / n * size


def repulsion_for(
    gains: Gains, lengths: tuple[float, float], force_max: float = 40.0, exponent: float = 2.0
) -> Repulsion:
    """The repulsive force on the supervisors' own zones: kappa between the singularity FLC's bands,
    each joint between its FLC's zone start and end; ``force_max`` [N], ``exponent`` [-]."""
    zones = []
    for rb in gains.supervisor.joints:
        pts = sorted({abs(p) for mf in rb.sets.values() for p in mf.points})
        zones.append((math.radians(pts[-2]), math.radians(pts[-1])))
    return Repulsion(gains.supervisor.kappa_bands(), (zones[0], zones[1]), lengths, force_max, exponent=exponent)
