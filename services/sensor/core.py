"""Sensor core: raw tool-frame force -> tared, filtered, base-frame force sample.

Steps per sample: reject non-finite or out-of-range readings (``range`` [N] per axis), joint
angles beyond ANGLE_MAX and time steps outside (0, DT_MAX] as invalid; average the valid
readings of the first ``tare_time`` [s] taken while nobody holds the handle (enabling switch
released) as the bias, or take a bias saved earlier (:meth:`set_bias`, e.g. after a restart
while the operator holds on); subtract it; rotate by the tool angle
``q1 + ... + qn`` into the base frame; low-pass with a critically damped 2nd-order filter at
``cutoff_hz`` (two first-order stages with that corner, discretised exactly). An invalid sample reports zero
force and does not update the filter. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from contracts.fields import ANGLE_MAX, Pos

#: Longest time step [s] between two samples the filter accepts.
DT_MAX = 1.0


class SensorConfig(BaseModel):
    """Force-processing settings: filter cutoff [Hz] of each stage, tare length [s] (a time,
    so the tare lasts as long at any sample rate; 0 = no tare)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    cutoff_hz: Pos = 30.0
    tare_time: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = 0.2


@dataclass(slots=True)
class ForceOutput:
    """Base-frame force [N], validity, and whether the tare is still being collected."""

    force: tuple[float, float]
    valid: bool
    taring: bool


class ForceProcessor:
    """Stateful force pipeline for one 2-axis sensor with measuring range ``range_n`` [N]."""

    def __init__(self, config: SensorConfig, range_n: float) -> None:
        self.cfg = config
        self.range = range_n
        self.reset()

    def reset(self) -> None:
        """Start again: new tare, empty filter."""
        self._n = 0
        self._t = 0.0  # s of tare collected
        self._done = self.cfg.tare_time == 0.0
        self._sum = [0.0, 0.0]
        self.bias = (0.0, 0.0)
        self._s1 = [0.0, 0.0]
        self._s2 = [0.0, 0.0]
        self._primed = False
        self._dt = math.nan  # the time step [s] the filter coefficient ``_a`` is for
        self._a = 0.0

    def set_bias(self, bias: tuple[float, float]) -> None:
        """Use a known bias [N, tool frame] instead of taring."""
        self.bias = (float(bias[0]), float(bias[1]))
        self._done = True

    @property
    def tared(self) -> bool:
        """True once the bias is known."""
        return self._done

    def step(self, raw: tuple[float, float], q: tuple[float, ...], dt: float, held: bool = False) -> ForceOutput:
        """Process one raw reading ``raw`` [N, tool frame] at joint angles ``q`` [rad].

        ``held``: the enabling switch is held (someone grips the handle): no tare samples then.
        """
        r = self.range
        fx, fy = raw
        # range checks before arithmetic (NaN fails every comparison): a nonsense reading, angle
        # or time step gives an invalid, zero sample and leaves the filter alone
        if not (abs(fx) <= r and abs(fy) <= r and 0.0 < dt <= DT_MAX):
            return ForceOutput((0.0, 0.0), False, not self._done)
        for angle in q:
            if not abs(angle) <= ANGLE_MAX:
                return ForceOutput((0.0, 0.0), False, not self._done)
        if not self._done:
            if held:  # cannot tare while the handle is gripped
                return ForceOutput((0.0, 0.0), False, True)
            self._sum[0] += fx
            self._sum[1] += fy
            self._n += 1
            self._t += dt
            self.bias = (self._sum[0] / self._n, self._sum[1] / self._n)
            self._done = self._t >= self.cfg.tare_time - 1e-9
            return ForceOutput((0.0, 0.0), True, True)
        fx -= self.bias[0]
        fy -= self.bias[1]
        phi = math.fsum(q)
        c, s = math.cos(phi), math.sin(phi)
        bx, by = c * fx - s * fy, s * fx + c * fy
        s1, s2 = self._s1, self._s2
        if not self._primed:
            s1[0], s1[1] = bx, by
            s2[0], s2[1] = bx, by
            self._primed = True
        if dt != self._dt:  # the step is the chain period: the coefficient is computed once
            self._dt, self._a = dt, 1.0 - math.exp(-2.0 * math.pi * self.cfg.cutoff_hz * dt)
        a = self._a
        s1[0] += a * (bx - s1[0])
        s1[1] += a * (by - s1[1])
        s2[0] += a * (s1[0] - s2[0])
        s2[1] += a * (s1[1] - s2[1])
        return ForceOutput((s2[0], s2[1]), True, False)
