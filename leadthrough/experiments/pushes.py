"""The singularity experiment's pushes, one by one: did each go into the critical zone, and was
it warned exactly once?

The singularity scenario (``deploy/scenarios/singularity.yaml``) pushes the tool four times from
home (tool radius 0.54 m) towards the reach circle. A push into the zone (kappa of the measured
elbow angle below the singularity FLC's upper band) owes exactly one warning: the damping rises
and the supervisor reports one zone entry. A push may also turn back short of the zone: in
realtime, a hold of the link watchdog is a catch under the hand (the arm stands still for
~20 ms and the admittance starts again from rest, M_d / B_d = 0.2 s to gather speed), which a
reactive operator takes for resistance. Such a push owes no warning, and is explained only by a
hold in it before its farthest point; a push short of the zone without one is a fault.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from leadthrough.experiments.analysis import Recording
from services.common.robot import kappa2
from services.supervisor.core import SupervisorConfig

PUSHES = 4  # the singularity scenario's pushes towards the reach circle
R_PUSH = 0.555  # m: tool radius past which a push is under way (home at 0.54 m, the zone's edge ~0.576 m)
R_HOME = 0.545  # m: tool radius below which the push is over


@dataclass(frozen=True)
class Push:
    """One push towards the reach circle: plant times [s] it began, reached its farthest and
    ended; ``entered``: the arm went into the critical zone (kappa of the measured elbow angle
    below the singularity FLC's upper band); ``entries``: the supervisor's singularity zone
    entries in it; ``warned``: its damping rose (B_c above the zone threshold) in it; ``caught``:
    the link watchdog held the arm in it before its farthest point."""

    start: float
    farthest: float
    end: float
    entered: bool
    entries: int
    warned: bool
    caught: bool

    @property
    def accounted(self) -> bool:
        """Warned exactly as it owes: one warning into the zone, none (and a catch) short of it."""
        if self.entered:
            return self.warned and self.entries == 1
        return not self.warned and self.entries == 0 and self.caught


def push_windows(t: NDArray[np.float64], radius: NDArray[np.float64]) -> list[tuple[int, int]]:
    """(first, last) state index of each excursion of the tool ``radius`` [m] past :data:`R_PUSH`
    (ended below :data:`R_HOME`, or by the run's end) at the states' times ``t`` [s]."""
    out: list[tuple[int, int]] = []
    start = -1
    for i, r in enumerate(radius):
        if start < 0 and r > R_PUSH:
            start = i
        elif start >= 0 and r < R_HOME:
            out.append((start, i))
            start = -1
    if start >= 0:
        out.append((start, len(t) - 1))
    return out


def pushes(run: Recording, sup: SupervisorConfig, lengths: tuple[float, float]) -> list[Push]:
    """The recording's pushes (:class:`Push`), in time order; ``lengths`` [m]: the links'."""
    radius = np.hypot(run.ee[:, 0], run.ee[:, 1])
    in_zone = np.asarray([kappa2(q2, *lengths) for q2 in run.q[:, 1]]) < sup.kappa_bands()[1]
    zone = run.b_c > sup.zone_threshold
    entries = np.asarray([float(e["time"]) for e in run.zone_events("singularity")])
    held = run.holding & run.enabling & ~run.brake
    out = []
    for a, b in push_windows(run.t, radius):
        t0, t1 = float(run.t[a]), float(run.t[b])
        far = a + int(np.argmax(radius[a : b + 1]))
        inside = (run.td >= t0) & (run.td <= t1)
        out.append(
            Push(
                start=t0,
                farthest=float(run.t[far]),
                end=t1,
                entered=bool(np.any(in_zone[a : b + 1])),
                entries=int(np.count_nonzero((entries >= t0) & (entries <= t1))),
                warned=bool(np.any(zone[inside])),
                caught=bool(np.any(held[a : far + 1])),
            )
        )
    return out


def accounting(ps: list[Push]) -> dict[str, Any]:
    """What a summary says of the pushes: how many, how many went into the zone, how many turned
    back short of it after a catch, and whether every push was warned as it owes."""
    return {
        "pushes": len(ps),
        "entered_zone": sum(p.entered for p in ps),
        "short_after_hold": sum(not p.entered and p.caught for p in ps),
        "accounted": len(ps) == PUSHES and all(p.accounted for p in ps),
    }
