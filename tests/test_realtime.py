"""Hand guiding in realtime, the way a robot runs it: every service a process, the wall clock.

The test fails when the arm does not follow the hand: the tool must travel with the hand
anchor, the hand chain must keep the setpoints fresh, and the supervisor must warn as in
lockstep (the singularity experiment: four pushes, each warned by one damping event, kappa
never below the band).

A realtime run may show a few holds of the link watchdog (:data:`MAX_HOLDS`). A hold is a catch
under the hand: the arm stands still for ~20 ms and the admittance starts again from rest
(M_d / B_d = 0.2 s to gather speed), so for a few tenths of a second the arm trails the hand
and the grip is stretched further, as when the damping rises. A reactive operator takes that
for resistance and turns back; a catch in the last ~15 mm before the critical zone turns the
push back short of the zone, and that push has no warning (the supervisor is right: kappa stayed
above the band). The warnings are therefore counted per push (:func:`pushes`): every push is
either warned (exactly one zone entry) or, not warned, turned back after a catch inside it;
a push that stops short without a catch, a missing or an extra warning fails the test.
:func:`test_a_catch_before_the_zone_turns_the_operator_back` makes that catch on purpose.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from numpy.typing import NDArray

from contracts import Keys
from leadthrough.experiments import analysis, demo
from leadthrough.experiments.harness import Setup, analyse, plan_experiment, run_experiment, run_planned
from leadthrough.experiments.pushes import PUSHES, Push, accounting, pushes
from leadthrough.gains import load_gains
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.common.robot import kappa2, load_robot
from services.runtime.session import session_config
from services.supervisor.core import SupervisorConfig

#: holds of the link watchdog a 15.5 s run may show on a machine that runs nothing else: one a
#: minute is the busy machine's bound (bench/steal.py at 40 % of the CPU taken); a quiet one
#: shows none, and these few allow for the test's own neighbours (pytest, the recorder's flush)
MAX_HOLDS = 2
#: m: tool radius in the first push at which the impedance is stopped: ~16 mm short of the zone's
#: edge (0.576 m), just past where the reaction's grace ends (0.558 m at 1.0 s)
STALL_REACH = 0.559
STALL = 0.04  # s the impedance is stopped: beyond hold_after (30 ms), well within brake_after (100 ms)
LENGTHS = (load_robot().links[0].length, load_robot().links[1].length)  # m


def check_warnings(run: analysis.Recording, section: dict[str, Any], sup: SupervisorConfig) -> list[Push]:
    """Assert the supervisor warned as in lockstep, push by push; return the pushes."""
    ps = pushes(run, sup, LENGTHS)
    said = "\n".join(str(p) for p in ps)
    assert len(ps) == PUSHES, f"{len(ps)} pushes:\n{said}"
    for p in ps:  # a push into the zone: one warning; one short of it: none, and a catch turned it back
        assert p.warned == p.entered and p.entries == int(p.entered), said
        assert p.entered or p.caught, f"a push turned back short of the zone without a catch:\n{said}"
    caught = sum(not p.entered for p in ps)
    assert caught <= section["holds"], said
    assert section["cartesian_damping_events"] == PUSHES - caught == sum(p.entries for p in ps), (section, said)
    return ps


def test_push_accounting_needs_a_catch_for_a_push_short_of_the_zone() -> None:
    """Four synthetic pushes, the second turned back short of the zone: with a catch in it, three
    warnings are what the supervisor owes; without the catch, with a warning lost or with a push
    into the zone unwarned, :func:`check_warnings` fails."""
    sup = load_gains().supervisor
    t = np.arange(0.0, 8.0, 0.01)
    radius = np.full_like(t, 0.54)
    holding = np.zeros_like(t, dtype=bool)
    for k, peak in enumerate((0.59, 0.568, 0.59, 0.59)):
        radius += (peak - 0.54) * np.clip(1.0 - np.abs(t - (1.0 + 2.0 * k)) / 0.6, 0.0, None)
    l1, l2 = LENGTHS
    q2 = np.arccos((radius**2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2))  # the elbow angle at that reach
    kappa = np.asarray([kappa2(a, l1, l2) for a in q2])
    bc = np.where(kappa < sup.kappa_bands()[1], 100.0, 0.0)  # the paper's FLC's zone, a made-up gain
    holding[(t > 2.8) & (t < 2.82)] = True  # a catch on the way out in push 2
    zone = bc > sup.zone_threshold
    rises = np.flatnonzero(zone[1:] & ~zone[:-1]) + 1
    events = [{"kind": "zone_entered", "zone": "singularity", "time": float(t[i])} for i in rises]
    n = len(t)

    def recording(hold: NDArray[np.bool_], b_c: NDArray[np.float64] = bc) -> analysis.Recording:
        none, no = np.zeros((0, 2)), np.zeros(0, dtype=bool)
        return analysis.Recording(
            path=Path("synthetic"),
            t=t,
            seq=np.arange(n, dtype=np.int64),
            q=np.column_stack([np.zeros(n), q2]),
            ee=np.column_stack([radius, np.zeros(n)]),
            contact=np.zeros((n, 2)),
            end_stop=np.zeros(n, dtype=bool),
            enabling=np.ones(n, dtype=bool),
            sp_age=np.zeros(n),
            holding=hold,
            td=t,
            kappa=kappa,
            b_c=b_c,
            b_j=np.zeros((n, 2)),
            sp_seq=np.zeros(0, dtype=np.int64),
            sp_t=np.zeros(0),
            q_des=none,
            qd_des=none,
            sp_replay=no,
            tf=np.zeros(0),
            force=none,
            th=np.zeros(0),
            anchor=none,
            engaged=no,
            events=events,
            safety_stop=np.zeros(n, dtype=bool),
            brake=np.zeros(n, dtype=bool),
        )

    section = {"cartesian_damping_events": len(events), "holds": 1}
    ps = check_warnings(recording(holding), section, sup)
    assert [p.entered for p in ps] == [True, False, True, True] and ps[1].caught
    said = accounting(ps)
    assert said == {"pushes": 4, "entered_zone": 3, "short_after_hold": 1, "accounted": True}
    # the demo's check says the same: three events owed, explained by the one hold; not without it
    m = {**section, "crossed_kappa_low": False, "pushes": said}
    assert demo._damped(m, 0.0) and not demo._damped({**m, "holds": 0}, 0.0)
    assert not demo._damped({**m, "cartesian_damping_events": 4}, 0.0)
    assert not accounting(pushes(recording(np.zeros(n, bool)), sup, LENGTHS))["accounted"]
    with pytest.raises(AssertionError, match="without a catch"):
        check_warnings(recording(np.zeros(n, bool)), section, sup)
    with pytest.raises(AssertionError):  # a warning lost on the way to the recording
        check_warnings(recording(holding), {**section, "cartesian_damping_events": 2}, sup)
    with pytest.raises(AssertionError):  # a push into the zone that the damping did not warn of
        check_warnings(recording(holding, np.where(t > 6.0, 0.0, bc)), section, sup)


@pytest.mark.slow
def test_realtime_guiding_follows_the_hand(tmp_path: Path) -> None:
    section, res = run_experiment("singularity", tmp_path, mode="realtime", isolate=True)
    run = analysis.load_recording(res.mcap)
    # the arm follows the hand: the tool travels, and stays near the anchor while gripped
    engaged = np.interp(run.t, run.th, run.engaged.astype(float)) > 0.5
    anchor = np.column_stack([np.interp(run.t, run.th, run.anchor[:, i]) for i in range(2)])
    gap = np.hypot(*(anchor[engaged] - run.ee[engaged]).T)
    travel = float(np.hypot(*(run.ee.max(axis=0) - run.ee.min(axis=0))))
    assert travel > 0.05, f"the tool moved only {travel * 1e3:.0f} mm"
    assert np.percentile(gap, 95) < 0.03, f"tool lags the hand by {np.percentile(gap, 95) * 1e3:.0f} mm (p95)"
    # the chain keeps up, and the supervisor warns and protects as in lockstep. What the operator
    # feels of a late chain is counted: the link watchdog's holds (the arm held at the measured
    # pose for a few tens of milliseconds, guiding resumes by itself) and brakes (guiding needs a
    # fresh press); bench/realtime.py and bench/steal.py measure them over longer runs
    print(
        f"stale {section['stale_setpoint_fraction']:.2%}, holds {section['holds']} ({section['hold_s']:.3f} s), "
        f"brakes {section['brakes']}, warnings {section['cartesian_damping_events']}"
    )
    assert section["brakes"] == 0, section
    assert section["holds"] <= MAX_HOLDS, section
    assert section["stale_setpoint_fraction"] <= 0.01, section
    check_warnings(run, section, load_gains(load_deploy(DEFAULT_DEPLOY).gains_path).supervisor)
    assert not section["crossed_kappa_low"], section
    # and its setpoints answer recent measurements: p99 below half the lag at which the position
    # controller refuses them (position.link_max_lag)
    assert (
        section["chain_lag_ms"][1] < 0.5e3 * load_gains(load_deploy(DEFAULT_DEPLOY).gains_path).position.link_max_lag
    ), section


def _descendant_pid(service: str) -> int | None:
    """The pid of this process's descendant that runs ``service`` (``services.runtime.process NAME``)."""
    children: dict[int, list[int]] = {}
    for d in filter(str.isdigit, os.listdir("/proc")):
        try:
            ppid = int(Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(d))
    todo = [os.getpid()]
    while todo:
        for pid in children.get(todo.pop(), []):
            todo.append(pid)
            try:
                argv = Path(f"/proc/{pid}/cmdline").read_text().split("\0")
            except OSError:
                continue
            if "services.runtime.process" in argv and service in argv:
                return pid
    return None


def _stall_at_reach(deploy: Path, service: str, reach: float, length: float, made: list[str]) -> None:
    """Stop ``service`` for ``length`` [s] of wall time once the tool is ``reach`` [m] from the base
    (the chain's plant states, seen as a read-only client); say what was done in ``made``."""
    key = Keys(load_robot().name).plant_state_chain
    seen = [0.0, 0.0]  # plant time [s], tool radius [m] of the newest chain state

    def on(sample: Any) -> None:
        m = json.loads(sample.payload.to_bytes())
        ee = (m.get("truth") or {}).get("ee") or (0.0, 0.0)
        seen[0], seen[1] = float(m["time"]), float(np.hypot(ee[0], ee[1]))

    deadline = time.monotonic() + 120.0
    session = None
    while session is None and time.monotonic() < deadline:
        try:
            session = zenoh.open(session_config(load_deploy(deploy), "local", mode="client"))
        except Exception:  # the router is not up yet
            time.sleep(0.05)
    if session is None:
        return
    try:
        session.declare_subscriber(key, on)
        while seen[1] < reach and time.monotonic() < deadline:
            time.sleep(0.0005)
        pid = _descendant_pid(service)
        if pid is None or seen[1] < reach:
            return
        w = time.monotonic()
        os.kill(pid, signal.SIGSTOP)
        time.sleep(length)
        os.kill(pid, signal.SIGCONT)
        made.append(
            f"{service} stopped at plant {seen[0]:.3f} s, r {seen[1] * 1e3:.1f} mm, {time.monotonic() - w:.3f} s"
        )
    finally:
        session.close()


@pytest.mark.slow
def test_a_catch_before_the_zone_turns_the_operator_back(tmp_path: Path) -> None:
    """The flaky realtime run made on purpose: the impedance is stopped for :data:`STALL` as the
    first push comes within ~14 mm of the critical zone. The link watchdog holds the arm (~20 ms),
    the arm trails the hand while it gathers speed again, and the reactive operator turns back
    short of the zone: three warnings, not four, and the accounting says why."""
    p = plan_experiment("singularity", tmp_path, True, Setup(mode="realtime", isolate=True))
    made: list[str] = []
    staller = threading.Thread(
        target=_stall_at_reach, args=(p.deploy, "impedance", STALL_REACH, STALL, made), daemon=True
    )
    staller.start()
    res = run_planned(p)
    staller.join(10.0)
    assert made, "the impedance was not stopped"
    section = analyse("singularity", res.mcap, p.deploy, True)
    run = analysis.load_recording(res.mcap)
    print(made[0], {k: section[k] for k in ("cartesian_damping_events", "holds", "hold_s", "min_kappa")})
    assert section["brakes"] == 0 and 1 <= section["holds"] <= MAX_HOLDS, section
    ps = check_warnings(run, section, load_gains(load_deploy(p.deploy).gains_path).supervisor)
    assert not ps[0].warned and ps[0].caught, ps  # the catch turned the first push back
    assert section["cartesian_damping_events"] == PUSHES - 1, section
    assert not section["crossed_kappa_low"], section
