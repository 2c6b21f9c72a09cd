"""The gains file (``deploy/gains.yaml``) and the factories that build the cores from it.

Services, experiments, benchmarks, tests and the stability check all build their cores
here, from the same robot and gains files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

from services.common.config import DEPLOY_DIR, ConfigError, load_model
from services.common.robot import PlanarArm, RobotConfig, load_robot
from services.impedance.core import Impedance, ImpedanceConfig
from services.position.core import PositionConfig, PositionController
from services.sensor.core import ForceProcessor, SensorConfig
from services.supervisor.core import Supervisor, SupervisorConfig

DEFAULT_GAINS = DEPLOY_DIR / "gains.yaml"
Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class StabilityRequirements(BaseModel):
    """Margins the stability check requires, and the operator's arm range it checks against."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    gain_margin_db: NonNeg = 6.0
    phase_margin_deg: NonNeg = 45.0
    delay_margin_factor: NonNeg = 2.0
    disk_margin: NonNeg = 0.4
    hand_phase_margin_deg: NonNeg = 25.0
    hand_stiffness: tuple[NonNeg, NonNeg] = (0.0, 2000.0)
    hand_damping: NonNeg = 20.0


class Gains(BaseModel):
    """Everything in ``gains.yaml``."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    impedance: ImpedanceConfig
    supervisor: SupervisorConfig
    position: PositionConfig
    sensor: SensorConfig = SensorConfig()
    stability: StabilityRequirements = StabilityRequirements()

    @model_validator(mode="after")
    def _check(self) -> Gains:
        if len(self.supervisor.joints) != len(self.position.joints):
            raise ValueError(
                f"supervisor.joints has {len(self.supervisor.joints)} rule bases "
                f"but position.joints has {len(self.position.joints)} gain sets"
            )
        _, hi = self.supervisor.kappa_bands()
        if self.impedance.safety.kappa_min >= hi:
            raise ValueError(f"impedance.safety.kappa_min must be below the upper band {hi}")
        return self


def load_gains(path: Path | str = DEFAULT_GAINS) -> Gains:
    """Load and validate a gains YAML file (errors name the file and the field)."""
    return load_model(path, Gains)


def check_compatible(robot: RobotConfig, gains: Gains, gains_path: Path | str = "gains") -> None:
    """Raise :class:`ConfigError` when the gains do not fit the robot (joint counts)."""
    for field, n in (
        ("supervisor.joints", len(gains.supervisor.joints)),
        ("position.joints", len(gains.position.joints)),
    ):
        if n != robot.dof:
            raise ConfigError(f"{gains_path}: {field}: has {n} entries but robot {robot.name} has {robot.dof} joints")
    if robot.dof != 2:
        raise ConfigError(f"robot {robot.name}: the cores support 2-joint planar arms, got {robot.dof}")


@dataclass
class Cores:
    """One instance of each control core, built from the same robot and gains."""

    arm: PlanarArm
    gains: Gains
    sensor: ForceProcessor
    supervisor: Supervisor
    impedance: Impedance
    position: PositionController


def make_impedance(arm: PlanarArm, gains: Gains, supervisor: Supervisor | None = None) -> Impedance:
    """The impedance core for ``arm`` with ``gains`` (supervisor maxima taken from the rule bases)."""
    sup = supervisor or Supervisor(gains.supervisor, (arm.lengths[0], arm.lengths[1]))
    bj = sup.b_j_max
    return Impedance(
        gains.impedance,
        (arm.lengths[0], arm.lengths[1]),
        (float(arm.q_min[0]), float(arm.q_min[1])),
        (float(arm.q_max[0]), float(arm.q_max[1])),
        arm.q2_at_kappa(gains.impedance.safety.kappa_min),
        sup.b_c_max,
        (bj[0], bj[1]),
    )


def make_cores(robot: RobotConfig | None = None, gains: Gains | None = None) -> Cores:
    """Build all four cores (defaults: the shipped FUM SCARA robot and gains files)."""
    robot = robot or load_robot()
    gains = gains or load_gains()
    check_compatible(robot, gains)
    arm = PlanarArm(robot)
    sup = Supervisor(gains.supervisor, (arm.lengths[0], arm.lengths[1]))
    return Cores(
        arm=arm,
        gains=gains,
        sensor=ForceProcessor(gains.sensor, robot.force_sensor.range),
        supervisor=sup,
        impedance=make_impedance(arm, gains, sup),
        position=PositionController(gains.position, tuple(j.motor.torque_max for j in robot.joints)),
    )
