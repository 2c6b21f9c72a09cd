"""Zenoh key expressions, parameterised by robot name: ``leadthrough/<robot>/<service>/<topic>``."""

from __future__ import annotations

import re
from dataclasses import dataclass

_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


@dataclass(frozen=True)
class Keys:
    """All key expressions of one robot's bus."""

    robot: str
    prefix: str = "leadthrough"

    def __post_init__(self) -> None:
        for what, v in (("robot", self.robot), ("prefix", self.prefix)):
            if not _NAME.match(v):
                raise ValueError(f"{what} name {v!r} may use only letters, digits, '_' and '-'")

    @property
    def root(self) -> str:
        """``leadthrough/<robot>``."""
        return f"{self.prefix}/{self.robot}"

    @property
    def plant_state(self) -> str:
        """PlantState, published by the plant every cycle."""
        return f"{self.root}/plant/state"

    @property
    def force(self) -> str:
        """ForceSample, published by the sensor service."""
        return f"{self.root}/sensor/force"

    @property
    def damping(self) -> str:
        """DampingCommand, published by the supervisor."""
        return f"{self.root}/supervisor/damping"

    @property
    def setpoint(self) -> str:
        """JointSetpoint, published by the impedance service and the replay (the mode says which)."""
        return f"{self.root}/setpoint"

    @property
    def command(self) -> str:
        """MotorCommand, published by the position controller."""
        return f"{self.root}/position/command"

    @property
    def hand(self) -> str:
        """HandCommand, published by the simulated operator."""
        return f"{self.root}/operator/hand"

    def events(self, service: str) -> str:
        """Event stream of one service."""
        return f"{self.root}/events/{service}"

    def alive(self, service: str) -> str:
        """Liveliness token of one service."""
        return f"{self.root}/alive/{service}"

    @property
    def all_alive(self) -> str:
        """Every service's liveliness token."""
        return f"{self.root}/alive/*"

    @property
    def everything(self) -> str:
        """Every key of this robot (for the recorder)."""
        return f"{self.root}/**"
