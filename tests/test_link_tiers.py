"""The tiered link watchdog on the real system: a stalled hand chain holds the arm, then a lost
one brakes it (services/position/core.py ``GuidingLatch``).

``leadthrough up`` in realtime with the shipped placement (the position controller in the
plant's process), an operator guiding back and forth; the impedance service is stopped
(SIGSTOP) while the operator guides, the way a busy machine stalls a process:

* for about 60 ms (between ``hold_after`` and ``brake_after``), three times, seconds apart: each
  time the arm is held at the measured pose and guiding resumes by itself, no brake, no fresh
  press, and neither the setpoints nor the arm jump;
* then for 400 ms: held first, then braked ``brake_after`` after the last setpoint came, and
  guiding again only after the operator released the switch and pressed it anew.
"""

from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from leadthrough.gains import load_gains
from leadthrough.sandbox import isolated_deploy, start_up
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy
from services.position.core import BRAKE, HOLD, RESUMED
from tests.svc_util import back_and_forth
from tests.test_resync import REDUCED, _check_setpoints, _events, _the_run, _tool_speed, _wait_seq

pytestmark = pytest.mark.slow

STALLS = (0.06, 0.06, 0.06)  # s the impedance is stopped for: a hold each
GAP = 2.5  # s between stalls: more than holds_window apart, so they never add up to a brake
LOSS = 0.4  # s: the chain lost


def test_stalled_chain_holds_and_resumes_then_a_lost_one_brakes(tmp_path: Path) -> None:
    gains = load_gains().position
    tiers = gains.tiers()
    assert STALLS[0] - 0.02 > tiers.hold_after and STALLS[0] + 0.02 < tiers.brake_after
    assert tiers.holds_window < GAP and tiers.brake_after + 0.1 < LOSS
    dep = isolated_deploy(DEPLOY_DIR / "single-host.yaml", tmp_path, mode="realtime")
    scen = tmp_path / "scenario.yaml"
    scen.write_text(back_and_forth(10))
    rec = tmp_path / "run.mcap"
    args = ["--duration", "16", "--scenario", str(scen), "--record", str(rec), "--state-dir", str(tmp_path / "s")]
    up = start_up(dep, *args)
    stopped: list[float] = []  # wall-clock lengths of the stalls, as made
    try:
        _wait_seq(dep, up, 2500)  # tared, gripped, guiding
        pid = up.pids["impedance"][-1]
        for length in (*STALLS, LOSS):
            t0 = time.monotonic()
            os.kill(pid, signal.SIGSTOP)
            time.sleep(length)
            os.kill(pid, signal.SIGCONT)
            stopped.append(time.monotonic() - t0)
            time.sleep(GAP)
        assert up.wait(120) == 0, up.text
    finally:
        up.kill_all()
    assert "restart" not in up.text, up.text  # nobody exited
    run = _the_run(rec)
    said = [e for e in _events(run) if e["kind"] == "watchdog" and e["service"] in ("plant", "position")]
    said.sort(key=lambda e: e["time"])
    lines = [f"{e['time']:.3f} {e['detail']}" for e in said]
    holds = [e for e in said if e["detail"].startswith(HOLD)]
    resumes = [e for e in said if e["detail"].startswith(RESUMED)]
    brakes = [e for e in said if e["detail"].startswith(BRAKE)]
    print(f"stalls {[round(s * 1e3) for s in stopped]} ms; the position controller said:\n" + "\n".join(lines))
    # each short stall: one hold, resumed within brake_after, no brake in between
    assert len(holds) == len(STALLS) + 1, lines  # and the loss's hold before its brake
    assert len(brakes) == 1, lines
    loss = brakes[0]
    for h in holds[: len(STALLS)]:
        r = next((e for e in resumes if e["time"] >= h["time"]), None)
        assert r is not None and r["time"] < loss["time"], lines
        assert "guiding again after a hold" in r["detail"], r
        assert r["value"] <= tiers.brake_after and r["time"] - h["time"] <= tiers.brake_after + 0.002, (h, r)
    # the loss: held first, then braked brake_after after the last setpoint came
    assert holds[-1]["time"] < loss["time"] and "link or hand chain lost" in loss["detail"], lines
    assert tiers.brake_after <= loss["value"] <= tiers.brake_after + 0.0011, loss
    assert "release and press the enabling switch" in loss["detail"]
    states = [run["plant/state"][c] for c in sorted(run["plant/state"])]
    # held, not braked, through each short stall; braked after the loss until the operator
    # let go and pressed again
    for h in holds[: len(STALLS)]:
        # (the state of cycle k shows the command of k - 1: held from the hold's cycle to the resume's)
        r = next(e for e in resumes if e["time"] >= h["time"])
        during = [s for s in states if h["time"] < s["time"] <= r["time"]]
        assert during and all(s["applied"]["holding"] and not s["status"]["brake"] for s in during), (h, r)
    after = [s for s in states if s["time"] > loss["time"] + 0.005]
    braked = [s for s in after if s["status"]["brake"]]
    assert braked and braked[0]["time"] - loss["time"] <= 0.01
    resumed = next(s for s in after if s["status"]["enabling"] and not s["status"]["brake"])
    released = [s for s in after if s["time"] < resumed["time"] and not s["status"]["enabling"]]
    assert released, "guiding resumed after the loss without the enabling switch released"
    # no jump: the setpoints no faster than the guiding limit, the arm no faster than the reduced speed
    deploy = load_deploy(dep).deploy
    every, period = deploy.rates.chain_every, deploy.rates.chain_period
    first = min(run["setpoint"])
    _check_setpoints(run, every, period, first)
    fastest = max(_tool_speed(s) for s in states)
    assert fastest <= REDUCED, f"the arm moved at {fastest:.3f} m/s"
    # the counts in the position controller's loop statistics agree with what it said
    stats: list[dict[str, Any]] = [m for k, box in run.items() if k.startswith("stats/") for m in box.values()]
    extra = max((m for m in stats if "holds" in m.get("extra", {})), key=lambda m: m["time"])["extra"]
    assert extra["holds"] == len(holds) and extra["brakes"] == 1, extra
    assert 0.0 < extra["hold_s"] < len(holds) * tiers.brake_after and extra["brake_s"] > 0.0, extra
    assert math.isfinite(extra["brake_s"])
