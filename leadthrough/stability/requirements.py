"""What ``check-stability`` requires (``deploy/requirements.yaml``), kept apart from the gains it checks.

A gains file cannot lower its own bar: the margins and the operator's arm ranges live in
their own file, which the gains file and the deploy file do not name (``--requirements``
picks another one explicitly). Each loop's delay margin must be at least
``delay_margin_factor`` x its declared transport latency and never below
``delay_margin_min_samples`` periods of the loop's own rate (>= 1, so zero declared latency
does not make the requirement zero). ``hold_resume`` (optional) grades the link watchdog's
hold and resume under the operator's hand in closed-loop FMU runs (:class:`HoldResume`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator

from contracts.fields import NonNeg, Pos, Strict
from services.common.config import DEPLOY_DIR, load_model

DEFAULT_REQUIREMENTS = DEPLOY_DIR / "requirements.yaml"


class LoopRequirements(Strict):
    """Margins one loop family must have: gain [dB], phase [deg], balanced disk alpha [-]."""

    gain_margin_db: NonNeg
    phase_margin_deg: NonNeg
    disk_margin: Annotated[float, Field(ge=0, le=2, allow_inf_nan=False)]


class Range(Strict):
    """A closed interval ``[low, high]`` of a non-negative quantity (SI units)."""

    low: NonNeg
    high: NonNeg

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if self.low > self.high:
            raise ValueError(f"low = {self.low} must not exceed high = {self.high}")
        return self


class OperatorArm(Strict):
    """The operator's arm at the handle: stiffness [N/m], damping [N*s/m], mass [kg] ranges.

    ``stiffness_points``: how many stiffness values the check samples (both ends included).
    """

    stiffness: Range
    damping: Range
    mass: Range
    stiffness_points: Annotated[int, Field(ge=2, le=20)] = 3


class HoldResume(Strict):
    """The hand chain stalls while the operator guides steadily; the link watchdog holds the arm
    and guiding resumes by itself (docs/stability.md, section 5).

    The hand moves at each of ``speeds`` [m/s], the chain stalls for each of ``stalls`` [s], in
    each of ``kinds`` (``process``: the impedance process stops; ``link``: its setpoints are
    lost), with each operator arm of ``operator`` that has a stiffness (at the lowest damping).
    At the resume the reference starts at most ``jump_max`` [m] from the measured pose (at the
    tool), and from then on for ``settle`` [s] the tool is never faster than ``speed_max``
    [m/s]. Metrics named in ``advisory`` (``outcome``, ``source``, ``jump``, ``speed``) are
    reported against their bound but do not fail the check.
    """

    speeds: list[Pos] = Field(min_length=1, max_length=10)
    stalls: list[Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)]] = Field(min_length=1, max_length=10)
    kinds: list[Literal["process", "link"]] = Field(default=["process", "link"], min_length=1)
    jump_max: Pos
    speed_max: Pos
    settle: Annotated[float, Field(gt=0, le=2, allow_inf_nan=False)] = 0.3
    advisory: list[Literal["outcome", "source", "jump", "speed"]] = []


class Requirements(Strict):
    """Everything ``deploy/requirements.yaml`` holds."""

    servo: LoopRequirements
    hand: LoopRequirements
    delay_margin_factor: Annotated[float, Field(ge=1, allow_inf_nan=False)]
    delay_margin_min_samples: Annotated[float, Field(ge=1, allow_inf_nan=False)] = 1.0
    operator: OperatorArm
    configurations: Annotated[int, Field(ge=2, le=50)] = 5
    directions: Annotated[int, Field(ge=2, le=36)] = 6
    frequency_points: Annotated[int, Field(ge=500, le=20000)] = 3000
    hold_resume: HoldResume | None = None


def load_requirements(path: Path | str = DEFAULT_REQUIREMENTS) -> Requirements:
    """Load and validate a requirements file (errors name the file and the field)."""
    return load_model(path, Requirements)
