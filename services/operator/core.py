"""Operator core: a scripted hand-anchor trajectory (pure).

The anchor starts at the tool point, grips after ``start_delay`` [s] (once the force sensor has
been tared), then moves through ``waypoints`` (offsets from the start [m]) at ``hand_speed``
[m/s], holds for ``hold`` [s] and lets go. The arm follows through the hand spring-damper
simulated in the plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from services.common.config import DEPLOY_DIR, load_model

Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
DEFAULT_SCENARIO = DEPLOY_DIR / "scenarios" / "guide.yaml"


class Scenario(BaseModel):
    """An operator script (a data file in ``deploy/scenarios/``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str
    start_delay: NonNeg = 0.4
    hand_speed: Pos = 0.08
    hold: NonNeg = 0.5
    waypoints: list[tuple[Finite, Finite]] = Field(min_length=1)


def load_scenario(path: Path | str = DEFAULT_SCENARIO) -> Scenario:
    """Load a scenario YAML (errors name the file and the field)."""
    return load_model(path, Scenario)


@dataclass(slots=True)
class HandOutput:
    """Anchor position [m], velocity [m/s], gripping, and whether the script has finished."""

    anchor: tuple[float, float]
    velocity: tuple[float, float]
    engaged: bool
    done: bool


class ScriptedOperator:
    """Plays a :class:`Scenario` from the tool position it first sees."""

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        self.origin: tuple[float, float] | None = None
        self._segments: list[tuple[float, float, float, float, float, float]] = []  # t0, t1, x0, y0, vx, vy

    def _plan(self, origin: tuple[float, float]) -> None:
        self.origin = origin
        t = self.sc.start_delay
        x, y = origin
        for dx, dy in self.sc.waypoints:
            tx, ty = origin[0] + dx, origin[1] + dy
            dist = math.hypot(tx - x, ty - y)
            dur = dist / self.sc.hand_speed
            if dur > 0:
                self._segments.append((t, t + dur, x, y, (tx - x) / dur, (ty - y) / dur))
            t += dur
            x, y = tx, ty
        self._end = t
        self._last = (x, y)

    def step(self, t: float, tool: tuple[float, float]) -> HandOutput:
        """Anchor at time ``t`` [s]; ``tool`` is the measured tool point [m] (used once, to start)."""
        if self.origin is None:
            self._plan(tool)
        assert self.origin is not None
        if t < self.sc.start_delay:
            return HandOutput(tool, (0.0, 0.0), False, False)
        for t0, t1, x0, y0, vx, vy in self._segments:
            if t0 <= t < t1:
                return HandOutput((x0 + vx * (t - t0), y0 + vy * (t - t0)), (vx, vy), True, False)
        if t < self._end + self.sc.hold:
            return HandOutput(self._last, (0.0, 0.0), True, False)
        return HandOutput(tool, (0.0, 0.0), False, True)
