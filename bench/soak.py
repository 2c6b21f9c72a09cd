"""Soak: realtime guiding in loops for minutes, and what a user of the arm would notice.

The simulated operator plays ``deploy/scenarios/soak.yaml`` (reactive: out towards the
stretched-arm singularity, home, the elbow folded into joint 2's zone, home, over and over) on
the real distributed system in realtime (the ``leadthrough up`` path through
:func:`leadthrough.experiments.harness.run_system`: the Launcher, real processes, Zenoh, the FMU
plant), for ``--minutes`` of plant time, optionally beside bench/steal.py's CPU thief
(``--steal PCT``). It reports:

* **holds and brakes** of the position controller's link watchdog: from its LoopStats extra
  (``holds``, ``hold_s``, ``brakes``, ``brake_s``: totals since start, in the servo loop's
  service, the plant with ``servo: in_plant``); without them from the recording as
  :func:`leadthrough.experiments.analysis.link_watchdog` counts them: its Event lines (``hold: ``,
  ``brake: ``) and the plant time [s] its states show held or braked while the enabling switch
  was pressed. Per minute of plant time, and the total time;
* the plant's **overruns** and **deadline misses** (its closing Event);
* **RSS growth** per process (each service, each router and the launcher, which is this
  process): VmRSS from /proc at 1 min after the start (``--rss-after``) and at the end, as MB
  (2^20 bytes) per 10 min;
* **messages lost by the recorder**: its LoopStats extra ``lost_states``, ``lost_setpoints``
  (n/a without them), and independently the plant states in the recording against the cycles
  the plant ran, the setpoints against the chain ticks;
* the **stale** fraction of guiding cycles, the **tool speed** while guiding (p99, max) against
  the reduced-speed limit ``impedance.reduced_speed``, the **damping events** (the supervisor's zone
  entries) and the end-stop contacts.

Run: ``python -m bench.soak`` (10 min; writes the table into docs/benchmarks.md, block ``soak``,
or ``soak-steal`` with a thief; ``--no-readme`` to print only; ``--minutes M``, ``--steal PCT``,
``--rss-after S`` for a later RSS baseline, ``--keep DIR`` to keep the recording and log).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import tempfile
import threading
import time
from array import array
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench._readme import update_readme
from bench.steal import overruns, thief_priority, thieves
from leadthrough.experiments.harness import run_system
from leadthrough.gains import load_gains
from leadthrough.sandbox import isolated_deploy
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy
from services.operator.core import SCENARIO_DIR, load_scenario
from services.position.core import BRAKE, HOLD
from services.recorder.mcap_file import read_messages
from services.runtime.options import ServiceOptions

SCENARIO = SCENARIO_DIR / "soak.yaml"
#: The link watchdog's totals in its service's LoopStats extra.
WATCHDOG_KEYS = ("holds", "hold_s", "brakes", "brake_s")
#: The recorder's own loss counts in its LoopStats extra.
RECORDER_KEYS = ("lost_states", "lost_setpoints")
RSS_AFTER = 60.0  # s of wall time after the start: the first RSS sample (start-up is over)
RSS_EVERY = 5.0  # s of wall time between RSS samples
MB = 1024.0 * 1024.0  # bytes
THIEF_MARGIN = 120.0  # s a thief may outlive the run's plant time (start-up, stop)
THIEF_LIMIT = 3600.0  # s: the longest a thief runs (bench/steal.py's bound)
_CLOSING = re.compile(r"\bcycles (\d+), deadline misses (\d+)")


# ---------------------------------------------------------------------- the recording
@dataclass
class Tally:
    """What one pass over a recording counts (:meth:`add` per message, in file order).

    Guiding cycles are the states with the enabling switch held and no safety stop (as
    :func:`leadthrough.experiments.analysis.chain_figures` counts them). Times are plant times [s].
    """

    chain_every: int = 5  # plant cycles per chain tick
    states: int = 0  # plant states recorded (duplicates included)
    state_seqs: set[int] = field(default_factory=set)
    setpoint_seqs: set[int] = field(default_factory=set)  # the hand chain's setpoints (not a replay's)
    t_first: float = math.inf
    t_last: float = -math.inf
    guiding: int = 0
    stale: int = 0  # guiding cycles the controller held on stale setpoints
    hold_s: float = 0.0  # guiding, held at the measured pose (brake off)
    brake_s: float = 0.0  # guiding, braked
    end_stop_edges: int = 0
    speeds: array[float] = field(default_factory=lambda: array("d"))  # tool speed [m/s] while guiding
    deadline_misses: int = 0  # the newest state's count
    kappa_min: float = math.inf
    events: list[dict[str, Any]] = field(default_factory=list)
    stats: dict[str, dict[str, Any]] = field(default_factory=dict)  # newest LoopStats per service
    _prev: tuple[int, float, float, float, bool, bool] | None = field(default=None, init=False)  # seq, t, ee, ...
    _newest_seq: int = field(default=-1, init=False)

    def add(self, topic: str, m: dict[str, Any]) -> None:
        """Count message ``m`` of ``topic`` (``leadthrough/<robot>/<key>``)."""
        tail = topic.split("/", 2)[-1]
        if tail == "plant/state":
            self._state(m)
        elif tail == "setpoint":
            if m.get("mode", "guiding") not in ("replay", "hold"):
                self.setpoint_seqs.add(int(m["seq"]))
        elif tail == "supervisor/damping":
            self.kappa_min = min(self.kappa_min, float(m["kappa"]))
        elif tail.startswith("events/"):
            self.events.append({**m, "service": tail[len("events/") :]})
        elif tail.startswith("stats/"):
            svc = tail[len("stats/") :]
            old = self.stats.get(svc)
            if old is None or int(m.get("seq", 0)) >= int(old.get("seq", 0)):
                self.stats[svc] = m

    def _state(self, m: dict[str, Any]) -> None:
        s = m.get("status") or {}
        ap = m.get("applied") or {}
        ee = (m.get("truth") or {}).get("ee") or (math.nan, math.nan)
        seq, t = int(m["seq"]), float(m["time"])
        holding, end_stop = bool(ap.get("holding", False)), bool(s.get("end_stop", False))
        guiding = bool(s.get("enabling", False)) and not bool(s.get("safety_stop", False))
        self.states += 1
        self.state_seqs.add(seq)
        self.t_first, self.t_last = min(self.t_first, t), max(self.t_last, t)
        if seq > self._newest_seq:
            self._newest_seq, self.deadline_misses = seq, int(s.get("deadline_misses", 0))
        if guiding:
            self.guiding += 1
            self.stale += holding
        p = self._prev
        self.end_stop_edges += end_stop and (p is None or not p[5])
        if p is not None and seq == p[0] + 1 and t > p[1] and guiding:
            dt = t - p[1]
            if bool(s.get("brake", True)):
                self.brake_s += dt
            elif holding:
                self.hold_s += dt
            v = math.hypot(ee[0] - p[2], ee[1] - p[3]) / dt
            if math.isfinite(v):
                self.speeds.append(v)
        self._prev = (seq, t, float(ee[0]), float(ee[1]), holding, end_stop)

    @property
    def duration(self) -> float:
        """Plant time the states cover [s]."""
        return max(self.t_last - self.t_first, 0.0) if self.states else 0.0


def scan(messages: Iterable[tuple[str, dict[str, Any]]], chain_every: int) -> Tally:
    """One pass over (topic, message) pairs (:func:`services.recorder.mcap_file.read_messages`)."""
    tally = Tally(chain_every=chain_every)
    for topic, m in messages:
        tally.add(topic, m)
    return tally


def closing(events: list[dict[str, Any]]) -> tuple[int, int] | None:
    """(cycles, deadline misses) from the plant's closing Event (``cycles N, deadline misses M``), or None."""
    found = None
    for e in events:
        m = _CLOSING.search(str(e.get("detail", ""))) if e.get("service") == "plant" else None
        if m is not None:
            found = int(m.group(1)), int(m.group(2))
    return found


# ---------------------------------------------------------------------- processes
@dataclass
class RssTrack:
    """One process's resident set: the first sample at or after ``RSS_AFTER`` and the newest
    (wall times [s] since the sampler started, sizes [bytes]); ``restarts``: new PIDs seen."""

    pid: int
    t0: float
    rss0: int
    t1: float
    rss1: int
    restarts: int = 0

    def growth_mb_per_10min(self) -> float | None:
        """RSS growth [MB] per 10 min of wall time between the two samples (None: under 10 s apart)."""
        span = self.t1 - self.t0
        return (self.rss1 - self.rss0) / MB * 600.0 / span if span >= 10.0 else None


def vm_rss(pid: int) -> int | None:
    """VmRSS [bytes] of process ``pid`` from /proc, or None (gone, no such line)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    m = re.search(r"^VmRSS:\s+(\d+)\s+kB", text, re.M)
    return int(m.group(1)) * 1024 if m else None


def service_label(argv: list[str]) -> str | None:
    """``NAME`` of a ``python -m services.runtime.process NAME ... --host HOST`` command line
    (``NAME@HOST`` unless the host is ``local``), or None for any other process."""
    try:
        i = argv.index("services.runtime.process")
        name = argv[i + 1]
    except (ValueError, IndexError):
        return None
    host = argv[argv.index("--host") + 1] if "--host" in argv[:-1] else "local"
    return name if host == "local" else f"{name}@{host}"


def children(ppid: int) -> dict[int, str]:
    """The service and router processes whose parent is ``ppid``: {pid: label}."""
    out: dict[int, str] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2 :].split()  # after "pid (comm) ": state, ppid, ...
        if len(fields) > 1 and int(fields[1]) == ppid:
            label = service_label([a.decode(errors="replace") for a in argv if a])
            if label is not None:
                out[int(d.name)] = label
    return out


class RssSampler(threading.Thread):
    """Samples the VmRSS of this process (``launcher``) and of its service and router children
    every ``every`` [s] of wall time; the baseline is each one's first sample at or after
    ``after`` [s] (a restarted process starts a new baseline and counts a restart)."""

    def __init__(self, after: float = RSS_AFTER, every: float = RSS_EVERY) -> None:
        super().__init__(daemon=True, name="rss-sampler")
        self.after, self.every = after, every
        self.tracks: dict[str, RssTrack] = {}
        self._halt = threading.Event()
        self._t0 = time.monotonic()

    def sample(self) -> None:
        """One sample of every process, if past ``after``."""
        t = time.monotonic() - self._t0
        if t < self.after:
            return
        procs = {os.getpid(): "launcher", **children(os.getpid())}
        for pid, label in procs.items():
            rss = vm_rss(pid)
            if rss is None:
                continue
            tr = self.tracks.get(label)
            if tr is None or tr.pid != pid:
                restarts = 0 if tr is None else tr.restarts + 1
                self.tracks[label] = RssTrack(pid, t, rss, t, rss, restarts)
            else:
                tr.t1, tr.rss1 = t, rss

    def run(self) -> None:
        """Sample until stopped."""
        while not self._halt.wait(self.every):
            self.sample()

    def stop(self) -> None:
        """Stop sampling (the last sample is the newest taken while the processes ran)."""
        self._halt.set()
        self.join()


# ---------------------------------------------------------------------- figures
def summarize(t: Tally, rss: dict[str, RssTrack], max_speed: float, servo_service: str = "plant") -> dict[str, Any]:
    """The soak's figures from a recording's :class:`Tally` and the processes' RSS tracks.

    ``max_speed`` [m/s]: the reduced-speed limit; ``servo_service``: where the position
    controller runs (``plant`` with ``servo: in_plant``, else ``position``), whose LoopStats
    carry the link watchdog's totals."""
    minutes = max(t.duration, 1e-9) / 60.0
    said = [str(e.get("detail", "")) for e in t.events if e.get("kind") == "watchdog"]
    extra = (t.stats.get(servo_service) or {}).get("extra") or {}
    if all(k in extra for k in WATCHDOG_KEYS):
        source = f"{servo_service} LoopStats"
        holds, hold_s = int(extra["holds"]), float(extra["hold_s"])
        brakes, brake_s = int(extra["brakes"]), float(extra["brake_s"])
    else:
        source = "Events and states"
        holds = sum(d.startswith(HOLD) for d in said)
        brakes = sum(d.startswith(BRAKE) for d in said)
        hold_s, brake_s = t.hold_s, t.brake_s
    rec = (t.stats.get("recorder") or {}).get("extra") or {}
    end = closing(t.events)
    cycles = end[0] if end is not None else (max(t.state_seqs) if t.state_seqs else -1)
    states_run = cycles + 1  # states 0..cycles
    ticks = cycles // t.chain_every + 1 if cycles >= 0 else 0  # chain ticks 0, every, ... <= cycles
    speeds = np.frombuffer(t.speeds, dtype=np.float64) if len(t.speeds) else np.zeros(1)
    zones: dict[str, int] = {}
    for e in t.events:
        if e.get("kind") == "zone_entered":
            zones[str(e.get("zone"))] = zones.get(str(e.get("zone")), 0) + 1
    return {
        "plant_s": t.duration,
        "minutes": minutes,
        "watchdog_source": source,
        "holds": holds,
        "hold_s": hold_s,
        "brakes": brakes,
        "brake_s": brake_s,
        "holds_per_min": holds / minutes,
        "brakes_per_min": brakes / minutes,
        "cycles": cycles,
        "overruns": overruns(t.events),
        "deadline_misses": end[1] if end is not None else t.deadline_misses,
        "recorder_lost_states": rec.get("lost_states"),
        "recorder_lost_setpoints": rec.get("lost_setpoints"),
        "states_expected": states_run,
        "states_recorded": len(t.state_seqs),
        "states_missing": max(states_run - len(t.state_seqs), 0),
        "ticks": ticks,
        "setpoints_recorded": len(t.setpoint_seqs),
        "setpoints_missing": max(ticks - len(t.setpoint_seqs), 0),
        "stale": t.stale / t.guiding if t.guiding else 0.0,
        "guiding_cycles": t.guiding,
        "v_p99": float(np.percentile(speeds, 99)),
        "v_max": float(speeds.max()),
        "max_speed": max_speed,
        "zones": zones,
        "damping_events": sum(zones.values()),
        "end_stop_contacts": t.end_stop_edges,
        "kappa_min": t.kappa_min,
        "rss": {
            k: {"mb0": r.rss0 / MB, "mb1": r.rss1 / MB, "per10": r.growth_mb_per_10min(), "restarts": r.restarts}
            for k, r in sorted(rss.items())
        },
    }


def _n(x: Any, fmt: str = "d") -> str:
    return "n/a" if x is None else format(x, fmt)


def table(s: dict[str, Any]) -> str:
    """The figures as two markdown tables (the run's, then RSS per process)."""
    z = s["zones"]
    rows = [
        ("plant time", f"{s['plant_s']:.0f} s ({s['cycles']} cycles)"),
        (
            "damping events (zone entries)",
            f"{s['damping_events']}: singularity {z.get('singularity', 0)}, joint 1 {z.get('joint1', 0)}, "
            f"joint 2 {z.get('joint2', 0)}; min κ {s['kappa_min']:.3f}",
        ),
        ("end-stop contacts", str(s["end_stop_contacts"])),
        ("holds", f"{s['holds']} ({s['holds_per_min']:.2f} /min), {s['hold_s'] * 1e3:.0f} ms held"),
        ("brakes", f"{s['brakes']} ({s['brakes_per_min']:.2f} /min), {s['brake_s'] * 1e3:.0f} ms braked"),
        ("plant overruns, deadline misses", f"{s['overruns']}, {s['deadline_misses']} of {s['cycles']} cycles"),
        (
            "lost by the recorder (its LoopStats)",
            f"states {_n(s['recorder_lost_states'], '.0f')}, setpoints {_n(s['recorder_lost_setpoints'], '.0f')}",
        ),
        (
            "missing in the recording (not published, or lost)",
            f"states {s['states_missing']} of {s['states_expected']}, setpoints {s['setpoints_missing']} of "
            f"{s['ticks']} chain ticks",
        ),
        ("stale setpoints", f"{100 * s['stale']:.3f} % of {s['guiding_cycles']} guiding cycles"),
        (
            "tool speed while guiding p99, max",
            f"{s['v_p99']:.3f}, {s['v_max']:.3f} m/s (reduced-speed limit {s['max_speed']:.2f} m/s)",
        ),
    ]
    lines = ["| figure | value |", "| --- | --- |", *(f"| {a} | {b} |" for a, b in rows)]
    lines += [
        "",
        "| process | RSS at the baseline [MB] | RSS at the end [MB] | growth [MB / 10 min] |",
        "| --- | ---: | ---: | ---: |",
    ]
    for name, r in s["rss"].items():
        per10 = "n/a" if r["per10"] is None else f"{r['per10']:+.2f}"
        again = f" (restarted {r['restarts']}×)" if r["restarts"] else ""
        lines.append(f"| {name}{again} | {r['mb0']:.1f} | {r['mb1']:.1f} | {per10} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------- the run
def run_soak(
    minutes: float, steal: float, work: Path, rss_after: float = RSS_AFTER
) -> tuple[dict[str, Any], str, float]:
    """Run the soak for ``minutes`` of plant time beside a thief taking ``steal`` (0-0.9) of
    every core, the RSS baseline ``rss_after`` [s] of wall time after the start (at most half
    the run); return (figures, thief kind, wall time [s])."""
    dep = isolated_deploy(DEPLOY_DIR / "single-host.yaml", work, mode="realtime")
    loaded = load_deploy(dep)
    d = loaded.deploy
    max_speed = load_gains(loaded.gains_path).impedance.reduced_speed
    sc = load_scenario(SCENARIO)
    assert sc.q0_deg is not None
    duration = 60.0 * minutes
    opts = ServiceOptions(
        duration=duration,
        record=str(work / "soak.mcap"),
        scenario=str(SCENARIO),
        q0=(math.radians(sc.q0_deg[0]), math.radians(sc.q0_deg[1])),
        state_dir=str(work / "state"),
    )
    sampler = RssSampler(after=min(rss_after, duration / 2.0))
    t0 = time.monotonic()
    limit = min(duration + THIEF_MARGIN, THIEF_LIMIT)
    with thieves(steal, thief_priority(dep), limit=limit) as kind:
        sampler.start()
        try:
            res = run_system(dep, opts, work / "soak.log")
        finally:
            sampler.stop()
    wall = time.monotonic() - t0
    tally = scan(read_messages(res.mcap), d.rates.chain_every)
    servo = "plant" if d.servo == "in_plant" else "position"
    return summarize(tally, sampler.tracks, max_speed, servo), kind, wall


def main() -> None:
    """Run the soak; print and write the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="plant time to guide [min] (0.5-58)")
    ap.add_argument("--steal", type=float, default=0.0, help="CPU a thief takes per core [%%] (0-90), bench/steal.py's")
    ap.add_argument(
        "--rss-after", type=float, default=RSS_AFTER, help="s after the start of the first RSS sample (default 60)"
    )
    ap.add_argument("--keep", metavar="DIR", help="keep the recording and log under DIR (default: deleted)")
    ap.add_argument("--no-readme", action="store_true")
    args = ap.parse_args()
    if (
        not 0.5 <= args.minutes <= (THIEF_LIMIT - THIEF_MARGIN) / 60.0
        or not 0.0 <= args.steal <= 90.0
        or not 0.0 <= args.rss_after < 60.0 * args.minutes
    ):
        raise SystemExit("bench.soak: --minutes 0.5-58, --steal 0-90 (%), --rss-after 0 to the run's length (s)")
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="leadthrough-soak-") as tmp:
        work = Path(args.keep) if args.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        s, kind, wall = run_soak(args.minutes, args.steal / 100.0, work, args.rss_after)
    prio = "SCHED_FIFO" if os.geteuid() == 0 else "normal-priority (not root)"
    body = table(s) + (
        f"\n\n`deploy/scenarios/soak.yaml` in realtime (single host, FMU plant, {prio} services) for "
        f"{args.minutes:g} min of plant time, a thief taking {args.steal:g} % of every core ({kind}). "
        f"Holds and brakes from {s['watchdog_source']}; per minute of plant time. Missing in the recording: "
        "what the run should have produced (a state per plant cycle, a setpoint per chain tick) and the "
        "recording lacks, whether the hand chain skipped it or it was lost on the way. RSS from /proc (VmRSS) "
        f"at {min(args.rss_after, 30.0 * args.minutes):g} s after the start and at the end. "
        f"Load average before {load0:.1f}, after {os.getloadavg()[0]:.1f} ({os.cpu_count()} cores); {wall:.0f} s."
    )
    print(body)
    if not args.no_readme:
        update_readme("soak" if args.steal <= 0 else "soak-steal", body)


if __name__ == "__main__":
    main()
