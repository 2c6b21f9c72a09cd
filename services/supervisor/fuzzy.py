"""Zero-order Takagi-Sugeno inference (paper eq. 3-4), configured from data.

A rule base is a set of named membership functions over one input and rules
``if x is A_i then y = b_i``; the output is ``y = sum(mu_i(x) b_i) / sum(mu_i(x))``.
Membership shapes (breakpoints in the input's units):

* ``ramp_down [a, b]``: 1 for x <= a, linear to 0 at b (left shoulder)
* ``ramp_up [a, b]``: 0 for x <= a, linear to 1 at b (right shoulder)
* ``triangle [a, b, c]``: 0 at a, 1 at b, 0 at c
* ``trapezoid [a, b, c, d]``: 0 at a, 1 from b to c, 0 at d

"""

from __future__ import annotations

import itertools
from bisect import bisect_right
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from contracts.fields import Finite

_ARITY = {"ramp_down": 2, "ramp_up": 2, "triangle": 3, "trapezoid": 4}


class MembershipFunction(BaseModel):
    """A piecewise-linear membership function; ``points`` are non-decreasing breakpoints."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    shape: Literal["ramp_down", "ramp_up", "triangle", "trapezoid"]
    points: list[Finite]

    @model_validator(mode="after")
    def _check(self) -> MembershipFunction:
        n = _ARITY[self.shape]
        if len(self.points) != n:
            raise ValueError(f"shape {self.shape} takes {n} points, got {len(self.points)}")
        if any(b < a for a, b in zip(self.points, self.points[1:], strict=False)):
            raise ValueError(f"points must be non-decreasing, got {self.points}")
        return self

    def __call__(self, x: float) -> float:
        """Membership degree in [0, 1] of the input ``x``."""
        p = self.points
        if self.shape == "ramp_down":
            return _down(x, p[0], p[1])
        if self.shape == "ramp_up":
            return _up(x, p[0], p[1])
        if self.shape == "triangle":
            return min(_up(x, p[0], p[1]), _down(x, p[1], p[2]))
        return min(_up(x, p[0], p[1]), _down(x, p[2], p[3]))


def _up(x: float, a: float, b: float) -> float:
    if x >= b:
        return 1.0
    if x <= a:
        return 0.0
    return (x - a) / (b - a)


def _down(x: float, a: float, b: float) -> float:
    if x <= a:
        return 1.0
    if x >= b:
        return 0.0
    return (b - x) / (b - a)


class Rule(BaseModel):
    """``if x is <if_> then y = <then>``: a zero-order Sugeno rule with crisp consequent."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)
    if_: str = Field(alias="if")
    then: Finite


class RuleBase(BaseModel):
    """A single-input zero-order Takagi-Sugeno system with an output gain.

    ``gain`` scales the normalised output (paper: 250 N*s/m for the Cartesian damping,
    25 N*m*s/rad for the joint damping).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    gain: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    sets: dict[str, MembershipFunction] = Field(min_length=1)
    rules: list[Rule] = Field(min_length=1)

    @model_validator(mode="after")
    def _check(self) -> RuleBase:
        for r in self.rules:
            if r.if_ not in self.sets:
                raise ValueError(f"rule 'if {r.if_}' names no set; sets are {sorted(self.sets)}")
        lo = min(min(m.points) for m in self.sets.values())
        hi = max(max(m.points) for m in self.sets.values())
        span = hi - lo or 1.0
        # Every input must fire at least one rule, or the output is undefined (0/0).
        for i in range(-10, 1011):
            x = lo + span * i / 1000.0
            if sum(self.sets[r.if_](x) for r in self.rules) <= 0.0:
                raise ValueError(f"no rule fires at input {x:g}: the sets leave a gap")
        return self

    def compile(self) -> TakagiSugeno:
        """The fast evaluator for this rule base."""
        return TakagiSugeno(self)


class TakagiSugeno:
    """Evaluates a :class:`RuleBase`: ``y = gain * sum(mu_i b_i) / sum(mu_i)`` (eq. 4).

    Between consecutive breakpoints every membership is linear in x, so eq. (4) is a ratio of
    two linear functions there. The constructor tabulates (num_slope, num_offset, den_slope,
    den_offset) per segment; a call is a bisection plus four multiplications, exact to
    rounding, and several times faster than evaluating each membership function.
    """

    __slots__ = ("_coef", "_xs", "gain", "max_output")

    def __init__(self, base: RuleBase) -> None:
        rules = [(base.sets[r.if_], r.then) for r in base.rules]
        self.gain = base.gain
        self.max_output = base.gain * max(max(b for _, b in rules), 0.0)
        xs = sorted({p for mf, _ in rules for p in mf.points})
        self._xs = xs
        # segment i covers (xs[i-1], xs[i]); segment 0 is x <= xs[0], the last x >= xs[-1]
        coef: list[tuple[float, float, float, float]] = []
        edges = [xs[0] - 1.0, *xs, xs[-1] + 1.0]
        for lo, hi in itertools.pairwise(edges):
            n_lo = sum(mf(lo) * b for mf, b in rules)
            n_hi = sum(mf(hi) * b for mf, b in rules)
            d_lo = sum(mf(lo) for mf, _ in rules)
            d_hi = sum(mf(hi) for mf, _ in rules)
            ns, ds = (n_hi - n_lo) / (hi - lo), (d_hi - d_lo) / (hi - lo)
            coef.append((ns, n_lo - ns * lo, ds, d_lo - ds * lo))
        self._coef = coef

    def normalised(self, x: float) -> float:
        """Eq. (4) before the gain, for a finite input ``x``."""
        xs = self._xs
        if x <= xs[0]:
            ns, no, ds, do = self._coef[0]
        elif x >= xs[-1]:
            ns, no, ds, do = self._coef[-1]
        else:
            ns, no, ds, do = self._coef[bisect_right(xs, x)]
        return (ns * x + no) / (ds * x + do)

    def __call__(self, x: float) -> float:
        """Scaled output ``gain * y(x)``."""
        return self.gain * self.normalised(x)
