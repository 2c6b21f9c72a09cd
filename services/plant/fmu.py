"""FMU co-simulation plant: the ScaraPlant FMU behind the :class:`~services.plant.interface.Plant` interface."""

from __future__ import annotations

from typing import Literal

from plant_fmu.build import build_fmu
from plant_fmu.plant import PlantInputs, PlantOutputs, ScaraFMU
from services.common.robot import RobotConfig
from services.plant.interface import HandInput, PlantReading
from services.plant.watchdog import Actuation

#: The operator's hand when there is none (released): read, never changed.
NO_HAND = HandInput((0.0, 0.0), (0.0, 0.0), False)


class FmuPlant:
    """Steps the FMU one cycle of ``dt`` [s] per call; velocity is the encoder difference, as on a board."""

    source: Literal["fmu", "board"] = "fmu"
    needs_hand = True

    def __init__(self, robot: RobotConfig, dt: float, seed: int = 0, q0: tuple[float, float] = (0.0, 0.0)) -> None:
        self.dt = dt
        self.fmu = ScaraFMU(robot, seed=seed, q0=q0, fmu_path=build_fmu())
        self._hand_engaged = False
        self._enabled = False
        self._brake = True
        self._prev_q: tuple[float, float] | None = None
        self._last = self._reading(self.fmu.outputs())

    def _reading(self, o: PlantOutputs) -> PlantReading:
        prev = self._prev_q or o.q
        qd = ((o.q[0] - prev[0]) / self.dt, (o.q[1] - prev[1]) / self.dt)
        self._prev_q = o.q
        return PlantReading(
            t=o.t,
            q=o.q,
            qd=qd,
            force_raw=o.force_sensor,
            enabled=self._enabled,
            brake=self._brake or o.brake_engaged,
            end_stop=o.end_stop[0] or o.end_stop[1],
            enabling=self._hand_engaged,
            ee=o.ee,
            contact_force=o.contact_force,
            qd_true=o.qd,
        )

    def reading(self) -> PlantReading:
        """The current sample."""
        return self._last

    def step(self, act: Actuation, hand: HandInput | None) -> PlantReading:
        """Advance one cycle with ``act`` and the operator's hand (None: released)."""
        h = hand or NO_HAND
        self._enabled, self._brake, self._hand_engaged = act.enable, act.brake, h.engaged
        torque = act.torque
        # positional, in PlantInputs' field order (torque, enable, brake, hand anchor, velocity, engaged)
        inp = PlantInputs((torque[0], torque[1]), act.enable, act.brake, h.anchor, h.velocity, h.engaged)
        self._last = self._reading(self.fmu.step(self.dt, inp))
        return self._last

    def close(self) -> None:
        """Free the FMU and its extracted files."""
        self.fmu.close()
