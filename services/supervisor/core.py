"""Supervisor core: the two fuzzy damping supervisors of the paper (section 3, Fig. 6 and 9).

From the measured joint angles it computes the dexterity kappa, the Cartesian damping
``B_c = FLC_sing(kappa)`` [N*s/m] and the joint damping ``B_j,i = FLC_joint_i(theta_i)``
[N*m*s/rad], flags the critical zones (where a supervisor's output is above zero) and
reports each zone entry and exit as an event. Pure: no I/O, no clock.

Predictive supervisor (beyond the paper, ``predictive.enabled`` in the gains file): a second
set of Takagi-Sugeno rule bases whose input is the *time to the boundary* at the current
approach rate [s]: ``tau_kappa = (kappa - kappa_low) / (-dkappa/dt)`` for the singularity
(``kappa_low``: the singularity FLC's lower band) and ``tau_i = (theta_end,i - |theta_i|) /
(d|theta_i|/dt)`` for joint i (``theta_end,i``: the joint FLC's outermost breakpoint, the zone
end). The rates come from the measured angles by a finite difference through a first-order
filter (``rate_filter`` [s]). Each damping is the larger of the position rule's and the
time-to-boundary rule's, so a fast approach raises the damping earlier and a slow one gets
exactly the paper's. Moving away, at rest or without a usable time step (the first step, a
time going backwards or a gap over ``max_gap`` [s]) the time to the boundary is
``tau_max``: the paper's damping alone, never less.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

from contracts.fields import ANGLE_MAX
from services.common.robot import kappa2
from services.supervisor.fuzzy import RuleBase, TakagiSugeno


class PredictiveConfig(BaseModel):
    """Time-to-boundary rule bases (input in seconds): ``singularity`` -> extra B_c [N*s/m],
    ``joints[i]`` -> extra B_j,i [N*m*s/rad]; ``rate_filter`` [s] time constant of the rate
    estimate; ``tau_max`` [s] the time to the boundary when not approaching; ``max_gap`` [s]
    longest step over which a rate is estimated."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    enabled: bool = False
    singularity: RuleBase
    joints: list[RuleBase] = Field(min_length=1)
    rate_filter: Annotated[float, Field(gt=0, le=1.0, allow_inf_nan=False)] = 0.02
    tau_max: Annotated[float, Field(gt=0, le=100.0, allow_inf_nan=False)] = 10.0
    max_gap: Annotated[float, Field(gt=0, le=1.0, allow_inf_nan=False)] = 0.05


class SupervisorConfig(BaseModel):
    """Rule bases: ``singularity`` takes kappa [-]; ``joints[i]`` takes theta_i in degrees;
    ``predictive`` (optional) the time-to-boundary rule bases."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    singularity: RuleBase
    joints: list[RuleBase] = Field(min_length=1)
    zone_threshold: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 1e-9
    predictive: PredictiveConfig | None = None

    @model_validator(mode="after")
    def _check_predictive(self) -> SupervisorConfig:
        p = self.predictive
        if p is not None and len(p.joints) != len(self.joints):
            raise ValueError(f"predictive.joints has {len(p.joints)} rule bases, joints has {len(self.joints)}")
        return self

    @property
    def predictive_on(self) -> bool:
        """The time-to-boundary rules act."""
        return self.predictive is not None and self.predictive.enabled

    def with_predictive(self, enabled: bool) -> SupervisorConfig:
        """This configuration with the predictive rules on or off (they must be configured to be turned on)."""
        if self.predictive is None:
            if enabled:
                raise ValueError("no predictive rule bases configured (supervisor.predictive)")
            return self
        return self.model_copy(update={"predictive": self.predictive.model_copy(update={"enabled": enabled})})

    def zone_ends_deg(self) -> tuple[float, ...]:
        """Each joint FLC's outermost breakpoint [deg]: where its critical zone ends."""
        return tuple(max(abs(p) for mf in rb.sets.values() for p in mf.points) for rb in self.joints)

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
    tau: tuple[float, ...] = ()  # predictive: time to the boundary [s], singularity then joints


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
        p = config.predictive
        self.predictive = p if p is not None and p.enabled else None
        self.pred_sing: TakagiSugeno | None = None
        self.pred_joint: tuple[TakagiSugeno, ...] = ()
        if self.predictive is not None:
            self.pred_sing = self.predictive.singularity.compile()
            self.pred_joint = tuple(rb.compile() for rb in self.predictive.joints)
        self.kappa_low = config.kappa_bands()[0]
        self.zone_ends = tuple(math.radians(a) for a in config.zone_ends_deg())
        self._prev: tuple[float, float, tuple[float, ...]] | None = None  # (t, kappa, |theta|)
        self._rates: list[float] = [0.0] * (1 + len(self.joint))  # filtered dkappa/dt, d|theta_i|/dt

    @property
    def b_c_max(self) -> float:
        """Largest Cartesian damping the supervisor can output [N*s/m]."""
        return max(self.sing.max_output, self.pred_sing.max_output if self.pred_sing is not None else 0.0)

    @property
    def b_j_max(self) -> tuple[float, ...]:
        """Largest joint damping each joint supervisor can output [N*m*s/rad]."""
        if not self.pred_joint:
            return tuple(f.max_output for f in self.joint)
        return tuple(max(f.max_output, g.max_output) for f, g in zip(self.joint, self.pred_joint, strict=True))

    def _times_to_boundary(self, t: float | None, kappa: float, q: tuple[float, ...]) -> tuple[float, ...]:
        """(tau_kappa, tau_1, ...) [s] from the filtered approach rates; ``tau_max`` when not approaching."""
        p = self.predictive
        assert p is not None
        mags = tuple(abs(a) for a in q)
        prev = self._prev
        usable = t is not None and math.isfinite(t) and prev is not None and 0.0 < t - prev[0] <= p.max_gap
        if usable:
            assert t is not None and prev is not None
            dt = t - prev[0]
            a = 1.0 - math.exp(-dt / p.rate_filter)
            raw = [(kappa - prev[1]) / dt, *((m - m0) / dt for m, m0 in zip(mags, prev[2], strict=True))]
            self._rates = [r + a * (x - r) for r, x in zip(self._rates, raw, strict=True)]
        else:
            self._rates = [0.0] * len(self._rates)  # no rate: the paper's damping alone (never less)
        self._prev = None if t is None or not math.isfinite(t) else (t, kappa, mags)
        tmax = p.tau_max
        approach = -self._rates[0]
        gap = kappa - self.kappa_low
        taus = [0.0 if gap <= 0 else (min(gap / approach, tmax) if approach > 0 else tmax)]
        for m, end, r in zip(mags, self.zone_ends, self._rates[1:], strict=True):
            left = end - m
            taus.append(0.0 if left <= 0 else (min(left / r, tmax) if r > 0 else tmax))
        return tuple(taus)

    def step(self, q: tuple[float, ...], t: float | None = None) -> SupervisorOutput:
        """Evaluate both supervisors at joint angles ``q`` [rad] (length = number of joints),
        measured at time ``t`` [s] (the predictive rules need it; None: no rate, the paper's damping).

        Nonsense ``q`` (wrong length, not finite, beyond ANGLE_MAX) fails safe: the largest
        damping each supervisor can output, every zone flagged, kappa 0, no zone events (the
        zone state is kept for when the angles make sense again; the rate estimate starts again).
        """
        if len(q) != len(self.joint) or not all(abs(a) <= ANGLE_MAX for a in q):
            n = len(self.joint)
            self._prev = None
            return SupervisorOutput(0.0, self.b_c_max, self.b_j_max, True, (True,) * n, ())
        kappa = kappa2(q[1], self.l1, self.l2)
        b_c = self.sing(kappa)
        taus: tuple[float, ...] = ()
        if self.predictive is not None:
            assert self.pred_sing is not None
            taus = self._times_to_boundary(t, kappa, q)
            b_c = max(b_c, self.pred_sing(taus[0]))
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
            if taus:
                b = max(b, self.pred_joint[i](taus[i + 1]))
            z = b > thr
            if z != self._joint_zone[i]:
                events.append(ZoneEvent(f"joint{i + 1}", z, a))
                self._joint_zone[i] = z
            b_j.append(b)
            zones.append(z)
        return SupervisorOutput(kappa, b_c, tuple(b_j), sz, tuple(zones), tuple(events), taus)
