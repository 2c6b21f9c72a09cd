"""The soak: the operator's ``repeat`` option, deploy/scenarios/soak.yaml in lockstep on the
distributed system (both zones each loop, no end-stop contact), and bench/soak.py's parsing
and summary on small synthetic input."""

from __future__ import annotations

import itertools
import math
import os
from pathlib import Path
from typing import Any

import pydantic
import pytest

from bench.soak import (
    SCENARIO,
    RssSampler,
    RssTrack,
    closing,
    scan,
    service_label,
    summarize,
    table,
    vm_rss,
)
from leadthrough.experiments.harness import run_system
from leadthrough.sandbox import isolated_deploy
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.operator.core import Operator, Phase, Scenario, load_scenario
from services.recorder.mcap_file import read_messages
from services.runtime.options import ServiceOptions

DT = 0.001  # s, the plant period
L = (0.325, 0.275)  # m, link lengths
ROOT = "leadthrough/fum_scara"
LOCKSTEP_S = 20.0  # s of plant time: the first loop and the start of the second


# ---------------------------------------------------------------------- repeat
def _scenario(**kw: object) -> Scenario:
    base: dict[str, object] = {
        "name": "t",
        "start_delay": 0.1,
        "hand_speed": 0.1,
        "hand_accel": 1.0,
        "hold": 0.1,
        "moves": [{"to": [0.02, 0.0]}, {"to": [0.0, 0.0]}],
    }
    base.update(kw)
    return Scenario.model_validate(base)


def _play(op: Operator, seconds: float, tool: tuple[float, float] = (0.4, 0.0)) -> list[int]:
    """Step a perfectly compliant arm (the tool on the anchor); the move index at each step."""
    seen = []
    for k in range(round(seconds / DT)):
        o = op.step(k * DT, tool)
        if o.engaged:
            tool = o.anchor
        seen.append(op.move_index)
    return seen


def test_repeat_plays_the_moves_that_many_times_then_holds() -> None:
    op = Operator(_scenario(repeat=3), L)
    seen = _play(op, 3.0)
    starts = [i for a, i in itertools.pairwise(seen) if i != a and i == 0]
    assert len(starts) == 3  # the first grip and two loops more
    assert op.loop == 2 and op.phase is Phase.DONE


def test_repeat_zero_loops_until_the_run_ends_and_one_is_the_default() -> None:
    endless = Operator(_scenario(repeat=0), L)
    seen = _play(endless, 6.0)
    assert endless.loop >= 5 and endless.phase is not Phase.DONE
    assert set(seen) == {-1, 0, 1}  # the index never runs past the moves
    once = Operator(_scenario(), L)
    _play(once, 3.0)
    assert once.loop == 0 and once.phase is Phase.DONE


@pytest.mark.parametrize("bad", [-1, 1.5, "often", 10**7])
def test_repeat_is_validated(bad: object) -> None:
    with pytest.raises(pydantic.ValidationError, match="repeat"):
        _scenario(repeat=bad)


def test_the_soak_scenario() -> None:
    sc = load_scenario(SCENARIO)
    sing = load_scenario(SCENARIO.with_name("singularity.yaml"))
    assert sc.repeat == 0 and sc.behaviour == "reactive"
    assert sc.q0_deg == sing.q0_deg
    speeds = [m.speed or sc.hand_speed for m in sc.all_moves()]
    assert all(0.05 <= v <= 0.15 for v in speeds), speeds
    assert any(m.react for m in sc.all_moves()) and any(not m.react for m in sc.all_moves())


# ---------------------------------------------------------------------- lockstep
@pytest.mark.slow
def test_soak_in_lockstep_passes_both_zones_without_end_stop(tmp_path: Path) -> None:
    sc = load_scenario(SCENARIO)
    assert sc.q0_deg is not None
    dep = isolated_deploy(DEFAULT_DEPLOY, tmp_path / "run", mode="lockstep")
    q0 = (math.radians(sc.q0_deg[0]), math.radians(sc.q0_deg[1]))
    opts = ServiceOptions(LOCKSTEP_S, str(tmp_path / "soak.mcap"), str(SCENARIO), q0=q0, state_dir=str(tmp_path / "s"))
    res = run_system(dep, opts, tmp_path / "soak.log")
    s = summarize(scan(read_messages(res.mcap), load_deploy(dep).deploy.rates.chain_every), {}, 0.25)
    z = s["zones"]
    # the first loop through both zones, and the second begun: the operator loops
    assert z.get("singularity", 0) >= 2 and z.get("joint2", 0) >= 1, z
    assert s["end_stop_contacts"] == 0
    assert s["kappa_min"] > 0.04  # turned back above the singularity FLC's lower band
    assert s["brakes"] == 0 and s["stale"] == 0.0, s
    assert s["states_missing"] == 0 and s["setpoints_missing"] <= 1, s
    assert s["v_max"] < s["max_speed"]
    log = (tmp_path / "soak.log").read_text()
    assert log.count("backing off") >= 2  # the reactive operator turned back in both zones


# ---------------------------------------------------------------------- parsing and summary
def _state(seq: int, *, x: float = 0.5, holding: bool = False, brake: bool = False, end_stop: bool = False) -> Any:
    return (
        f"{ROOT}/plant/state",
        {
            "seq": seq,
            "time": seq * DT,
            "truth": {"ee": [x, 0.0]},
            "status": {"enabling": True, "brake": brake, "end_stop": end_stop, "deadline_misses": seq // 4},
            "applied": {"holding": holding},
        },
    )


def _synthetic(stats: dict[str, Any] | None = None) -> list[tuple[str, dict[str, Any]]]:
    """11 cycles (states 0..10, state 7 lost), ticks every 5 (setpoint of tick 10 lost), a hold
    over states 3-4, a brake at 6 (holding too), an end-stop touch, two zone entries, the plant's closing Event."""
    msgs = [_state(k, x=0.5 + 1e-4 * k, holding=k in (3, 4, 6), brake=k == 6, end_stop=k == 9) for k in range(11)]
    del msgs[7]
    msgs += [(f"{ROOT}/setpoint", {"seq": 0, "time": 0.005, "mode": "guiding"})]
    msgs += [(f"{ROOT}/setpoint", {"seq": 5, "time": 0.010, "mode": "guiding"})]
    msgs += [(f"{ROOT}/setpoint", {"seq": 5, "time": 0.010, "mode": "replay"})]
    msgs += [(f"{ROOT}/supervisor/damping", {"time": 0.0, "kappa": k}) for k in (0.2, 0.07, 0.3)]
    ev = f"{ROOT}/events"
    msgs += [
        (f"{ev}/supervisor", {"time": 0.002, "kind": "zone_entered", "zone": "singularity"}),
        (f"{ev}/supervisor", {"time": 0.008, "kind": "zone_entered", "zone": "joint2"}),
        (f"{ev}/plant", {"time": 0.003, "kind": "watchdog", "detail": "hold: setpoints late (30 ms)"}),
        (f"{ev}/plant", {"time": 0.005, "kind": "watchdog", "detail": "resumed: after 2 ms"}),
        (f"{ev}/plant", {"time": 0.006, "kind": "watchdog", "detail": "brake: hand chain lost (0.1 s)"}),
        (f"{ev}/plant", {"time": 0.01, "kind": "stopped", "detail": "cycles 10, deadline misses 3, overruns 2, x"}),
    ]
    if stats is not None:
        msgs += [(f"{ROOT}/stats/plant", {"seq": 1, "time": 0.0, "extra": {"holds": 0.0}})]
        msgs += [(f"{ROOT}/stats/plant", {"seq": 2, "time": 0.01, "extra": stats})]
    return msgs


def test_scan_and_summary_from_events_and_states() -> None:
    s = summarize(scan(_synthetic(), 5), {}, 0.25)
    assert s["watchdog_source"] == "Events and states"
    assert s["holds"] == 1 and s["brakes"] == 1  # the watchdog's hold and brake lines
    assert s["hold_s"] == pytest.approx(2 * DT) and s["brake_s"] == pytest.approx(DT)  # states 4; 6
    assert s["cycles"] == 10 and s["overruns"] == 2 and s["deadline_misses"] == 3
    assert (s["states_expected"], s["states_recorded"], s["states_missing"]) == (11, 10, 1)
    assert (s["ticks"], s["setpoints_recorded"], s["setpoints_missing"]) == (3, 2, 1)
    assert s["recorder_lost_states"] is None and s["recorder_lost_setpoints"] is None
    assert s["stale"] == pytest.approx(3 / 10)
    assert s["v_max"] == pytest.approx(0.1)  # 0.1 mm per 1 ms; the gap at state 7 is not a step
    assert s["zones"] == {"singularity": 1, "joint2": 1} and s["damping_events"] == 2
    assert s["end_stop_contacts"] == 1 and s["kappa_min"] == pytest.approx(0.07)
    assert s["minutes"] == pytest.approx(0.010 / 60)
    text = table(s)
    assert "states n/a, setpoints n/a" in text and "states 1 of 11" in text


def test_summary_takes_the_watchdog_and_recorder_totals_from_loopstats() -> None:
    extra = {"holds": 4.0, "hold_s": 0.12, "brakes": 1.0, "brake_s": 0.3}
    msgs = [
        *_synthetic(extra),
        (f"{ROOT}/stats/recorder", {"seq": 1, "extra": {"lost_states": 0, "lost_setpoints": 2}}),
    ]
    s = summarize(scan(msgs, 5), {}, 0.25)
    assert s["watchdog_source"] == "plant LoopStats"
    assert (s["holds"], s["hold_s"], s["brakes"], s["brake_s"]) == (4, 0.12, 1, 0.3)
    assert s["recorder_lost_states"] == 0 and s["recorder_lost_setpoints"] == 2
    # in the position service's process, its LoopStats say it; the plant's are not asked
    assert summarize(scan(msgs, 5), {}, 0.25, servo_service="position")["watchdog_source"] == "Events and states"


def test_closing_event_and_rss() -> None:
    assert closing([{"service": "plant", "detail": "cycles 5, deadline misses 1, overruns 0"}]) == (5, 1)
    assert closing([{"service": "sensor", "detail": "cycles 5, deadline misses 1"}]) is None
    argv = ["python", "-m", "services.runtime.process", "sensor", "--deploy", "d.yaml", "--host", "local"]
    assert service_label(argv) == "sensor"
    assert service_label([*argv[:-1], "robot"]) == "sensor@robot"
    assert service_label(["python", "-c", "pass"]) is None
    assert (vm_rss(os.getpid()) or 0) > 1_000_000 and vm_rss(2**22 + 1) is None
    mb = 1024 * 1024
    assert RssTrack(1, 60.0, 100 * mb, 360.0, 103 * mb).growth_mb_per_10min() == pytest.approx(6.0)
    assert RssTrack(1, 60.0, 100 * mb, 65.0, 103 * mb).growth_mb_per_10min() is None
    sampler = RssSampler(after=0.0)
    sampler.sample()
    assert "launcher" in sampler.tracks and sampler.tracks["launcher"].pid == os.getpid()
    s = summarize(scan(_synthetic(), 5), sampler.tracks, 0.25)
    assert "| launcher | " in table(s)
