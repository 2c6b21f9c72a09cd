"""The limits hold against every push: the stubborn family in process (the real cores, the
safety monitor and the FMU with the nodes' lockstep timing), and what breaks without the
derived margin or without the monitor."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

import leadthrough.stability.closed_loop as closed_loop
from leadthrough.gains import load_gains, safety_limits
from leadthrough.study.stubborn import FamilyOutcome, family, run_scenario
from services.common.limits import SafetyLimits, assemble
from services.common.robot import kappa2, load_robot

ROBOT = load_robot()
GAINS = load_gains()
KAPPA_MIN = GAINS.impedance.safety.kappa_min
LIMITS = safety_limits(ROBOT, GAINS)


def _runs(forces: tuple[float, ...], shape: str = "step") -> list[FamilyOutcome]:
    return [run_scenario(sc, ROBOT, GAINS) for sc in family(forces) if f" {shape} " in sc.name]


@pytest.fixture(scope="module")
def runs() -> list[FamilyOutcome]:
    return _runs((60.0, 250.0))


def test_no_contact_no_range_end_no_kappa_below_kappa_min(runs: list[FamilyOutcome]) -> None:
    assert len(runs) == 18
    for o in runs:
        assert not o.end_stop, o.name
        assert min(o.min_to_end_deg) > 0.0, (o.name, o.min_to_end_deg)
        assert o.min_kappa >= KAPPA_MIN, (o.name, o.min_kappa)


def test_below_capacity_no_stop_above_it_a_counted_stop(runs: list[FamilyOutcome]) -> None:
    by = {o.name: o for o in runs}
    for o in runs:
        if o.force == 60.0:  # under what the servo holds on these levers: the hard layer alone
            assert o.safety_stops == 0, o.name
    for where in ("joint 1 end", "joint 2 end", "stretched arm"):
        o = by[f"stubborn 250 N step into the {where}, leans on"]
        assert o.safety_stops >= 1 and o.peak_force > 200.0, (o.name, o.safety_stops, o.peak_force)
        assert o.events[0].startswith("safety stop:")


def test_guiding_comes_back_after_release_and_press(runs: list[FamilyOutcome]) -> None:
    for o in runs:
        if o.name.endswith("gives up"):
            assert o.back, o.name
            if o.safety_stops:
                assert any("fresh press" in e for e in o.events), o.name


def _patched(monkeypatch: pytest.MonkeyPatch, limits: SafetyLimits | None = None, monitor: Any = None) -> None:
    if limits is not None:
        monkeypatch.setattr(closed_loop, "safety_limits", lambda robot, gains, rate: limits)
    if monitor is not None:
        monkeypatch.setattr(closed_loop, "SafetyMonitor", monitor)


def _one(name: str) -> FamilyOutcome:
    sc = next(s for s in family((60.0, 250.0)) if s.name == name)
    return run_scenario(sc, ROBOT, GAINS)


def test_without_the_margin_the_arm_passes_its_range(monkeypatch: pytest.MonkeyPatch) -> None:
    """The margin is what keeps the arm inside: set to 0, a 60 N push takes joint 2 past its range end."""
    zero = tuple(dataclasses.replace(j, margin=j.deflection + j.watch) for j in LIMITS.joints)
    lim = assemble(ROBOT, zero, KAPPA_MIN)
    lim = dataclasses.replace(lim, setpoint=lim.protected, setpoint_floor=lim.q2_kappa_min)
    _patched(monkeypatch, limits=lim)
    o = _one("stubborn 60 N step into the joint 2 end, pushes on")
    assert o.min_to_end_deg[1] < 0.0, o.min_to_end_deg


class _NoMonitor:
    """A monitor that never stops (the safety monitor removed)."""

    def __init__(self, *a: object) -> None:
        self.stopped = False
        self.stops = 0

    @classmethod
    def for_robot(cls, *a: object) -> _NoMonitor:
        return cls()

    def step(self, q: object, qd: object, f: object, enabling: object, act: Any) -> Any:
        from services.plant.safety import Verdict

        return Verdict(act, False)


def test_without_the_monitor_a_hard_push_reaches_the_end_stop(monkeypatch: pytest.MonkeyPatch) -> None:
    _patched(monkeypatch, monitor=_NoMonitor)
    o = _one("stubborn 250 N step into the joint 2 end, leans on")
    assert o.end_stop or o.min_to_end_deg[1] < 0.0, o


def test_kappa_floor_is_the_derived_one(runs: list[FamilyOutcome]) -> None:
    """The stretched-arm pushes end at the setpoint floor less at most the servo's give."""
    floor = kappa2(LIMITS.setpoint_floor - LIMITS.joints[1].margin, ROBOT.links[0].length, ROBOT.links[1].length)
    for o in runs:
        if "stretched" in o.name:
            assert o.min_kappa >= floor, (o.name, o.min_kappa, floor)
