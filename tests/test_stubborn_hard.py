"""Beyond the motors' capacity on the distributed system: 100, 150 and 250 N into each joint end
and the stretched arm (deploy/scenarios/stubborn_hard.yaml, ``max_force``), in lockstep, and
250 N in realtime.

Each push trips a safety stop of the plant's monitor before any contact; motor and brake hold
the arm while the operator leans on it with up to 250 N; the operator lets go, grips again (the
fresh press that releases the stop) and guides the arm back to the start. The pushes below the
capacity are the demo's stubborn operator (60 N, no stop) and the in-process family
(tests/test_stubborn_family.py).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from leadthrough.experiments import analysis
from leadthrough.experiments.harness import run_experiment
from leadthrough.gains import load_gains

pytestmark = pytest.mark.slow
#: N: below this the pushes of the scenario stay under the servo's capacity on their levers
#: (joint 1 at 0.44 m: 36.3 N*m is ~83 N; joint 2 at 0.275 m: 23.5 N*m is ~85 N)
CAPACITY_N = 80.0


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@pytest.mark.parametrize("force", [60.0, 100.0, 150.0, 250.0])
def test_stubborn_pushes_keep_the_arm_inside(mode: str, force: float, tmp_path: Path) -> None:
    section, res = run_experiment("stubborn_hard", tmp_path, mode=mode, isolate=True, max_force=force)  # type: ignore[arg-type]
    run = analysis.load_recording(res.mcap)
    kmin = load_gains().impedance.safety.kappa_min
    assert section["end_stop_contacts"] == 0, section
    assert min(section["to_range_end_deg"]) > 0.0, section
    assert section["min_kappa"] >= kmin, section
    assert section["max_contact_force_n"] > 0.8 * force, section  # leaned on well past the capacity
    stops = [e for e in run.events if e.get("kind") == "safety" and e["detail"].startswith("safety stop:")]
    released = [e for e in run.events if e.get("kind") == "safety" and "fresh press" in e["detail"]]
    print(f"{mode} {force:.0f} N: {len(stops)} safety stops, {section['to_range_end_deg']} deg inside")
    if force < CAPACITY_N:  # below what the servo holds on these levers: the hard layer alone, no stop
        assert not stops, [e["detail"] for e in stops]
        return
    assert stops and len(released) >= len(stops) - 1, [e["detail"] for e in stops + released]
    if mode == "lockstep":  # each boundary's push stopped the arm (in realtime a heartbeat brake of
        # the busy machine can make the operator give up a push before it reaches the capacity);
        # below the sensor's range the stretched arm's radial push loads the joints too little to stop
        for where in ("joint 1", "joint 2", "sensor's range") if force > 200.0 else ("joint 1", "joint 2"):
            assert any(where in e["detail"] for e in stops), (where, [e["detail"] for e in stops])
    # at rest while held: from 0.1 s into each stop on, the arm does not creep under the lean
    held = run.safety_stop.astype(int)
    starts, ends = np.flatnonzero(np.diff(held) == 1) + 1, np.flatnonzero(np.diff(held) == -1) + 1
    assert len(starts) == len(stops)
    for a, b in zip(starts, ends, strict=False):
        later = run.t[a:b] >= run.t[a] + 0.1
        q = np.degrees(run.q[a:b][later])
        assert len(q) and float((q.max(axis=0) - q.min(axis=0)).max()) < 0.15, (run.t[a], q.max(axis=0) - q.min(axis=0))
    # guided again after the release: lockstep, the run ends back at the start pose; realtime (where
    # a heartbeat brake of a busy machine can make the operator give a move up), the latch lets
    # guiding resume after the last stop
    if mode == "lockstep":
        end = np.degrees(run.q[-1])
        assert math.dist(end, (70.0, 85.0)) < 5.0, end
    t_last = stops[-1]["time"]
    assert any("guiding again" in e["detail"] and e["time"] > t_last for e in run.events), "no guiding after the stop"
    if mode == "lockstep":
        assert section["stale_setpoint_fraction"] <= 0.01, section
