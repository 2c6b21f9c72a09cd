"""The one plant interface that both the FMU co-simulation and the board gateway implement."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

from contracts import MotorCommand, PlantState
from services.plant.watchdog import Actuation


@dataclass(slots=True)
class HandInput:
    """Simulated operator's hand (FMU only): anchor position [m], velocity [m/s], gripping."""

    anchor: tuple[float, float]
    velocity: tuple[float, float]
    engaged: bool


@dataclass(slots=True)
class PlantReading:
    """One sample of the plant: time [s], encoder angles [rad], velocity [rad/s], raw force [N],
    status bits and (simulation only) ground truth."""

    t: float
    q: tuple[float, ...]
    qd: tuple[float, ...]
    force_raw: tuple[float, float]
    enabled: bool
    brake: bool
    end_stop: bool
    enabling: bool
    estop: bool = False
    watchdog: bool = False
    fault: bool = False
    ee: tuple[float, float] | None = None
    contact_force: tuple[float, float] | None = None
    qd_true: tuple[float, ...] | None = None


class Plant(Protocol):
    """A plant steps one cycle at a time; the node around it is the loop's clock."""

    source: Literal["fmu", "board"]
    dt: float
    needs_hand: bool

    def reading(self) -> PlantReading:
        """The current sample (state k)."""
        ...

    def step(self, act: Actuation, hand: HandInput | None) -> PlantReading:
        """Apply ``act`` (and the hand, FMU only) for one cycle; return the next sample."""
        ...

    def close(self) -> None:
        """Release the plant (free the FMU, close sockets)."""
        ...


class ServoController(Protocol):
    """A position controller run in the plant's process (``servo: in_plant``), as ros2_control
    runs controllers in the process of the hardware interface: called once per servo cycle
    with the state just published, it returns the command for that state (same ``seq``)."""

    def step(self, st: PlantState) -> MotorCommand:
        """The command answering state ``st``."""
        ...
