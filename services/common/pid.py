"""The servo's PID gains of one joint: the position controller runs them, the safety limits are
derived from them (services/common/limits.py), so the schema lives on the ground floor."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from contracts.fields import NonNeg, Pos


class JointGains(BaseModel):
    """PID gains of one joint: kp [N*m/rad], ki [N*m/(rad*s)], kd [N*m*s/rad], tau_d [s], feedforward."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    kp: NonNeg
    ki: NonNeg
    kd: NonNeg
    tau_d: Pos = 0.0008
    ff_velocity: NonNeg = 0.0
    ff_acceleration: NonNeg = 0.0
