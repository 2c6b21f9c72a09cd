"""Replaying a taught path from the pendant, through the real replay service.

:func:`replay_trajectory` builds the joint trajectory the replay service plays: a hold at the
arm's present pose while the replay process starts, a minimum-jerk transit to the taught path's
first pose (joint speed at most :data:`TRANSIT_SPEED`), then the taught path; all in the
path's own time base, so the replay service's speed factor applies to the whole of it and the
transit is scaled so it always takes its own duration of real time.

:class:`ReplayRun` starts ``python -m services.runtime.process replay`` on it (the replay
identity's certificate, as ``leadthrough replay`` does) and stops it: when its trajectory is
over, when the page lets go of the replay button (hold-to-run), or when the process has not
taken over by the time the arm would have to move (:data:`JOIN_TIMEOUT`: a late joiner would
start mid-transit, i.e. with a jump, so it is cancelled instead).
"""

from __future__ import annotations

import math
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from leadthrough.experiments import analysis
from leadthrough.experiments.harness import replay_argv
from leadthrough.experiments.teach import taught_path
from leadthrough.sandbox import terminate
from services.replay.core import Trajectory, min_jerk

TRANSIT_SPEED = 0.5  # rad/s: peak joint speed of the transit to the path's start
TRANSIT_MIN = 0.4  # s: shortest transit
START_LEAD = 2.5  # s of plant time the arm holds while the replay process starts
JOIN_TIMEOUT = 2.0  # s of wall time the process has to publish its first setpoint
END_HOLD = 0.5  # s of plant time the end pose is held before the process is stopped
HOLD_TIMEOUT = 0.5  # s of plant time the arm may move without the page's hold-to-run request (sent every 50 ms)
REARM = 0.3  # s of wall time without a request after which a held button counts as let go


def load_taught(taught: Path) -> Trajectory:
    """The taught joint path of a taught run's MCAP (grip to release, every 1 ms); raises
    ValueError if nobody held the handle. Reading a recording takes a second: done ahead."""
    path, _, _ = taught_path(analysis.load_recording(taught))
    return path


def replay_trajectory(path: Trajectory, q_now: tuple[float, float], t_now: float, speed: float) -> Trajectory:
    """The trajectory to replay the taught ``path`` from the arm at ``q_now`` [rad] at plant
    time ``t_now`` [s], played ``speed`` times as fast."""
    if not (0.1 <= speed <= 4.0 and math.isfinite(t_now) and t_now >= 0):
        raise ValueError("speed must be in [0.1, 4] and the plant time known")
    dt = path.dt
    a = np.asarray(q_now, dtype=np.float64)
    b = path.q[0]
    transit = max(TRANSIT_MIN, 1.875 * float(np.max(np.abs(b - a))) / TRANSIT_SPEED)  # min-jerk peak 1.875 dq/T
    move = min_jerk(a, b, transit * speed, dt)  # in trajectory time: played at `speed` it takes `transit`
    q = np.concatenate([move, path.q[1:]])
    return Trajectory(t_now + START_LEAD, dt, q)


@dataclass
class ReplayRun:
    """One replay process and when it must end."""

    name: str
    speed: float
    trajectory: Trajectory
    proc: subprocess.Popen[bytes]
    started_wall: float
    held_t: float  # plant time [s] of the newest hold-to-run request
    joined: bool = False
    end_reason: str = ""

    @staticmethod
    def start(
        deploy: Path, host: str, name: str, traj: Trajectory, speed: float, work: Path, log: Path, t_now: float
    ) -> ReplayRun:
        """Write ``traj`` into ``work`` and start the replay service on it (stderr to ``log``)."""
        tpath = traj.save(work / f"replay-{name}.json")
        argv = replay_argv(deploy, host, tpath, speed)
        with open(log, "ab") as f:
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=f, stderr=f, start_new_session=True)
        now = time.monotonic()
        return ReplayRun(name, speed, traj, proc, now, t_now)

    @property
    def t_end(self) -> float:
        """Plant time [s] the trajectory ends, at this speed."""
        return self.trajectory.t0 + self.trajectory.duration / self.speed

    def progress(self, t: float) -> float:
        """How far through the trajectory plant time ``t`` [s] is, 0..1."""
        span = max(self.t_end - self.trajectory.t0, 1e-9)
        return min(max((t - self.trajectory.t0) / span, 0.0), 1.0)

    def due_to_end(self, t: float, now: float) -> str:
        """Why the run should end now at plant time ``t`` [s] and wall time ``now`` [s] ('' : not)."""
        if self.proc.poll() is not None:
            return f"replay process exited with {self.proc.returncode}"
        if t - self.held_t > HOLD_TIMEOUT:
            return f"replay button no longer held (no request for {t - self.held_t:.2f} s of plant time)"
        if not self.joined and now - self.started_wall > JOIN_TIMEOUT + START_LEAD:
            return "the replay service did not take over in time (cancelled before moving)"
        if not self.joined and t > self.trajectory.t0 - 0.2:
            return "the replay service did not take over before the arm had to move (cancelled)"
        if t > self.t_end + END_HOLD:
            return "done"
        return ""

    def stop(self) -> None:
        """Stop the process (SIGTERM, then SIGKILL after 2 s)."""
        terminate(self.proc, 2.0, kill_wait=2.0)
