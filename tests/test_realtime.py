"""Hand guiding in realtime, the way a robot runs it: every service a process, the wall clock.

The test fails when the arm does not follow the hand: the tool must travel with the hand
anchor, the hand chain must keep the setpoints fresh, and the supervisor must warn as in
lockstep (the singularity experiment: four damping events, kappa never below the band).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from leadthrough.experiments import analysis
from leadthrough.experiments.harness import run_experiment
from leadthrough.gains import load_gains
from services.common.deploy import DEFAULT_DEPLOY, load_deploy

pytestmark = pytest.mark.slow

#: holds of the link watchdog a 15.5 s run may show on a machine that runs nothing else: one a
#: minute is the busy machine's bound (bench/steal.py at 40 % of the CPU taken); a quiet one
#: shows none, and these few allow for the test's own neighbours (pytest, the recorder's flush)
MAX_HOLDS = 2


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
    assert section["cartesian_damping_events"] == 4, section
    assert not section["crossed_kappa_low"], section
    # and its setpoints answer recent measurements: p99 below half the lag at which the position
    # controller refuses them (position.link_max_lag)
    assert (
        section["chain_lag_ms"][1] < 0.5e3 * load_gains(load_deploy(DEFAULT_DEPLOY).gains_path).position.link_max_lag
    ), section
