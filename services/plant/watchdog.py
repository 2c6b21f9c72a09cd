"""Plant-side command watchdog (pure): stale or missing motor commands mean torque off and brake.

The plant applies the newest valid MotorCommand as long as it answers a state no older than
``stale_after`` [s] of plant time; otherwise it disables the motors and engages the brake.
A stop (the pendant's stop button, :meth:`CommandWatchdog.stop`) does the same for good: it is
latched until the plant restarts, whatever commands come.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True)
class Actuation:
    """What the plant applies for one cycle: joint torque [N*m], motor enable, brake."""

    torque: tuple[float, ...]
    enable: bool
    brake: bool


class CommandWatchdog:
    """Keeps the newest motor command and decides what is safe to apply at plant time ``t``."""

    def __init__(self, dof: int, stale_after: float) -> None:
        if not stale_after > 0:
            raise ValueError(f"stale_after must be > 0 s, got {stale_after}")
        self.dof = dof
        self.stale_after = stale_after
        self._torque: tuple[float, ...] = (0.0,) * dof
        self._enable = False
        self._brake = True
        self._time = -math.inf
        self._seq = -1
        self.stopped = False

    def accept(self, seq: int, t: float, torque: tuple[float, ...], enable: bool, brake: bool) -> bool:
        """Take a command answering state ``seq`` at plant time ``t`` [s]; older ones are ignored."""
        if seq <= self._seq:
            return False
        if len(torque) != self.dof or not math.isfinite(sum(torque)):
            return False
        self._seq, self._time = seq, t
        self._torque, self._enable, self._brake = tuple(torque), enable, brake
        return True

    @property
    def last_seq(self) -> int:
        """Sequence number of the newest accepted command (-1: none)."""
        return self._seq

    def stop(self) -> bool:
        """Latch torque off and brake on (until the plant restarts); True if it was not stopped yet."""
        was, self.stopped = self.stopped, True
        return not was

    def decide(self, t: float) -> tuple[Actuation, bool]:
        """The actuation for plant time ``t`` [s] and whether the command was stale (a stopped
        plant: torque off, brake on, and not stale)."""
        if self.stopped:
            return Actuation((0.0,) * self.dof, False, True), False
        if t - self._time > self.stale_after + 1e-9:
            return Actuation((0.0,) * self.dof, False, True), True
        return Actuation(self._torque, self._enable, self._brake), False
