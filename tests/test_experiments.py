"""The experiment runner, teach -> replay and the summary on the real distributed system.

Real processes, real Zenoh, the real FMU plant, through the Launcher, each run on its own free
router ports. Kept short: the position-tracking experiment as shipped, and one reactive push
towards the singularity (supervised and baseline) that is then replayed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from leadthrough.experiments import analysis
from leadthrough.experiments.demo import checks
from leadthrough.experiments.harness import (
    Setup,
    merge_summary,
    run_experiment,
    run_system,
    summary_section,
)
from leadthrough.experiments.teach import replay, taught_path, teach
from leadthrough.gains import load_gains
from leadthrough.sandbox import isolated_deploy
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.runtime.options import ServiceOptions

#: The summary keys the issue asks for (a value of None: a leaf).
REQUIRED: dict[str, Any] = {
    "position_tracking": {"rms_error_deg": None, "max_error_deg": None},
    "singularity": {
        v: {"cartesian_damping_events": None, "min_kappa": None, "crossed_kappa_low": None}
        for v in ("supervised", "baseline")
    },
    "joint_limit": {
        v: {"joint_damping_events": None, "max_abs_joint_deg": None, "end_stop_contacts": None}
        for v in ("supervised", "baseline")
    },
    "stubborn_operator": {"end_stop_contacts": None, "min_kappa": None},
    "replay": {"path_rms_error_mm": None, "path_max_error_mm": None},
}

ONE_PUSH = """
name: one_push
behaviour: reactive
q0_deg: [-23.62, 51.88]
duration: 3.6
start_delay: 0.4
hand_speed: 0.05
hand_accel: 0.25
reaction: {force_threshold: 10.0, force_dwell: 0.1, lag_ratio: 0.75, lag_dwell: 0.1, grace: 0.6}
moves:
  - {at: [0.70, 0.00]}
  - {at: [0.54, 0.00], speed: 0.15, react: false}
"""


def _missing(required: dict[str, Any], got: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for k, sub in required.items():
        if k not in got:
            out.append(prefix + k)
        elif sub is not None:
            out += _missing(sub, got[k], f"{prefix}{k}.")
    return out


def _assert_impedance_stood_aside(run: analysis.Recording) -> None:
    """Once replay setpoints come, every setpoint the position controller takes is the replay's
    (the impedance, its enabling switch released, publishes only ``idle`` ones, which lose)."""
    first = int(run.sp_seq[np.argmax(run.sp_replay)])
    guiding = run.sp_seq[~run.sp_replay]
    late = guiding[guiding > first + 3 * load_deploy(DEFAULT_DEPLOY).deploy.rates.chain_every]
    assert len(late) == 0, f"impedance setpoints during the replay: {late[:10]}"


def test_position_tracking_experiment(tmp_path: Path) -> None:
    section, res = run_experiment("position_tracking", tmp_path, isolate=True)
    assert res.mcap.is_file() and res.mcap.stat().st_size > 0
    assert len(section["rms_error_deg"]) == 2 and len(section["max_error_deg"]) == 2
    assert all(v <= 0.25 for v in section["rms_error_deg"]), section
    events = analysis.load_recording(res.mcap).events
    said = [(e["service"], e["time"], e["detail"]) for e in events if e.get("kind") == "watchdog"]
    dropped = [(e["service"], e["time"], e["detail"]) for e in events if e.get("kind") == "invalid_input"]
    assert section["watchdog_events"] == len(said) == 0, (said, dropped)
    assert dropped == []  # every message of a clean run is plausible
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert _missing({"position_tracking": REQUIRED["position_tracking"]}, summary) == []
    # the impedance loop stood aside: once the replay began, every setpoint was the replay's
    run = analysis.load_recording(res.mcap)
    _assert_impedance_stood_aside(run)
    chain_hz = load_deploy(DEFAULT_DEPLOY).deploy.rates.chain
    assert run.sp_replay.sum() > 0.95 * run.duration * chain_hz  # one replay setpoint per chain tick


@pytest.fixture(scope="module")
def pushes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One reactive push towards the singularity, supervised and baseline, recorded."""
    tmp = tmp_path_factory.mktemp("push")
    sc = tmp / "one_push.yaml"
    sc.write_text(ONE_PUSH)
    sup = teach(tmp / "supervised.mcap", scenario=str(sc), setup=Setup(isolate=True)).mcap
    deploy = isolated_deploy(DEFAULT_DEPLOY, tmp / "base")
    q0 = (math.radians(-23.62), math.radians(51.88))
    opts = ServiceOptions(3.6, str(tmp / "baseline.mcap"), str(sc), q0=q0, supervisor=False, state_dir=str(tmp / "st"))
    base = run_system(deploy, opts, tmp / "baseline.log").mcap
    return {"supervised": sup, "baseline": base, "dir": tmp}


def test_reactive_operator_turns_back_before_the_singularity(pushes: dict[str, Path]) -> None:
    gains = load_gains()
    low, _ = gains.supervisor.kappa_bands()
    sup = analysis.singularity_metrics(analysis.load_recording(pushes["supervised"]), gains.supervisor)
    base = analysis.singularity_metrics(analysis.load_recording(pushes["baseline"]), gains.supervisor)
    # supervised: the damping rose once, the operator felt it and turned back above the lower band
    assert sup["cartesian_damping_events"] == 1, sup
    assert not sup["crossed_kappa_low"] and sup["min_kappa"] > low, sup
    assert sup["joint_damping_events"] == [0, 0]
    # baseline: nothing warned the operator until the arm was stretched out
    assert base["crossed_kappa_low"] and base["min_kappa"] < 0.01, base
    log = (pushes["supervised"].with_suffix(".log")).read_text()
    assert "backing off" in log  # the operator service logged its reaction


def test_replay_follows_the_taught_path(pushes: dict[str, Path]) -> None:
    section, res = replay(pushes["supervised"], pushes["dir"] / "replay.mcap", speed=1.5, setup=Setup(isolate=True))
    assert section["path_rms_error_mm"] <= 1.0, section
    assert section["samples"] > 1000
    traj, _, _ = taught_path(analysis.load_recording(pushes["supervised"]))
    assert section["taught_duration_s"] == pytest.approx(traj.duration, abs=1e-3)
    run = analysis.load_recording(res.mcap)
    assert not run.enabling.any()  # nobody at the handle: the robot moved alone
    _assert_impedance_stood_aside(run)


def test_summary_has_the_issue_keys(pushes: dict[str, Path], tmp_path: Path) -> None:
    """Every section in the demo's shape, built from real recordings, merged into one summary."""
    gains = load_gains()
    r_sup = analysis.load_recording(pushes["supervised"])
    r_base = analysis.load_recording(pushes["baseline"])
    path = tmp_path / "summary.json"
    merge_summary(path, summary_section("singularity", analysis.singularity_metrics(r_sup, gains.supervisor), True))
    merge_summary(path, summary_section("singularity", analysis.singularity_metrics(r_base, gains.supervisor), False))
    merge_summary(path, summary_section("joint_limit", analysis.joint_limit_metrics(r_sup, gains.supervisor), True))
    merge_summary(path, summary_section("joint_limit", analysis.joint_limit_metrics(r_base, gains.supervisor), False))
    kmin = gains.impedance.safety.kappa_min
    ranges = [(-110.0, 110.0), (-130.0, 130.0)]
    klow = gains.supervisor.kappa_bands()[0]
    stub = analysis.stubborn_metrics(r_sup, kmin, klow, ranges)
    assert {"safety_stops", "below_kappa_band", "to_range_end_deg"} <= set(stub)
    merge_summary(path, summary_section("stubborn_operator", stub, True))
    merge_summary(path, summary_section("position_tracking", analysis.tracking_metrics(r_sup), True))
    merge_summary(path, {"replay": {"path_rms_error_mm": 0.1, "path_max_error_mm": 0.3}})
    summary = json.loads(path.read_text())
    assert _missing(REQUIRED, summary) == []
    s = summary["singularity"]["supervised"]
    assert isinstance(s["cartesian_damping_events"], int) and isinstance(s["crossed_kappa_low"], bool)
    j = summary["joint_limit"]["baseline"]
    assert len(j["joint_damping_events"]) == 2 and len(j["max_abs_joint_deg"]) == 2
    assert isinstance(j["end_stop_contacts"], int)
    assert {c[0].split(":")[0] for c in checks(summary, kmin)} >= {
        "singularity supervised",
        "singularity baseline",
        "joint_limit supervised",
        "joint_limit baseline",
        "stubborn_operator",
        "replay",
    }
