"""The one set of field types shared by messages and configuration models.

``Finite`` rejects NaN and inf ("Input should be a finite number"); ``Pos`` is finite and
> 0; ``NonNeg`` finite and >= 0. ``Time``, ``Angle``, ``Force``, ... are the bounded fields of
messages (the bounds are the ``*_MAX`` constants below). ``Strict`` is the base of every configuration model: unknown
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


# ------------------------------------------------------------------ physical bounds of messages
# Every number on the bus is bounded: far outside normal operation, yet small enough that no
# core's arithmetic can overflow on it (squares and products of two bounded values stay finite).
# A message outside them fails validation, is dropped and counted, never reaches a core.

#: Largest time [s] a message may carry (about 32 years of plant time); times are >= 0.
TIME_MAX = 1e9
#: Largest sequence number or counter (exact in a JSON double).
COUNT_MAX = 2**53
#: Largest joint angle magnitude |q| [rad]: about four turns.
ANGLE_MAX = 25.0
#: Largest joint velocity magnitude [rad/s] (a half turn per millisecond is ~3142 rad/s).
JOINT_SPEED_MAX = 1e4
#: Largest joint torque magnitude [N*m].
TORQUE_MAX = 1e4
#: Largest force per axis [N] a force sensor may report (the FUM SCARA's range is 200 N).
FORCE_MAX = 1e4
#: Largest damping [N*s/m, N*m*s/rad] a command may carry.
DAMPING_MAX = 1e6
#: Largest Cartesian coordinate magnitude [m].
POSITION_MAX = 100.0
#: Largest Cartesian speed per axis [m/s].
SPEED_MAX = 100.0
#: Largest magnitude of an Event's free-form value.
VALUE_MAX = 1e12


Time = Annotated[float, Field(ge=0, le=TIME_MAX, allow_inf_nan=False, description=f"time [s], 0 <= t <= {TIME_MAX:g}")]
Count = Annotated[int, Field(ge=0, le=COUNT_MAX)]
Angle = Annotated[float, Field(ge=-ANGLE_MAX, le=ANGLE_MAX, allow_inf_nan=False, description="joint angle [rad]")]
JointSpeed = Annotated[
    float, Field(ge=-JOINT_SPEED_MAX, le=JOINT_SPEED_MAX, allow_inf_nan=False, description="joint velocity [rad/s]")
]
Torque = Annotated[float, Field(ge=-TORQUE_MAX, le=TORQUE_MAX, allow_inf_nan=False, description="joint torque [N*m]")]
Force = Annotated[float, Field(ge=-FORCE_MAX, le=FORCE_MAX, allow_inf_nan=False, description="force [N]")]
#: A tared force [N]: a reading minus a bias, each within the sensor range.
TaredForce = Annotated[
    float, Field(ge=-2 * FORCE_MAX, le=2 * FORCE_MAX, allow_inf_nan=False, description="tared force [N]")
]
Position = Annotated[
    float, Field(ge=-POSITION_MAX, le=POSITION_MAX, allow_inf_nan=False, description="Cartesian position [m]")
]
Speed = Annotated[
    float, Field(ge=-SPEED_MAX, le=SPEED_MAX, allow_inf_nan=False, description="Cartesian velocity [m/s]")
]
Value = Annotated[float, Field(ge=-VALUE_MAX, le=VALUE_MAX, allow_inf_nan=False)]
Damping = Annotated[float, Field(ge=0, le=DAMPING_MAX, allow_inf_nan=False, description="damping [N*s/m or N*m*s/rad]")]
