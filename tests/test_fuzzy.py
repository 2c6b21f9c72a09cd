"""Takagi-Sugeno supervisors against an independent implementation (simpful) and hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from simpful import FuzzySet, FuzzySystem, LinguisticVariable

from leadthrough.gains import Cores, Gains
from services.supervisor.fuzzy import MembershipFunction, RuleBase


def _simpful_points(mf: MembershipFunction, lo: float, hi: float) -> list[list[float]]:
    p = mf.points
    if mf.shape == "ramp_down":
        return [[lo, 1.0], [p[0], 1.0], [p[1], 0.0], [hi, 0.0]]
    if mf.shape == "ramp_up":
        return [[lo, 0.0], [p[0], 0.0], [p[1], 1.0], [hi, 1.0]]
    if mf.shape == "triangle":
        return [[lo, 0.0], [p[0], 0.0], [p[1], 1.0], [p[2], 0.0], [hi, 0.0]]
    return [[lo, 0.0], [p[0], 0.0], [p[1], 1.0], [p[2], 1.0], [p[3], 0.0], [hi, 0.0]]


def _simpful(rb: RuleBase, lo: float, hi: float) -> FuzzySystem:
    fs = FuzzySystem(show_banner=False, verbose=False)
    sets = [FuzzySet(points=_simpful_points(mf, lo, hi), term=name) for name, mf in rb.sets.items()]
    fs.add_linguistic_variable("x", LinguisticVariable(sets, universe_of_discourse=[lo, hi]))
    rules = []
    for i, r in enumerate(rb.rules):
        fs.set_crisp_output_value(f"out{i}", r.then)
        rules.append(f"IF (x IS {r.if_}) THEN (y IS out{i})")
    fs.add_rules(rules)
    return fs


def _check_against_simpful(rb: RuleBase, xs: np.ndarray, lo: float, hi: float) -> None:
    ref = _simpful(rb, lo, hi)
    ts = rb.compile()
    for x in xs:
        ref.set_variable("x", float(x))
        expect = rb.gain * float(ref.Sugeno_inference(["y"])["y"])
        assert ts(float(x)) == pytest.approx(expect, abs=1e-9), x


def test_singularity_flc_matches_simpful(gains: Gains) -> None:
    xs = np.concatenate([np.linspace(0.0, 0.2, 81), [0.04, 0.12, 0.5, 1.0]])
    _check_against_simpful(gains.supervisor.singularity, xs, 0.0, 1.0)


def test_joint_flcs_match_simpful(gains: Gains) -> None:
    for rb in gains.supervisor.joints:
        xs = np.concatenate([np.linspace(-140.0, 140.0, 113), [-130.0, -105.0, -90.0, 90.0, 105.0, 110.0, 130.0]])
        _check_against_simpful(rb, xs, -180.0, 180.0)


def test_singularity_values_at_inside_outside_bands(gains: Gains) -> None:
    f = gains.supervisor.singularity.compile()
    assert f(0.5) == 0.0 and f(0.12) == 0.0  # outside the zone: no extra damping
    assert f(0.04) == 250.0 and f(0.0) == 250.0  # at/below the lower band: full
    assert f(0.08) == pytest.approx(125.0)  # halfway: half (linear memberships)


def test_joint_values_by_hand(gains: Gains) -> None:
    j1, j2 = (rb.compile() for rb in gains.supervisor.joints)
    assert j1(0.0) == 0.0 and j1(89.9) == 0.0 and j1(-90.0) == 0.0
    assert j1(100.0) == pytest.approx(12.5) and j1(-100.0) == pytest.approx(12.5)
    assert j1(110.0) == 25.0 and j1(120.0) == 25.0
    assert j2(105.0) == 0.0 and j2(117.5) == pytest.approx(12.5) and j2(-130.0) == 25.0


def test_supervisor_zone_events(cores: Cores) -> None:
    sup = cores.supervisor
    out = sup.step((0.0, math.radians(90)))
    assert out.events == () and not out.singular_zone and out.b_c == 0.0
    out = sup.step((0.0, math.radians(15)))  # kappa ~ 0.054: inside the critical zone
    assert out.singular_zone and [e.zone for e in out.events] == ["singularity"] and out.events[0].entered
    out = sup.step((math.radians(100), math.radians(15)))
    assert out.joint_zones == (True, False) and out.b_j[0] == pytest.approx(12.5)
    assert [(e.zone, e.entered) for e in out.events] == [("joint1", True)]
    out = sup.step((0.0, math.radians(90)))
    assert {(e.zone, e.entered) for e in out.events} == {("singularity", False), ("joint1", False)}


def test_supervisor_nan_gives_the_largest_damping(cores: Cores) -> None:
    out = cores.supervisor.step((float("nan"), 0.0))
    assert out.b_c == cores.supervisor.b_c_max and out.b_j == cores.supervisor.b_j_max


def test_membership_validation() -> None:
    with pytest.raises(ValueError, match="takes 4 points"):
        MembershipFunction(shape="trapezoid", points=[0.0, 1.0])
    with pytest.raises(ValueError, match="non-decreasing"):
        MembershipFunction(shape="triangle", points=[0.0, 2.0, 1.0])
    with pytest.raises(ValueError, match="names no set"):
        RuleBase.model_validate(
            {"gain": 1.0, "sets": {"a": {"shape": "ramp_up", "points": [0, 1]}}, "rules": [{"if": "b", "then": 1}]}
        )
