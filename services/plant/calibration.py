"""Board calibration: the board's integer counts <-> SI units (pure functions of the robot YAML).

* Encoders: ``q [rad] = sign * (counts - offset) * 2 pi / (encoder_counts_per_rev * gear_ratio)``
  (counts per motor revolution and gear ratio from ``joints[i].motor``).
* DAC: ``torque [N*m, joint side] = dac_scale * counts``, counts saturated at ``dac_max_counts``.
* Force sensor: ``F [N] = force_matrix @ (adc - force_offset_counts)``, ADC saturated at
  ``adc_max_counts``.

Encoding rounds to the nearest count, so a round trip q -> counts -> q is exact for angles on
the encoder grid and within half a count otherwise; torque within half a DAC count
(``dac_scale / 2``); force within ``0.5 * sum_j |force_matrix[i][j]|`` per axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.common.robot import BoardCalibration, RobotConfig

# Used when a robot YAML has no ``board:`` section: unit signs, zero offsets, full-scale DAC at
# the torque limit, a 16-bit force ADC covering 1.25x the sensor range. [assumption]
_ADC_FULL = 32767


def default_calibration(robot: RobotConfig) -> BoardCalibration:
    """A plausible calibration for robots whose YAML has no ``board:`` section. [assumption]"""
    s = 1.25 * robot.force_sensor.range / _ADC_FULL
    return BoardCalibration(
        encoder_sign=[1] * robot.dof,
        encoder_offset_counts=[0] * robot.dof,
        dac_scale=[j.motor.torque_max / 32767 for j in robot.joints],
        force_matrix=((s, 0.0), (0.0, s)),
    )


@dataclass(frozen=True, slots=True)
class Calibration:
    """Conversions for one robot; build with :meth:`from_robot`."""

    quantum: tuple[float, ...]  # rad per encoder count, joint side
    sign: tuple[int, ...]
    offset: tuple[int, ...]
    dac_scale: tuple[float, ...]  # N*m per DAC count
    dac_max: int
    force_matrix: tuple[tuple[float, float], tuple[float, float]]  # N per ADC count
    force_inverse: tuple[tuple[float, float], tuple[float, float]]  # ADC counts per N
    force_offset: tuple[int, int]
    adc_max: int

    @classmethod
    def from_robot(cls, robot: RobotConfig) -> Calibration:
        """From the robot YAML's ``board:`` section (or :func:`default_calibration`)."""
        b = robot.board or default_calibration(robot)
        (a, bb), (c, d) = b.force_matrix
        det = a * d - bb * c
        return cls(
            quantum=tuple(
                2.0 * math.pi / (float(j.motor.encoder_counts_per_rev) * j.motor.gear_ratio) for j in robot.joints
            ),
            sign=tuple(int(s) for s in b.encoder_sign),
            offset=tuple(b.encoder_offset_counts),
            dac_scale=tuple(b.dac_scale),
            dac_max=b.dac_max_counts,
            force_matrix=((a, bb), (c, d)),
            force_inverse=((d / det, -bb / det), (-c / det, a / det)),
            force_offset=b.force_offset_counts,
            adc_max=b.adc_max_counts,
        )

    @property
    def dof(self) -> int:
        """Number of joints."""
        return len(self.quantum)

    # ---------------------------------------------------------------- encoders
    def q_from_counts(self, counts: tuple[int, ...]) -> tuple[float, ...]:
        """Joint angles [rad] from encoder counts."""
        return tuple(s * (n - o) * qq for n, s, o, qq in zip(counts, self.sign, self.offset, self.quantum, strict=True))

    def counts_from_q(self, q: tuple[float, ...]) -> tuple[int, ...]:
        """Encoder counts for joint angles [rad] (nearest count; clamped to i32)."""
        return tuple(
            _clamp(o + s * round(x / qq), 2**31 - 1)
            for x, s, o, qq in zip(q, self.sign, self.offset, self.quantum, strict=True)
        )

    # ---------------------------------------------------------------- DAC
    def dac_from_torque(self, torque: tuple[float, ...]) -> tuple[int, ...]:
        """DAC counts for joint torques [N*m] (nearest count, saturated; non-finite -> 0)."""
        m = self.dac_max
        return tuple(
            _clamp(round(t / s), m) if math.isfinite(t) else 0 for t, s in zip(torque, self.dac_scale, strict=True)
        )

    def torque_from_dac(self, dac: tuple[int, ...]) -> tuple[float, ...]:
        """Joint torques [N*m] from DAC counts (saturated at the DAC limit)."""
        m = self.dac_max
        return tuple(_clamp(n, m) * s for n, s in zip(dac, self.dac_scale, strict=True))

    # ---------------------------------------------------------------- force sensor
    def force_from_adc(self, adc: tuple[int, ...]) -> tuple[float, float]:
        """Force in the sensor frame [N] from the two ADC counts."""
        (a, b), (c, d) = self.force_matrix
        x, y = adc[0] - self.force_offset[0], adc[1] - self.force_offset[1]
        return a * x + b * y, c * x + d * y

    def adc_from_force(self, force: tuple[float, float]) -> tuple[int, int]:
        """ADC counts for a sensor-frame force [N] (nearest count, saturated; non-finite -> full scale)."""
        (a, b), (c, d) = self.force_inverse
        fx, fy = force
        m = self.adc_max
        if not (math.isfinite(fx) and math.isfinite(fy)):
            return m, m
        return (
            _clamp(self.force_offset[0] + round(a * fx + b * fy), m),
            _clamp(self.force_offset[1] + round(c * fx + d * fy), m),
        )

    def force_quantum(self) -> tuple[float, float]:
        """Worst-case force error of one ADC round trip [N] per axis (half a count through the matrix)."""
        (a, b), (c, d) = self.force_matrix
        return 0.5 * (abs(a) + abs(b)), 0.5 * (abs(c) + abs(d))


def _clamp(n: int, limit: int) -> int:
    return -limit if n < -limit else (limit if n > limit else n)
