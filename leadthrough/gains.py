"""The whole gains file (``deploy/gains.yaml``) and the factory that builds every core from it.

This stands above the cores: a service loads only its own section
(:func:`services.common.config.load_section`); whoever needs all of them at once — the
stability check, the experiments' analysis, the benchmarks, the tests — uses :class:`Gains`,
which also checks the sections against each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pydantic import BaseModel, ConfigDict, model_validator

from services.common.config import DEPLOY_DIR, ConfigError, load_model
from services.common.limits import SafetyLimits, limits_for
from services.common.robot import PlanarArm, RobotConfig, load_robot
from services.impedance.core import Impedance, ImpedanceConfig
from services.position.core import PositionConfig, PositionController
from services.sensor.core import ForceProcessor, SensorConfig
from services.supervisor.core import Supervisor, SupervisorConfig

DEFAULT_GAINS = DEPLOY_DIR / "gains.yaml"


class Gains(BaseModel):
    """Everything in ``gains.yaml``."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    impedance: ImpedanceConfig
    supervisor: SupervisorConfig
    position: PositionConfig
    sensor: SensorConfig = SensorConfig()

    @model_validator(mode="before")
    @classmethod
    def _no_requirements(cls, data: object) -> object:
        if isinstance(data, dict) and "stability" in data:
            raise ValueError(
                "stability: a gains file cannot set its own stability requirements; they live in "
                "deploy/requirements.yaml (check-stability --requirements F)"
            )
        return data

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
        check_fallback_damping(self.impedance, self.supervisor)
        return self

    def baseline(self) -> Gains:
        """Conventional impedance control (the paper's comparison): supervisors and safety layer off."""
        return self.model_copy(update={"impedance": self.impedance.baseline()})

    def with_predictive(self, enabled: bool) -> Gains:
        """These gains with the predictive supervisor rules on or off (``supervisor.predictive.enabled``)."""
        return self.model_copy(update={"supervisor": self.supervisor.with_predictive(enabled)})


def check_fallback_damping(impedance: ImpedanceConfig, supervisor: SupervisorConfig) -> None:
    """Raise :class:`ValueError` unless ``impedance.fallback_damping`` is at least the supervisors'
    largest outputs (B_c [N*s/m], B_j [N*m*s/rad]), the predictive rules counted even when off so
    that switching them on stays safe: a silent supervisor must never make the arm lighter."""
    fb = impedance.fallback_damping
    sup = Supervisor(supervisor.with_predictive(True) if supervisor.predictive else supervisor, (1.0, 1.0))
    b_c_max, b_j_max = sup.b_c_max, list(sup.b_j_max)
    if fb.b_c < b_c_max or any(a < b for a, b in zip(fb.b_j, b_j_max, strict=False)):
        raise ValueError(
            f"impedance.fallback_damping ({fb.b_c}, {list(fb.b_j)}) must be at least the supervisors' "
            f"largest outputs ({b_c_max}, {b_j_max}): a silent supervisor must never make the arm lighter"
        )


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


def safety_limits(robot: RobotConfig, gains: Gains, plant_rate: float = 1000.0) -> SafetyLimits:
    """The hard layer's and the safety monitor's bounds for ``robot`` and ``gains`` at the plant
    rate [Hz] (:mod:`services.common.limits`; raises ``NoMarginError`` when no margin fits)."""
    return limits_for(robot, gains.position.joints, plant_rate, gains.impedance.safety)


def make_cores(robot: RobotConfig | None = None, gains: Gains | None = None) -> Cores:
    """Build all four cores (defaults: the shipped FUM SCARA robot and gains files)."""
    robot = robot or load_robot()
    gains = gains or load_gains()
    check_compatible(robot, gains)
    arm = PlanarArm(robot)
    return Cores(
        arm=arm,
        gains=gains,
        sensor=ForceProcessor(gains.sensor, robot.force_sensor.range),
        supervisor=Supervisor(gains.supervisor, (arm.lengths[0], arm.lengths[1])),
        impedance=Impedance.for_arm(gains.impedance, arm, safety_limits(robot, gains)),
        position=PositionController(gains.position, tuple(j.motor.torque_max for j in robot.joints)),
    )
