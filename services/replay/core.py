"""Joint trajectories played through the position controller alone (impedance disengaged).

A :class:`Trajectory` is sampled uniformly: ``q[i]`` [rad] at plant time ``t0 + i * dt`` [s].
Before ``t0`` it holds the first sample, after its end the last. It is stored as JSON so the
replay process (:mod:`services.replay.node`) can load it.

:func:`tracking_trajectory` is the offline trajectory of the position-tracking experiment
(paper Fig. 12): slow and fast minimum-jerk moves over the whole joint range.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from contracts.fields import ANGLE_MAX, TIME_MAX

FloatArray = NDArray[np.float64]

#: (target joint angles [deg], duration [s]) of the tracking trajectory's moves, from q = (0, 90) deg.
TRACKING_MOVES: tuple[tuple[tuple[float, float], float], ...] = (
    ((-90.0, 40.0), 2.5),  # slow: 36 deg/s average on joint 1
    ((90.0, 115.0), 3.5),  # slow: the whole joint-1 range, the elbow to its zone
    ((-60.0, -110.0), 1.2),  # fast: the elbow through the stretched arm to the other branch (peak 350 deg/s)
    ((0.0, 90.0), 1.4),  # fast: back to the start branch (peak 270 deg/s)
)
TRACKING_START_DEG = (0.0, 90.0)
TRACKING_HOLD = 1.0  # s at rest before the first move (the replay process connects meanwhile)
TRACKING_PAUSE = 0.3  # s at rest between moves


@dataclass
class Trajectory:
    """Joint positions ``q`` (n x 2) [rad] sampled every ``dt`` [s] from plant time ``t0`` [s]."""

    t0: float
    dt: float
    q: FloatArray

    @property
    def duration(self) -> float:
        """Length [s] from the first to the last sample."""
        return (len(self.q) - 1) * self.dt

    @property
    def t_end(self) -> float:
        """Plant time of the last sample [s]."""
        return self.t0 + self.duration

    def sample(self, t: float, speed: float = 1.0) -> tuple[tuple[float, float], tuple[float, float], bool]:
        """(q [rad], qd [rad/s], moving) at plant time ``t`` [s], played ``speed`` times as fast."""
        u = (t - self.t0) * speed / self.dt
        n = len(self.q)
        if not math.isfinite(u):  # a nonsense time or speed: hold the first sample, not moving
            u = 0.0
        if u <= 0.0 or u >= n - 1:
            row = self.q[0] if u <= 0.0 else self.q[-1]
            return (float(row[0]), float(row[1])), (0.0, 0.0), False
        i = int(u)
        a = u - i
        q0, q1 = self.q[i], self.q[i + 1]
        q = (float(q0[0] + a * (q1[0] - q0[0])), float(q0[1] + a * (q1[1] - q0[1])))
        k = speed / self.dt
        qd = (float((q1[0] - q0[0]) * k), float((q1[1] - q0[1]) * k))
        return q, qd, True

    def save(self, path: Path | str) -> Path:
        """Write as JSON; returns the path."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps({"t0": self.t0, "dt": self.dt, "q": self.q.round(9).tolist()}))
        return p

    @staticmethod
    def load(path: Path | str) -> Trajectory:
        """Read a JSON trajectory written by :meth:`save`."""
        d = json.loads(Path(path).read_text())
        q = np.asarray(d["q"], dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != 2 or len(q) < 2:
            raise ValueError(f"{path}: q must be a list of at least two [q1, q2] pairs")
        if not np.all(np.abs(q) <= ANGLE_MAX):
            raise ValueError(f"{path}: q must be finite joint angles within {ANGLE_MAX} rad")
        t0, dt = float(d["t0"]), float(d["dt"])
        if not (0.0 <= t0 <= TIME_MAX and 1e-6 <= dt <= 1.0):
            raise ValueError(f"{path}: t0 must be in [0, {TIME_MAX:g}] s and dt in [1e-6, 1] s")
        return Trajectory(t0, dt, q)


def min_jerk(q_a: FloatArray, q_b: FloatArray, duration: float, dt: float) -> FloatArray:
    """Minimum-jerk move from ``q_a`` to ``q_b`` [rad] over ``duration`` [s], sampled every ``dt``."""
    n = max(2, round(duration / dt) + 1)
    s = np.linspace(0.0, 1.0, n)
    h = 10 * s**3 - 15 * s**4 + 6 * s**5
    return np.asarray(q_a[None, :] + h[:, None] * (q_b - q_a)[None, :], dtype=np.float64)


def tracking_trajectory(dt: float = 0.001, t0: float = TRACKING_HOLD) -> Trajectory:
    """The position-tracking experiment's offline trajectory (starts and ends at TRACKING_START_DEG)."""
    q = np.radians(np.asarray(TRACKING_START_DEG, dtype=np.float64))
    parts = [q[None, :]]
    for target, duration in TRACKING_MOVES:
        qb = np.radians(np.asarray(target, dtype=np.float64))
        parts.append(min_jerk(q, qb, duration, dt)[1:])
        parts.append(np.repeat(qb[None, :], round(TRACKING_PAUSE / dt), axis=0))
        q = qb
    return Trajectory(t0, dt, np.concatenate(parts))
