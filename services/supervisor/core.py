"""Supervisor core: the two fuzzy damping supervisors of the paper (section 3, Fig. 6 and 9).

From the measured joint angles it computes the dexterity kappa, the Cartesian damping
``B_c = FLC_sing(kappa)`` [N*s/m] and the joint damping ``B_j,i = FLC_joint_i(theta_i)``
[N*m*s/rad], flags the critical zones (where a supervisor's output is above zero) and
reports each zone entry and exit as an event. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from contracts.fields import ANGLE_MAX
from services.common.robot import kappa2
from services.supervisor.fuzzy import RuleBase, TakagiSugeno


class SupervisorConfig(BaseModel):
    """Rule bases: ``singularity`` takes kappa [-]; ``joints[i]`` takes theta_i in degrees."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    singularity: RuleBase
    joints: list[RuleBase] = Field(min_length=1)
    zone_threshold: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 1e-9

    def kappa_bands(self) -> tuple[float, float]:
        """(lower, upper) band of the singularity FLC: the critical zone's edges in kappa."""
        pts = [p for mf in self.singularity.sets.values() for p in mf.points]
        return min(pts), max(pts)


@dataclass(slots=True)
class ZoneEvent:
    """A critical zone was entered or left: ``zone`` is 'singularity' or 'joint<i>' (1-based)."""

    zone: str
    entered: bool
    value: float  # kappa [-] or theta [rad] at the transition


@dataclass(slots=True)
class SupervisorOutput:
    """One supervisor step: kappa [-], B_c [N*s/m], B_j [N*m*s/rad], zone flags and events."""

    kappa: float
    b_c: float
    b_j: tuple[float, ...]
    singular_zone: bool
    joint_zones: tuple[bool, ...]
    events: tuple[ZoneEvent, ...]


class Supervisor:
    """Fuzzy damping supervisor for a 2-link arm with link lengths ``lengths`` [m]."""

    def __init__(self, config: SupervisorConfig, lengths: tuple[float, float]) -> None:
        self.config = config
        self.l1, self.l2 = lengths
        self.sing: TakagiSugeno = config.singularity.compile()
        self.joint: tuple[TakagiSugeno, ...] = tuple(rb.compile() for rb in config.joints)
        self._thr = config.zone_threshold
        self._sing_zone = False
        self._joint_zone = [False] * len(self.joint)

    @property
    def b_c_max(self) -> float:
        """Largest Cartesian damping the singularity FLC can output [N*s/m]."""
        return self.sing.max_output

    @property
    def b_j_max(self) -> tuple[float, ...]:
        """Largest joint damping each joint FLC can output [N*m*s/rad]."""
        return tuple(f.max_output for f in self.joint)

    def step(self, q: tuple[float, ...]) -> SupervisorOutput:
        """Evaluate both supervisors at joint angles ``q`` [rad] (length = number of joints).

        Nonsense ``q`` (wrong length, not finite, beyond ANGLE_MAX) fails safe: the largest
        damping each supervisor can output, every zone flagged, kappa 0, no zone events (the
        zone state is kept for when the angles make sense again).
        """
        if len(q) != len(self.joint) or not all(abs(a) <= ANGLE_MAX for a in q):
            n = len(self.joint)
            return SupervisorOutput(0.0, self.b_c_max, self.b_j_max, True, (True,) * n, ())
        kappa = kappa2(q[1], self.l1, self.l2)
        b_c = self.sing(kappa)
        thr = self._thr
        events: list[ZoneEvent] = []
        sz = b_c > thr
        if sz != self._sing_zone:
            events.append(ZoneEvent("singularity", sz, kappa))
            self._sing_zone = sz
        b_j = []
        zones = []
        for i, f in enumerate(self.joint):
            a = q[i]
            b = f(math.degrees(a))
            z = b > thr
            if z != self._joint_zone[i]:
                events.append(ZoneEvent(f"joint{i + 1}", z, a))
                self._joint_zone[i] = z
            b_j.append(b)
            zones.append(z)
        return SupervisorOutput(kappa, b_c, tuple(b_j), sz, tuple(zones), tuple(events))
