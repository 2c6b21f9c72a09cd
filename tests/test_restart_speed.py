"""The kill test's no-jump rule, against the pure impedance core (no bus, no plant).

A fresh-clone run of ``tests/test_services_kill.py::test_kill_each_service_while_guiding`` once
failed with two consecutive setpoints 1.57 mm apart (0.31 m/s > ``impedance.max_speed``). The
pair was a guided setpoint and the one answering the next chain state, in which the plant had
braked (its command watchdog after the position service was killed, or its own shutdown at the
test's SIGTERM). There the core starts again from the measured pose (engaged False, or idle with
the switch released), so the setpoint falls back onto the arm by the servo's tracking lag, which
reaches 1.6 mm in that scenario; nobody drives the arm with it (the position controller is dead,
braking or holding). The rule therefore checks the speed only between setpoints the arm is
driven along and checks every stop against the tool.
"""

from __future__ import annotations

import math
from typing import Any

from services.common.robot import fk2, ik2
from services.impedance.core import FallbackDamping, Impedance, ImpedanceConfig, ImpedanceInput
from tests.test_services_kill import setpoint_violations

L = (0.325, 0.275)  # m, the robot file's links
EVERY = 5  # plant cycles per chain tick (1 kHz plant, 200 Hz chain)
DT = 0.005  # s, chain period
MAX_SPEED = 0.25  # m/s
STEP_MAX = 1.02 * MAX_SPEED * DT  # the kill test's bound per chain period
LEAD = 1.6e-3  # m the guided setpoint leads the arm (servo tracking lag under the hand's pull)


def _core() -> Impedance:
    cfg = ImpedanceConfig(supervisor_enabled=False, fallback_damping=FallbackDamping(b_c=2000.0, b_j=(250.0, 250.0)))
    rng = math.radians(110.0), math.radians(130.0)
    return Impedance(cfg, L, (-rng[0], -rng[1]), (rng[0], rng[1]), math.radians(7.5))


def _q(x: tuple[float, float]) -> tuple[float, float]:
    return ik2(x[0], x[1], L[0], L[1], 1.0)


def _record(
    brake_at: int, *, released: bool = False, engaged_after: bool = False
) -> tuple[dict[int, dict[str, Any]], dict[int, dict[str, Any]]]:
    """Setpoints and states as the recorder has them: the core guided along +x with the arm
    ``LEAD`` behind its setpoint, until the plant brakes at tick ``brake_at`` (``released``: the
    hand lets go too, so the node publishes idle at the measured pose; ``engaged_after``: the states
    say the plant stayed engaged, so the same fall-back is a jump the arm would be driven along)."""
    imp = _core()
    sp: dict[int, dict[str, Any]] = {}
    st: dict[int, dict[str, Any]] = {}
    x_arm = (0.30, 0.25)
    for k in range(brake_at + 3):
        seq, t = k * EVERY, k * DT
        braked = k >= brake_at
        inp = ImpedanceInput(
            t=t,
            q=_q(x_arm),
            force=(10.0, 0.0),
            force_valid=True,
            force_time=t,
            engaged=not braked,
            enabling=not (braked and released),
        )
        out = imp.step(inp, DT)
        idle = not inp.enabling and abs(out.v_des[0]) + abs(out.v_des[1]) < 1e-4  # the node's rule
        q_des = inp.q if idle else out.q_des
        sp[seq] = {"seq": seq, "mode": "idle" if idle else "guiding", "q_des": list(q_des)}
        on = not braked or engaged_after
        st[seq] = {"status": {"enabled": on, "brake": not on}, "truth": {"ee": list(x_arm)}}
        if not braked:  # the arm follows LEAD behind the new setpoint; braked, it stays
            xd = fk2(out.q_des[0], out.q_des[1], L[0], L[1])
            x_arm = (xd[0] - LEAD, xd[1])
    return sp, st


def _steps(sp: dict[int, dict[str, Any]]) -> list[float]:
    xs = {c: fk2(s["q_des"][0], s["q_des"][1], L[0], L[1]) for c, s in sp.items()}
    return [math.dist(xs[c], xs[c + EVERY]) for c in sorted(sp) if c + EVERY in sp]


def test_brake_drops_the_setpoint_onto_the_arm() -> None:
    """The mechanism: the setpoint answering the braked state is the measured pose, LEAD back."""
    sp, st = _record(brake_at=40)
    steps = _steps(sp)
    assert max(steps[:39]) <= MAX_SPEED * DT + 1e-12  # guided: the core's speed limit holds
    assert steps[39] == max(steps) > STEP_MAX  # the old check: "1.6 mm in 5 ms", a false alarm
    assert math.isclose(steps[39], LEAD, rel_tol=1e-6)  # back by the lead, onto the arm
    b = 40 * EVERY
    assert sp[b]["mode"] == "guiding" and st[b]["status"]["brake"]
    q = sp[b]["q_des"]
    assert math.dist(fk2(q[0], q[1], L[0], L[1]), st[b]["truth"]["ee"]) < 1e-9  # exactly at the tool


def test_stops_are_checked_at_the_tool_not_against_the_speed() -> None:
    sp, st = _record(brake_at=40)
    assert setpoint_violations(sp, st, EVERY, L, STEP_MAX) == []
    # the test's SIGTERM: the plant brakes for its shutdown and the hand lets go: idle, at the tool
    sp, st = _record(brake_at=40, released=True)
    assert max(_steps(sp)) > STEP_MAX
    assert any(s["mode"] == "idle" for s in sp.values())
    assert setpoint_violations(sp, st, EVERY, L, STEP_MAX) == []


def test_a_jump_the_arm_is_driven_along_is_still_caught() -> None:
    sp, st = _record(brake_at=40, engaged_after=True)
    bad = setpoint_violations(sp, st, EVERY, L, STEP_MAX)
    assert [(a, b) for a, b, _, _ in bad] == [(39 * EVERY, 40 * EVERY)], bad
    assert bad[0][2] > STEP_MAX
    # a stop away from the tool is caught too
    sp, st = _record(brake_at=40)
    st[40 * EVERY]["truth"]["ee"][0] += 2e-3
    assert [why for *_, why in setpoint_violations(sp, st, EVERY, L, STEP_MAX)] == ["guiding stop not at the tool"]
