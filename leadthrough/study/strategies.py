"""The strategies the study compares on the same operators, each built from the one gains file.

* ``baseline``: conventional impedance control, supervisors and safety layer off (the paper's
  comparison, :meth:`leadthrough.gains.Gains.baseline`).
* ``paper``: the paper's two fuzzy supervisors, damping from kappa and theta alone, with the
  safety layer (the shipped gains, ``supervisor.predictive.enabled`` false).
* ``predictive``: the same plus our time-to-boundary rule bases (``supervisor.predictive`` in
  deploy/gains.yaml, see services/supervisor/core.py), so a fast approach raises the damping
  earlier; what the distributed system runs when the gains file says ``enabled: true``.
* ``repulsive``: no damping supervisor; instead a virtual repulsive force is added to the
  measured hand force before the admittance, after Dimeas, Moulianitis, Papakonstantinou and
  Aspragathos, "Manipulator performance constraints in Cartesian admittance control for
  human-robot cooperation", IEEE ICRA 2016: inside a critical region of a performance index
  (here kappa between the singularity FLC's bands, and each joint between its zone start and
  end) a force along the index's Cartesian gradient pushes the tool back out, rising from zero
  at the region's edge to ``force_max`` at its critical end (quadratically here: our choice of
  shape, :class:`Repulsion`). The safety layer stays on, as for ``paper``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from leadthrough.gains import Gains
from services.common.robot import jac2, kappa2

Strategy = Literal["baseline", "paper", "predictive", "repulsive"]
STRATEGIES: tuple[Strategy, ...] = ("baseline", "paper", "predictive", "repulsive")


def strategy_gains(name: Strategy, gains: Gains) -> Gains:
    """The gains a strategy runs with (from the shipped ``gains``)."""
    if name == "baseline":
        return gains.baseline().with_predictive(False) if gains.supervisor.predictive else gains.baseline()
    if name in ("paper", "repulsive"):
        g = gains.with_predictive(False) if gains.supervisor.predictive else gains
        if name == "repulsive":  # the repulsive force replaces the damping supervisors
            g = g.model_copy(update={"impedance": g.impedance.model_copy(update={"supervisor_enabled": False})})
        return g
    if name == "predictive":
        return gains.with_predictive(True)
    raise ValueError(f"unknown strategy {name!r}; strategies are {', '.join(STRATEGIES)}")


@dataclass(frozen=True)
class Repulsion:
    """Virtual repulsive force near the singularity and the joint ends (after Dimeas et al. 2016).

    ``kappa_band`` (critical, threshold) [-]; ``joint_zones`` per joint (zone start, zone end)
    [rad] of |theta|; ``force_max`` [N] at the critical end; ``lengths`` [m]; ``dls_epsilon``
    [m/rad] damping of the Jacobian inverse (as the impedance core's).
    """

    kappa_band: tuple[float, float]
    joint_zones: tuple[tuple[float, float], tuple[float, float]]
    lengths: tuple[float, float]
    force_max: float = 40.0
    dls_epsilon: float = 0.02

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
        kappa = kappa2(q[1], l1, l2)
        if kappa < hi:
            s = min((hi - kappa) / (hi - lo), 1.0)
            h = 1e-6
            dk = (kappa2(q[1] + h, l1, l2) - kappa2(q[1] - h, l1, l2)) / (2 * h)  # d kappa / d q2
            tau[1] += math.copysign(1.0, dk) * s * s  # towards larger kappa
        for i, (start, end) in enumerate(self.joint_zones):
            a = abs(q[i])
            if a > start:
                s = min((a - start) / (end - start), 1.0)
                tau[i] -= math.copysign(1.0, q[i]) * s * s  # back towards the middle of the range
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


def repulsion_for(gains: Gains, lengths: tuple[float, float], force_max: float = 40.0) -> Repulsion:
    """The repulsive force on the supervisors' own zones: kappa between the singularity FLC's bands,
    each joint between its FLC's zone start and end."""
    zones = []
    for rb in gains.supervisor.joints:
        pts = sorted({abs(p) for mf in rb.sets.values() for p in mf.points})
        zones.append((math.radians(pts[-2]), math.radians(pts[-1])))
    return Repulsion(gains.supervisor.kappa_bands(), (zones[0], zones[1]), lengths, force_max)
