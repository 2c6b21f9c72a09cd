"""Read a run's MCAP into arrays and compute the experiments' figures of merit.

Everything here works from the recording alone (plus the robot and gains files), so
``leadthrough report`` and the experiment runner agree on every number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.common.robot import RobotConfig
from services.position.core import BRAKE, HOLD
from services.recorder.mcap_file import read_messages
from services.supervisor.core import SupervisorConfig

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def _arr(rows: list[Any], width: int | None = None) -> FloatArray:
    if width is None:
        return np.asarray(rows, dtype=np.float64)
    return np.asarray(rows, dtype=np.float64).reshape(-1, width)


@dataclass
class Recording:
    """One recorded run as arrays, by topic; times are plant times [s].

    state: t, seq, q [rad], ee [m] (ground truth), contact [N] (hand on tool), end_stop, enabling,
    sp_age [s] (age of the measurement behind the reference, NaN: none), holding (stale setpoints
    or the link watchdog holding or braking the arm), brake (engaged);
    damping: kappa [-], b_c [N*s/m], b_j [N*m*s/rad]; setpoint (ordered by time): seq, time,
    q_des [rad], qd_des [rad/s], replay (mode 'replay' or 'hold'; one per seq, the one the
    position controller takes); force: the sensor
    service's base-frame force [N]; hand: anchor [m], engaged;
    events: every Event as a dict; deadline_misses: the plant's count at the end (realtime).
    """

    path: Path
    t: FloatArray
    seq: NDArray[np.int64]
    q: FloatArray
    ee: FloatArray
    contact: FloatArray
    end_stop: BoolArray
    enabling: BoolArray
    sp_age: FloatArray
    holding: BoolArray
    td: FloatArray
    kappa: FloatArray
    b_c: FloatArray
    b_j: FloatArray
    sp_seq: NDArray[np.int64]
    sp_t: FloatArray
    q_des: FloatArray
    qd_des: FloatArray
    sp_replay: BoolArray
    tf: FloatArray
    force: FloatArray
    th: FloatArray
    anchor: FloatArray
    engaged: BoolArray
    events: list[dict[str, Any]] = field(default_factory=list)
    safety_stop: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # the monitor holds the arm
    brake: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # the plant's brake engaged
    deadline_misses: int = 0  # the plant's count at the last recorded state (realtime runs)

    @property
    def duration(self) -> float:
        """Plant time covered [s]."""
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def zone_events(self, zone: str) -> list[dict[str, Any]]:
        """The supervisor's 'zone_entered' events of ``zone`` ('singularity', 'joint1', 'joint2')."""
        return [e for e in self.events if e.get("kind") == "zone_entered" and e.get("zone") == zone]


_State = tuple[float, int, float, float, float, float, float, float, bool, bool, float, bool, bool, bool]
_Setpoint = tuple[int, float, float, float, float, float, bool]


@dataclass
class _Rows:
    """A recording's messages as rows, by topic, while it is read (:func:`load_recording`)."""

    st: list[_State] = field(default_factory=list)
    dmp: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    sp_at: dict[int, _Setpoint] = field(default_factory=dict)  # by seq: the setpoint the servo takes
    frc: list[tuple[float, float, float]] = field(default_factory=list)
    hnd: list[tuple[float, float, float, bool]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    misses: tuple[int, int] = (-1, 0)  # (seq, deadline misses) of the newest state

    def add(self, topic: str, m: dict[str, Any]) -> None:
        """File one message of ``topic`` under its row list."""
        tail = topic.split("/", 2)[-1]  # the key below leadthrough/<robot>/
        if tail == "plant/state":
            self._state(m)
        elif tail == "supervisor/damping":
            self.dmp.append((m["time"], m["kappa"], m["b_c"], m["b_j"][0], m["b_j"][1]))
        elif tail == "setpoint":
            self._setpoint(m)
        elif tail == "sensor/force":
            self.frc.append((m["time"], m["force"][0], m["force"][1]))
        elif tail == "operator/hand":
            self.hnd.append((m["time"], m["anchor"][0], m["anchor"][1], m["engaged"]))
        elif tail.startswith("events/"):
            self.events.append({**m, "service": tail[len("events/") :]})  # the sender is the key, not a field

    def _state(self, m: dict[str, Any]) -> None:
        tr = m.get("truth") or {}
        ee = tr.get("ee") or (math.nan, math.nan)
        cf = tr.get("contact_force") or (0.0, 0.0)
        s = m["status"]
        if m["seq"] > self.misses[0]:
            self.misses = (m["seq"], int(s.get("deadline_misses", 0)))
        ap = m.get("applied") or {}
        age = ap.get("setpoint_age")
        self.st.append(
            (
                m["time"],
                m["seq"],
                m["q"][0],
                m["q"][1],
                ee[0],
                ee[1],
                cf[0],
                cf[1],
                s["end_stop"],
                s["enabling"],
                math.nan if age is None else float(age),
                bool(ap.get("holding", False)),
                bool(s.get("safety_stop", False)),
                bool(s.get("brake", True)),
            )
        )

    def _setpoint(self, m: dict[str, Any]) -> None:
        replay = m.get("mode", "guiding") in ("replay", "hold")
        old = self.sp_at.get(m["seq"])
        if old is None or replay or not old[6]:  # the position controller takes a replay's over the impedance's
            qd = m.get("qd_des") or (0.0, 0.0)
            self.sp_at[m["seq"]] = (m["seq"], m["time"], m["q_des"][0], m["q_des"][1], qd[0], qd[1], replay)

    def recording(self, path: Path | str) -> Recording:
        """The rows sorted by time (states by seq) and turned into arrays."""
        st, sps = sorted(self.st, key=lambda r: r[1]), sorted(self.sp_at.values(), key=lambda r: (r[1], r[0]))
        hnd = sorted(self.hnd, key=lambda r: r[0])
        events = sorted(self.events, key=lambda e: (e.get("time", 0.0), e.get("seq", 0)))
        sa = _arr([r[:8] for r in st], 8)
        da = _arr(sorted(self.dmp, key=lambda r: r[0]), 5)
        pa = _arr([r[:6] for r in sps], 6)
        fa = _arr(sorted(self.frc, key=lambda r: r[0]), 3)
        ha = _arr([r[:3] for r in hnd], 3)
        return Recording(
            path=Path(path),
            t=sa[:, 0],
            seq=sa[:, 1].astype(np.int64),
            q=sa[:, 2:4],
            ee=sa[:, 4:6],
            contact=sa[:, 6:8],
            end_stop=np.asarray([r[8] for r in st], dtype=bool),
            enabling=np.asarray([r[9] for r in st], dtype=bool),
            sp_age=np.asarray([r[10] for r in st], dtype=np.float64),
            holding=np.asarray([r[11] for r in st], dtype=bool),
            safety_stop=np.asarray([r[12] for r in st], dtype=bool),
            brake=np.asarray([r[13] for r in st], dtype=bool),
            td=da[:, 0],
            kappa=da[:, 1],
            b_c=da[:, 2],
            b_j=da[:, 3:5],
            sp_seq=pa[:, 0].astype(np.int64),
            sp_t=pa[:, 1],
            q_des=pa[:, 2:4],
            qd_des=pa[:, 4:6],
            sp_replay=np.asarray([r[6] for r in sps], dtype=bool),
            tf=fa[:, 0],
            force=fa[:, 1:3],
            th=ha[:, 0],
            anchor=ha[:, 1:3],
            engaged=np.asarray([r[3] for r in hnd], dtype=bool),
            events=events,
            deadline_misses=self.misses[1],
        )


def load_recording(path: Path | str) -> Recording:
    """Read every message of a run's MCAP (a truncated file is read up to its last chunk)."""
    rows = _Rows()
    for topic, m in read_messages(path):
        rows.add(topic, m)
    return rows.recording(path)


def rising_edges(flags: BoolArray) -> int:
    """Number of False -> True transitions (a True first sample counts)."""
    if len(flags) == 0:
        return 0
    f = flags.astype(np.int8)
    return int(f[0] + np.count_nonzero(np.diff(f) == 1))


def _r(x: float, nd: int = 4) -> float:
    return round(float(x), nd)


def kappa_bands(sup: SupervisorConfig) -> tuple[float, float]:
    """(lower, upper) band of the singularity FLC."""
    return sup.kappa_bands()


def singularity_metrics(run: Recording, sup: SupervisorConfig) -> dict[str, Any]:
    """Cartesian damping events, minimum kappa and whether it went below the lower band."""
    low, _ = kappa_bands(sup)
    kmin = float(run.kappa.min()) if len(run.kappa) else math.nan
    return {
        "cartesian_damping_events": len(run.zone_events("singularity")),
        "min_kappa": _r(kmin),
        "crossed_kappa_low": bool(kmin < low),
        "joint_damping_events": [len(run.zone_events("joint1")), len(run.zone_events("joint2"))],
        "max_abs_joint_deg": max_abs_joint_deg(run),
        "max_b_c": _r(float(run.b_c.max()) if len(run.b_c) else 0.0, 1),
    }


def max_abs_joint_deg(run: Recording) -> list[float]:
    """Largest |q_i| [deg] reached, per joint."""
    return [_r(math.degrees(float(np.abs(run.q[:, i]).max())), 2) for i in range(2)]


def joint_limit_metrics(run: Recording, sup: SupervisorConfig) -> dict[str, Any]:
    """Joint damping events per joint, max |theta| per joint, end-stop contacts; kappa for reference."""
    kmin = float(run.kappa.min()) if len(run.kappa) else math.nan
    return {
        "joint_damping_events": [len(run.zone_events("joint1")), len(run.zone_events("joint2"))],
        "max_abs_joint_deg": max_abs_joint_deg(run),
        "end_stop_contacts": rising_edges(run.end_stop),
        "cartesian_damping_events": len(run.zone_events("singularity")),
        "min_kappa": _r(kmin),
        "max_b_j": [_r(float(run.b_j[:, i].max()) if len(run.b_j) else 0.0, 2) for i in range(2)],
    }


def safety_stops(run: Recording) -> int:
    """Safety stops the plant's monitor made (its Events of kind ``safety`` that stop the arm)."""
    stop = "safety stop:"  # the monitor's stop line (its release line says "released")
    return sum(1 for e in run.events if e.get("kind") == "safety" and str(e.get("detail", "")).startswith(stop))


def to_range_end_deg(run: Recording, ranges_deg: list[tuple[float, float]]) -> list[float]:
    """Closest approach of each joint to its range end [deg] (negative: past it) over the run."""
    out = []
    for i, (lo, hi) in enumerate(ranges_deg):
        q = np.degrees(run.q[:, i]) if len(run.q) else np.array([0.0])
        out.append(_r(float(min(hi - q.max(), q.min() - lo)), 3))
    return out


def stubborn_metrics(
    run: Recording, kappa_min: float, kappa_low: float, ranges_deg: list[tuple[float, float]]
) -> dict[str, Any]:
    """The safety layer's promises, each counted on its own: end-stop contacts, kappa below
    ``kappa_min`` and below the paper's lower band ``kappa_low``, the monitor's safety stops;
    beside them the closest approaches (degrees to each range end, the least kappa)."""
    kmin = float(run.kappa.min()) if len(run.kappa) else math.nan
    return {
        "end_stop_contacts": rising_edges(run.end_stop),
        "min_kappa": _r(kmin, 5),
        "kappa_min": kappa_min,
        "below_kappa_min": bool(kmin < kappa_min),
        "below_kappa_band": bool(kmin < kappa_low),
        "safety_stops": safety_stops(run),
        "to_range_end_deg": to_range_end_deg(run, ranges_deg),
        "max_abs_joint_deg": max_abs_joint_deg(run),
        "max_contact_force_n": _r(float(np.hypot(run.contact[:, 0], run.contact[:, 1]).max()), 1),
    }


def reference_at_states(run: Recording) -> tuple[BoolArray, FloatArray]:
    """(replay, r [rad] n x 2): at every recorded state, whether a replay's setpoint drove and
    the reference the position controller reconstructs from the newest setpoint due then
    (``q_des + qd_des (t - t_s)``; the blending of :class:`~services.position.core.Reference`
    lasts one chain period and is left out)."""
    n = len(run.t)
    r = np.full((n, 2), np.nan)
    replay = np.zeros(n, dtype=bool)
    if not len(run.sp_t):
        return replay, r
    j = np.searchsorted(run.sp_t, run.t + 1e-9, side="right") - 1
    ok = j >= 0
    jj = j[ok]
    lead = (run.t[ok] - run.sp_t[jj])[:, None]
    r[ok] = run.q_des[jj] + run.qd_des[jj] * lead
    replay[ok] = run.sp_replay[jj]
    return replay, r


def tracking_errors(run: Recording) -> tuple[FloatArray, FloatArray]:
    """(t [s], e [rad] n x 2): the position controller's error r - q at every cycle a replay's
    setpoint drove (r: :func:`reference_at_states`)."""
    replay, r = reference_at_states(run)
    return run.t[replay], r[replay] - run.q[replay]


def link_watchdog(run: Recording) -> dict[str, Any]:
    """What the operator felt of the position controller's link watchdog
    (:class:`services.position.core.GuidingLatch`): ``holds`` and ``brakes`` (its Events that
    begin with ``hold:`` and ``brake:``) and the plant time [s] spent in each while the enabling
    switch was held: ``hold_s`` (held at the measured pose, brake off) and ``brake_s`` (braked,
    not by the safety monitor)."""
    said = [str(e.get("detail", "")) for e in run.events if e.get("kind") == "watchdog"]
    n = len(run.t)
    ok = n > 1 and len(run.brake) == n and len(run.safety_stop) == n
    hold_s = brake_s = 0.0
    if ok:
        dt = np.diff(run.t)
        on = run.enabling[1:] & ~run.safety_stop[1:]
        hold_s = float(np.sum(dt[on & run.holding[1:] & ~run.brake[1:]]))
        brake_s = float(np.sum(dt[on & run.brake[1:]]))
    return {
        "holds": sum(d.startswith(HOLD) for d in said),
        "hold_s": _r(hold_s, 3),
        "brakes": sum(d.startswith(BRAKE) for d in said),
        "brake_s": _r(brake_s, 3),
    }


def chain_figures(run: Recording) -> dict[str, Any]:
    """The hand chain seen from the servo loop, over the guiding cycles (enabling switch held):
    ``chain_lag_ms`` p50/p99 (age of the measurement behind the reference at each cycle) and
    ``stale_setpoint_fraction`` (cycles the position controller held on stale setpoints) and
    the link watchdog's holds and brakes (:func:`link_watchdog`).
    Cycles in a safety stop are not guiding (the monitor holds the arm; they are counted as
    safety stops)."""
    guiding = run.enabling & ~run.safety_stop if len(run.safety_stop) == len(run.enabling) else run.enabling
    g = guiding & np.isfinite(run.sp_age)
    if not g.any():
        return {
            "chain_lag_ms": [math.nan, math.nan],
            "stale_setpoint_fraction": 0.0,
            "guiding_cycles": 0,
            **link_watchdog(run),
        }
    age = run.sp_age[g] * 1e3
    stale = float(run.holding[guiding].mean())
    return {
        "chain_lag_ms": [_r(float(np.percentile(age, 50)), 2), _r(float(np.percentile(age, 99)), 2)],
        "stale_setpoint_fraction": _r(stale, 5),
        "guiding_cycles": int(guiding.sum()),
        **link_watchdog(run),
    }


def tracking_metrics(run: Recording) -> dict[str, Any]:
    """rms and max position error per joint [deg] over the replayed part of the run."""
    _, e = tracking_errors(run)
    if len(e) == 0:
        return {"rms_error_deg": [math.nan, math.nan], "max_error_deg": [math.nan, math.nan], "samples": 0}
    rms = np.degrees(np.sqrt((e**2).mean(axis=0)))
    mx = np.degrees(np.abs(e).max(axis=0))
    return {
        "rms_error_deg": [_r(float(v)) for v in rms],
        "max_error_deg": [_r(float(v)) for v in mx],
        "samples": len(e),
    }


def fk_points(q: FloatArray, robot: RobotConfig) -> FloatArray:
    """Tool points [m] (n x 2) of joint angles ``q`` [rad] (n x 2)."""
    l1, l2 = robot.links[0].length, robot.links[1].length
    a = q[:, 0]
    b = q[:, 0] + q[:, 1]
    return np.stack([l1 * np.cos(a) + l2 * np.cos(b), l1 * np.sin(a) + l2 * np.sin(b)], axis=1)
