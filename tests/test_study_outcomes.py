"""The study's populations, near-boundary tasks and continuous outcomes (leadthrough/study).

MAIN's push draws must stay those the study has always drawn (their hash is fixed here), the
held-out and sensitivity populations must lie in their ranges, the approach tasks' targets short
of the critical zones, and each run's continuous outcomes consistent with one another; the
nuisance probe (approach tasks) must tell a strategy that warns from one that does not.
"""

from __future__ import annotations

import hashlib
import json
import math

import pytest

from leadthrough.gains import Gains
from leadthrough.study.sampling import (
    APPROACH_GAP_DEG,
    APPROACH_GAP_MM,
    APPROACH_PAUSE,
    APPROACH_START,
    B_D,
    GRIP_STIFFNESS_RANGE,
    JOINT_ZONE_START_DEG,
    LINKS,
    MAIN,
    R_ZONE,
    SENSITIVITY_FACTORS,
    SENSITIVITY_PARAMS,
    SHIFTED,
    SPEED_RANGE,
    STUBBORN_FORCE_RANGE,
    OperatorSample,
    approach_move,
    draw,
    draw_many,
    draw_task,
    duration,
    population_named,
    scenario,
    sensitivity_population,
)
from leadthrough.study.simulate import RunOutcome, run_one
from leadthrough.study.strategies import repulsion_for, strategy_gains
from services.common.robot import fk2, ik2, kappa2
from services.supervisor.core import Supervisor

#: sha256 of the first 100 MAIN draws of seeds 0 and 7 (the fields every draw had), computed
#: from the sampling code before populations and approach tasks were added
MAIN_DRAWS_SHA256 = "25b202fc08758d487b0cf5cfa383cc52b6d6092148545cc75e83037c15a49488"
PUSH_FIELDS = (
    "seed",
    "index",
    "experiment",
    "behaviour",
    "speed",
    "accel",
    "reaction_time",
    "grip_stiffness",
    "grip_damping",
    "q0_deg",
    "direction",
    "max_force",
    "fmu_seed",
)


def test_main_draws_are_unchanged() -> None:
    h = hashlib.sha256()
    for seed in (0, 7):
        for i in range(100):
            d = draw(seed, i).to_dict()
            assert d["task"] == "push" and d["population"] == "main" and d["target_gap"] == 0.0
            h.update(json.dumps({k: d[k] for k in PUSH_FIELDS}, sort_keys=True).encode())
    assert h.hexdigest() == MAIN_DRAWS_SHA256
    assert draw(3, 5, MAIN) == draw(3, 5)


def test_shifted_population_lies_in_its_ranges() -> None:
    seen = set()
    for i in range(200):
        s = draw(4, i, SHIFTED)
        seen.add((s.experiment, s.behaviour))
        assert s.population == "shifted" and s.task == "push"
        assert 0.25 <= s.speed <= 0.40 and 0.35 <= s.reaction_time <= 0.60
        lo, hi = STUBBORN_FORCE_RANGE if s.behaviour == "stubborn" else (80.0, 150.0)
        assert lo <= s.max_force <= hi
        assert s != draw(4, i)  # a stream of its own
    assert len(seen) == 6
    forces = [s.max_force for s in (draw(4, i, SHIFTED) for i in range(200)) if s.behaviour == "reactive"]
    assert min(forces) < 90.0 and max(forces) > 140.0  # drawn, not fixed
    assert population_named("shifted") == SHIFTED and population_named("main") == MAIN


def test_sensitivity_populations_vary_one_parameter_on_mains_draws() -> None:
    for param in SENSITIVITY_PARAMS:
        for f in SENSITIVITY_FACTORS:
            pop = sensitivity_population(param, f)
            assert population_named(pop.name) == pop and pop.name == f"sensitivity:{param}:{f:g}"
            for i in range(40):
                s, m = draw(2, i, pop), draw(2, i)
                assert s.behaviour == "reactive" and s.population == pop.name
                assert (s.experiment, s.speed, s.reaction_time, s.q0_deg) == (
                    m.experiment,
                    m.speed,
                    m.reaction_time,
                    m.q0_deg,
                )
                r, rm = scenario(s).reaction, scenario(m).reaction
                k = f if param == "force_factor" else 1.0
                assert r.force_threshold == pytest.approx(max(5.0, k * 1.5 * B_D * s.speed))
                assert r.lag_ratio == pytest.approx(1.0 - (0.25 * f if param == "lag_margin" else 0.25))
                assert s.max_force == (80.0 * f if param == "reactive_force" else 80.0)
                lo, hi = GRIP_STIFFNESS_RANGE
                g = f if param == "grip_stiffness" else 1.0
                assert lo * g <= s.grip_stiffness <= hi * g
                if param != "grip_stiffness":
                    assert s.grip_stiffness == m.grip_stiffness
                assert not r.follow_pace and rm.lead_max == 0.0
    with pytest.raises(ValueError):
        sensitivity_population("speed", 0.5)
    with pytest.raises(ValueError):
        population_named("elsewhere")


def test_only_operators_faster_than_the_speed_cap_follow_the_arms_pace() -> None:
    for s in draw_many(1, 60):
        r = scenario(s).reaction
        assert not r.follow_pace and r.lead_max == 0.0  # MAIN: the arm follows the hand
    for s in (draw(1, i, SHIFTED) for i in range(60)):
        r = scenario(s).reaction
        fast = s.behaviour == "reactive" and s.speed > SPEED_RANGE[1]
        assert r.follow_pace == fast
        if fast:
            # the grip's stretch at the lead limit pulls the arm at the cap, below the force threshold
            assert B_D * SPEED_RANGE[1] < s.grip_stiffness * r.lead_max < r.force_threshold


def _tool_radius(q_deg: tuple[float, float]) -> float:
    return math.hypot(*fk2(math.radians(q_deg[0]), math.radians(q_deg[1]), *LINKS))


def test_approach_targets_lie_short_of_the_zones(gains: Gains) -> None:
    starts = []
    for rb in gains.supervisor.joints:
        starts.append(sorted({abs(p) for mf in rb.sets.values() for p in mf.points})[-2])
    assert tuple(starts) == JOINT_ZONE_START_DEG
    upper = gains.supervisor.kappa_bands()[1]
    q2_zone = math.acos((R_ZONE**2 - LINKS[0] ** 2 - LINKS[1] ** 2) / (2 * LINKS[0] * LINKS[1]))
    assert kappa2(q2_zone, *LINKS) == pytest.approx(upper, abs=0.002)
    seen = set()
    for i in range(300):
        s = draw_task(6, i)
        seen.add(s.experiment)
        assert s.task == "approach" and s.behaviour == "reactive" and s.population == "main"
        m = approach_move(s)
        assert m.pause == APPROACH_PAUSE
        x0 = fk2(math.radians(s.q0_deg[0]), math.radians(s.q0_deg[1]), *LINKS)
        if s.experiment == "singularity":
            assert APPROACH_GAP_MM[0] <= s.target_gap * 1000.0 <= APPROACH_GAP_MM[1]
            assert m.at is not None
            assert math.hypot(*m.at) == pytest.approx(R_ZONE - s.target_gap, abs=1e-6)
            target_q = ik2(m.at[0], m.at[1], *LINKS, 1.0)
            assert kappa2(target_q[1], *LINKS) > upper  # short of the zone
            dist = math.dist(x0, m.at)
        else:
            j = 0 if s.experiment == "joint1" else 1
            assert APPROACH_GAP_DEG[0] <= s.target_gap <= APPROACH_GAP_DEG[1]
            assert m.joints_deg is not None
            assert abs(m.joints_deg[j]) == pytest.approx(JOINT_ZONE_START_DEG[j] - s.target_gap)
            assert m.joints_deg[1 - j] == s.q0_deg[1 - j]
            target_q = (math.radians(m.joints_deg[0]), math.radians(m.joints_deg[1]))
            r = _tool_radius(s.q0_deg) if j == 0 else LINKS[1]
            dist = abs(math.radians(m.joints_deg[j] - s.q0_deg[j])) * r  # the arc the tool sweeps
        assert APPROACH_START[0] - 1e-6 <= dist <= APPROACH_START[1] + 1e-6, (s, dist)
        for q in ((math.radians(s.q0_deg[0]), math.radians(s.q0_deg[1])), target_q):
            out = Supervisor(gains.supervisor, LINKS).step(q)
            assert out.b_c == 0.0 and out.b_j == (0.0, 0.0), s  # no paper FLC acts at start or target
    assert seen == {"singularity", "joint1", "joint2"}
    assert draw_task(6, 3) == draw_task(6, 3) and draw_task(6, 3) != draw_task(7, 3)
    assert draw_task(6, 3, SHIFTED).population == "shifted" and 0.25 <= draw_task(6, 3, SHIFTED).speed <= 0.4


# ---------------------------------------------------------------------- runs


def _consistent(o: RunOutcome) -> None:
    assert o.reach_mm >= 0.0 and o.impulse_ns > 0.0 and o.peak_speed > 0.0
    assert o.quasi_static_force <= o.peak_force + 1e-6
    assert o.over_reduced_time <= o.guiding_time + 1e-9
    assert 0.0 < o.task_time <= o.time
    assert o.past_edge_time <= o.zone_time + 1e-9
    assert o.guiding_time <= o.time + 1e-9
    if o.crossed_kappa:  # kappa below 0.04: the tool within ~2.8 mm of full reach
        assert o.reach_mm < 2.8 and o.past_edge_time > 0.0
    if o.crossed:
        assert o.zone_time > 0.0


def _fast_reactive_singularity(n: int) -> list[OperatorSample]:
    return [
        s for s in draw_many(0, 200) if s.experiment == "singularity" and s.behaviour == "reactive" and s.speed >= 0.15
    ][:n]


def test_continuous_outcomes_are_consistent() -> None:
    s = _fast_reactive_singularity(1)[0]
    base, paper = run_one(s, "baseline"), run_one(s, "paper")
    for o in (base, paper):
        _consistent(o)
        assert o.work_j > 0.0 and o.task == "push" and o.group == "main"
    assert base.crossed_kappa and not base.warned  # no supervisor: nothing warns
    assert paper.warned and paper.zone_time > 0.0
    assert base.reach_mm < paper.reach_mm
    stubborn = next(x for x in draw_many(0, 200) if x.experiment == "joint1" and x.behaviour == "stubborn")
    o = run_one(stubborn, "paper")
    _consistent(o)
    assert o.work_j > 0.0 and o.warned


def test_an_approach_run_ends_after_the_hold() -> None:
    s = next(x for x in (draw_task(0, i) for i in range(50)) if x.experiment == "joint2")
    o = run_one(s, "baseline")
    _consistent(o)
    assert o.task == "approach" and not o.reacted and not o.crossed
    assert o.time < duration(s) - 1.0  # ended at the task's end, not the run's
    assert o.task_time > APPROACH_PAUSE
    assert o.max_abs_deg[1] < JOINT_ZONE_START_DEG[1]  # it stopped short of the zone


def test_the_nuisance_probe_tells_baseline_from_predictive() -> None:
    near = [
        s
        for s in (draw_task(0, i) for i in range(300))
        if s.experiment == "singularity" and s.target_gap < 0.01 and s.speed > 0.12
    ][:12]
    assert len(near) == 12
    base = [run_one(s, "baseline") for s in near]
    pred = [run_one(s, "predictive") for s in near]
    for o in base + pred:
        _consistent(o)
    assert not any(o.warned for o in base)
    assert sum(o.warned for o in pred) >= 3
    assert sum(o.work_j for o in pred) > sum(o.work_j for o in base)


def test_fast_reactive_operators_follow_the_arm_into_the_zone() -> None:
    ops = [s for s in (draw(0, i, SHIFTED) for i in range(30)) if s.behaviour == "reactive"][:16]
    for s in ops:
        o = run_one(s, "paper")
        _consistent(o)
        assert not o.unprompted and o.zone_time > 0.0, (s, o)  # it reached the zone before it turned


def test_run_one_takes_a_repulsion(gains: Gains) -> None:
    s = _fast_reactive_singularity(1)[0]
    g = strategy_gains("repulsive", gains)
    weak = run_one(s, "repulsive", repulsion=repulsion_for(g, LINKS, force_max=5.0))
    strong = run_one(s, "repulsive", repulsion=repulsion_for(g, LINKS, force_max=80.0))
    assert weak.warned and strong.warned
    assert strong.min_kappa > weak.min_kappa
