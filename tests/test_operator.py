"""The simulated operator (services/operator/core.py): paths, speed profile, reactions, scenarios."""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import pytest

from services.common.config import ConfigError
from services.common.robot import fk2, ik2
from services.operator.core import (
    SCENARIO_DIR,
    Move,
    Operator,
    Phase,
    Reaction,
    Scenario,
    load_scenario,
    resolve_scenario,
)

DT = 0.001
L = (0.325, 0.275)


def _scenario(**kw: object) -> Scenario:
    base: dict[str, object] = {"name": "t", "start_delay": 0.3, "hand_speed": 0.1, "hand_accel": 0.5, "hold": 0.2}
    base.update(kw)
    return Scenario.model_validate(base)


def _follow(
    op: Operator, seconds: float, tool: tuple[float, float], felt: tuple[float, float] = (0.0, 0.0)
) -> list[Any]:
    """Step with a tool that sits exactly on the anchor (a perfectly compliant arm)."""
    out = []
    t = 0.0
    for _ in range(round(seconds / DT)):
        o = op.step(t, tool, felt)
        out.append((t, o))
        if o.engaged:
            tool = o.anchor
        t += DT
    return out


def test_waits_for_taring_then_follows_waypoints_at_hand_speed() -> None:
    op = Operator(_scenario(waypoints=[(0.1, 0.0), (0.1, 0.1)]), L)
    out = _follow(op, 4.0, (0.4, 0.0))
    assert all(not o.engaged for t, o in out if t < 0.3)  # no grip while the sensor tares
    speeds = [math.hypot(*o.velocity) for _, o in out]
    assert max(speeds) == pytest.approx(0.1, abs=1e-9)
    # passes through both waypoints and comes to rest at the last one
    pts = [o.anchor for _, o in out if o.engaged]
    assert min(math.dist(p, (0.5, 0.0)) for p in pts) < 1e-6
    assert math.dist(pts[-1], (0.5, 0.1)) < 1e-9
    # 0.2 m at 0.1 m/s plus the accelerations and the hold, then it lets go
    done = next(t for t, o in out if o.done)
    assert 2.3 < done < 2.9
    assert not out[-1][1].engaged


def test_speed_profile_accelerates_and_brakes() -> None:
    op = Operator(_scenario(waypoints=[(0.2, 0.0)], hand_accel=0.25), L)
    out = _follow(op, 3.5, (0.4, 0.0))
    v = [o.velocity[0] for _, o in out]
    acc = [(b - a) / DT for a, b in itertools.pairwise(v)]
    assert max(acc) <= 0.25 + 1e-6
    assert sorted(acc)[1] >= -0.25 * 1.2  # braking on sqrt(2 a d) overshoots a little per step; the last step more
    assert max(v) == pytest.approx(0.1)


def test_joint_space_move_sweeps_the_arc() -> None:
    q0 = (math.radians(70), math.radians(85))
    start = fk2(*q0, *L)
    op = Operator(_scenario(moves=[Move(joints_deg=(100.0, 85.0))]), L)
    out = _follow(op, 6.0, start)
    r0 = math.hypot(*start)
    for _, o in out:
        assert math.hypot(*o.anchor) == pytest.approx(r0, abs=2e-4)  # q2 fixed: a circle about the base
    q_end = ik2(out[-1][1].anchor[0], out[-1][1].anchor[1], L[0], L[1], 1.0) if out[-1][1].engaged else None
    pts = [o.anchor for _, o in out if o.engaged]
    q_last = ik2(pts[-1][0], pts[-1][1], L[0], L[1], 1.0)
    assert math.degrees(q_last[0]) == pytest.approx(100.0, abs=0.05)
    assert q_end is None or math.degrees(q_end[1]) == pytest.approx(85.0, abs=0.05)


def _reactive(**reaction: object) -> Scenario:
    r = Reaction.model_validate({"force_threshold": 15.0, "force_dwell": 0.1, "grace": 0.2, **reaction})
    return _scenario(
        behaviour="reactive",
        reaction=r,
        moves=[Move(to=(0.3, 0.0)), Move(to=(0.0, 0.05), react=False)],
    )


def _push_against(op: Operator, seconds: float, wall_x: float, k: float = 1000.0) -> list[Any]:
    """A tool that follows the hand but stops at x = ``wall_x``; the felt force is the spring's."""
    tool = (0.4, 0.0)
    out = []
    t = 0.0
    for _ in range(round(seconds / DT)):
        felt = (k * (op._anchor[0] - tool[0]), 0.0) if op.phase not in (Phase.WAIT, Phase.DONE) else (0.0, 0.0)
        o = op.step(t, tool, felt)
        out.append((t, o))
        if o.engaged:
            tool = (min(o.anchor[0], wall_x), o.anchor[1])
        t += DT
    return out


def test_reactive_operator_backs_off_after_the_dwell_and_changes_direction() -> None:
    op = Operator(_reactive(lag_ratio=0.0), L)  # the force alone
    out = _push_against(op, 5.0, wall_x=0.5)
    assert len(op.reactions) == 1
    r = op.reactions[0]
    assert r.move == 0 and "felt" in r.reason
    # force > 15 N needs the hand 15 mm past the wall, then 0.1 s of dwell
    t_over = next(t for t, o in out if o.anchor[0] > 0.5 + 0.015)
    assert r.t == pytest.approx(t_over + 0.1, abs=0.01)
    # it then eases off behind the tool point, and goes on with the next move (up in y)
    after = [o for t, o in out if t > r.t + 0.2 and o.engaged]
    assert min(o.anchor[0] for o in after) < 0.5 - 0.01
    assert max(o.anchor[1] for o in after) == pytest.approx(0.05, abs=1e-6)
    assert max(o.anchor[0] for _, o in out) < 0.5 + 0.015 + 0.1 * 0.1 + 1e-3  # never pushed much further


def test_reactive_operator_reacts_to_a_lagging_arm() -> None:
    sc = _reactive(force_threshold=500.0, lag_ratio=0.5, lag_dwell=0.1)
    op = Operator(sc, L)
    tool = (0.4, 0.0)
    t = 0.0
    for _ in range(3000):
        o = op.step(t, tool)
        if o.engaged:  # the arm moves at a third of the hand's speed: it got heavy
            tool = (tool[0] + DT * math.hypot(*o.velocity) / 3.0, 0.0)
        t += DT
        if op.reactions:
            break
    assert op.reactions and "intended" in op.reactions[0].reason
    assert op.reactions[0].t == pytest.approx(0.3 + 0.2 + 0.1, abs=0.05)  # grip + grace + dwell


def test_no_reaction_during_the_grace_period_or_on_non_reacting_moves() -> None:
    op = Operator(_reactive(grace=10.0), L)  # neither force nor lag counts
    _push_against(op, 4.0, wall_x=0.45)
    assert op.reactions == []
    sc = _reactive().model_copy(update={"moves": [Move(to=(0.3, 0.0), react=False)]})
    op = Operator(sc, L)
    _push_against(op, 4.0, wall_x=0.45)
    assert op.reactions == []


def test_stubborn_operator_pushes_up_to_max_force_then_goes_on() -> None:
    sc = _scenario(behaviour="stubborn", max_force=40.0, patience=0.5, moves=[Move(to=(0.3, 0.0)), Move(to=(0, 0))])
    op = Operator(sc, L)
    out = _push_against(op, 6.0, wall_x=0.5)
    assert op.reactions == []
    lead = max(o.anchor[0] for _, o in out) - 0.5
    assert lead == pytest.approx(0.040, abs=0.001)  # 40 N through the 1000 N/m spring, no more
    assert math.dist(next(o.anchor for _, o in reversed(out) if o.engaged), (0.4, 0.0)) < 1e-6


def test_hands_off_scenario_never_engages() -> None:
    op = Operator(load_scenario(resolve_scenario("hands_off")), L)
    out = _follow(op, 1.0, (0.4, 0.1))
    assert not any(o.engaged for _, o in out)
    assert all(o.done for _, o in out)


@pytest.mark.parametrize("path", sorted(SCENARIO_DIR.glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_scenarios_load(path: Path) -> None:
    sc = load_scenario(path)
    assert sc.name
    if sc.engage:
        assert sc.all_moves()
    if sc.q0_deg is not None:
        assert sc.duration is not None


def test_scenario_errors_name_the_field(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("name: x\nbehaviour: reactive\nmoves:\n  - {to: [0.1, 0.0], at: [0.2, 0.0]}\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: moves\[0\]"):
        load_scenario(p)
    p.write_text("name: x\nhand_speed: -1\nwaypoints: [[0.1, 0.0]]\n")
    with pytest.raises(ConfigError, match="hand_speed"):
        load_scenario(p)
    p.write_text("name: x\n")
    with pytest.raises(ConfigError, match="needs 'moves' or 'waypoints'"):
        load_scenario(p)


def _run(op: Operator, t0: float, t1: float, tool: tuple[float, float], braked: bool) -> list[Any]:
    """Step from ``t0`` to ``t1`` [s] with the tool on the anchor while gripped (or held where it is)."""
    out = []
    for k in range(round((t1 - t0) / DT)):
        t = t0 + k * DT
        o = op.step(t, tool, braked=braked)
        out.append((t, o))
        if o.engaged and not braked:
            tool = o.anchor
    return out


def test_operator_lets_go_of_a_braked_arm_and_grips_again_where_the_tool_is() -> None:
    sc = _scenario(waypoints=[(0.3, 0.0)])
    rg = sc.regrip
    op = Operator(sc, L)
    start = (0.4, 0.0)
    out = _run(op, 0.0, 1.0, start, braked=False)
    tool = out[-1][1].anchor
    assert out[-1][1].engaged and tool[0] > 0.45  # moving along the path
    braked = _run(op, 1.0, 1.2, tool, braked=True)  # the arm locks under the hand
    let_go = next(t for t, o in braked if not o.engaged)
    assert let_go == pytest.approx(1.0 + rg.notice, abs=1.5 * DT)
    assert op.releases == [pytest.approx(let_go)]
    assert all(not o.engaged and o.anchor == tool for t, o in braked if t >= let_go)
    # the brake comes off while released (the controller saw the switch released): it grips
    # again after the release time, where the tool is, and goes on towards the same target
    again = _run(op, 1.2, 4.5, tool, braked=False)
    grip = next(t for t, o in again if o.engaged)
    assert grip == pytest.approx(let_go + rg.release, abs=1.5 * DT)
    first = next(o for _, o in again if o.engaged)
    assert first.anchor == tool and first.velocity == (0.0, 0.0)  # no pull at the grip
    assert max(o.anchor[0] for _, o in again) > tool[0] + 0.05  # guiding goes on
    assert math.dist(again[-1][1].anchor, (0.7, 0.0)) < 1e-9  # and reaches the move's target


def test_operator_tolerates_a_brake_just_after_gripping_and_retries_after_the_grace() -> None:
    sc = _scenario(waypoints=[(0.3, 0.0)])
    rg = sc.regrip
    op = Operator(sc, L)
    _run(op, 0.0, 1.0, (0.4, 0.0), braked=False)
    tool = op.step(1.0, (0.45, 0.0)).anchor
    out = _run(op, 1.0, 3.0, tool, braked=True)  # braked all along: release, regrip, ... again
    n = len(op.releases)
    cycle = rg.notice + rg.release + rg.grace  # let go, wait, grip, tolerate, notice again
    assert n == pytest.approx(2.0 / cycle, abs=1.0)
    assert all(b - a == pytest.approx(cycle, abs=3 * DT) for a, b in itertools.pairwise(op.releases))
    assert any(o.engaged for t, o in out if t > op.releases[0] + rg.release)


def test_operator_who_does_not_regrip_keeps_holding_a_braked_arm() -> None:
    op = Operator(_scenario(waypoints=[(0.3, 0.0)], regrip={"enabled": False}), L)
    _run(op, 0.0, 1.0, (0.4, 0.0), braked=False)
    out = _run(op, 1.0, 2.0, (0.45, 0.0), braked=True)
    assert all(o.engaged for _, o in out) and op.releases == []
