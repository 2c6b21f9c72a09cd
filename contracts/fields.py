"""The one set of field types shared by messages and configuration models.

``Finite`` rejects NaN and inf ("Input should be a finite number"); ``Pos`` is finite and
> 0; ``NonNeg`` finite and >= 0. ``Strict`` is the base of every configuration model: unknown
keys are errors and instances are frozen.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

Finite = Annotated[float, Field(allow_inf_nan=False)]
Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class Strict(BaseModel):
    """A configuration model: unknown keys are errors, instances are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True)
