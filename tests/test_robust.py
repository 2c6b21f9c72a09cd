"""No valid-schema message can crash or poison a core; a core given nonsense fails safe.

A hypothesis fuzz builds every message type with extreme-but-valid numbers (anywhere inside
the contracts' physical bounds, the bounds themselves included), sends each through
``contracts.decode`` and then through the cores the way the services do, and checks that
nothing raises and every output is finite and fits the message it is published in. Direct
calls with nonsense (NaN, negative damping, bad time steps) must stop, hold or zero the force.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from contracts import (
    MESSAGES,
    DampingCommand,
    Event,
    ForceSample,
    HandCommand,
    JointSetpoint,
    MotorCommand,
    PlantState,
    decode,
)
from contracts.fields import (
    ANGLE_MAX,
    COUNT_MAX,
    DAMPING_MAX,
    FORCE_MAX,
    JOINT_SPEED_MAX,
    POSITION_MAX,
    SPEED_MAX,
    TIME_MAX,
    TORQUE_MAX,
    VALUE_MAX,
)
from leadthrough.gains import Gains, load_gains, make_cores, safety_limits
from services.common.robot import fk2, load_robot
from services.impedance.core import Impedance, ImpedanceInput
from services.operator.core import DEFAULT_SCENARIO, Operator, load_scenario
from services.position.core import PositionInput
from services.replay.core import tracking_trajectory

NAN = float("nan")
DT = 0.001


def _num(limit: float, lo: float | None = None) -> st.SearchStrategy[float]:
    """Floats in [lo, limit] (lo defaults to -limit), with the edges and tiny values likely."""
    lo = -limit if lo is None else lo
    edges = [x for x in (lo, limit, 0.0, -0.0, 5e-324, -5e-324, 1e-300) if lo <= x <= limit]
    return st.one_of(st.sampled_from(edges), st.floats(lo, limit, allow_nan=False, allow_infinity=False))


def _vec(limit: float, n: int = 2, lo: float | None = None) -> st.SearchStrategy[list[float]]:
    return st.lists(_num(limit, lo), min_size=n, max_size=n)


_time = _num(TIME_MAX, 0.0)
_seq = st.integers(0, COUNT_MAX)
_header = {"seq": _seq, "time": _time}

_applied = st.fixed_dictionaries(
    {
        "seq": st.integers(-1, COUNT_MAX),
        "torque": _vec(TORQUE_MAX),
        "enable": st.booleans(),
        "brake": st.booleans(),
        "setpoint_age": st.none() | _time,
        "holding": st.booleans(),
    }
)
STRATEGIES: dict[str, st.SearchStrategy[dict[str, Any]]] = {
    "PlantState": st.fixed_dictionaries(
        {
            **_header,
            "q": _vec(ANGLE_MAX),
            "qd": _vec(JOINT_SPEED_MAX),
            "force_raw": _vec(FORCE_MAX),
            "source": st.sampled_from(["fmu", "board"]),
            "status": st.fixed_dictionaries(
                {
                    "enabled": st.booleans(),
                    "brake": st.booleans(),
                    "enabling": st.booleans(),
                    "deadline_misses": _seq,
                }
            ),
            "applied": _applied,
            "truth": st.none()
            | st.fixed_dictionaries(
                {"ee": _vec(POSITION_MAX), "contact_force": _vec(2 * FORCE_MAX), "qd": _vec(JOINT_SPEED_MAX)}
            ),
        }
    ),
    "ForceSample": st.fixed_dictionaries(
        {
            **_header,
            "force": _vec(2 * FORCE_MAX),
            "valid": st.booleans(),
            "taring": st.booleans(),
            "q": _vec(ANGLE_MAX),
            "enabling": st.booleans(),
            "engaged": st.booleans(),
        }
    ),
    "DampingCommand": st.fixed_dictionaries(
        {
            **_header,
            "kappa": _num(1.0, 0.0),
            "b_c": _num(DAMPING_MAX, 0.0),
            "b_j": _vec(DAMPING_MAX, lo=0.0),
            "singular_zone": st.booleans(),
            "joint_zones": st.lists(st.booleans(), min_size=2, max_size=2),
        }
    ),
    "JointSetpoint": st.fixed_dictionaries(
        {
            **_header,
            "q_des": _vec(ANGLE_MAX),
            "qd_des": _vec(JOINT_SPEED_MAX),
            "mode": st.sampled_from(["guiding", "replay", "hold", "idle"]),
            "source_time": _time,
        }
    ),
    "MotorCommand": st.fixed_dictionaries(
        {
            **_header,
            "torque": _vec(TORQUE_MAX),
            "enable": st.booleans(),
            "brake": st.booleans(),
            "setpoint_age": st.none() | _time,
            "holding": st.booleans(),
        }
    ),
    "HandCommand": st.fixed_dictionaries(
        {**_header, "anchor": _vec(POSITION_MAX), "anchor_velocity": _vec(SPEED_MAX), "engaged": st.booleans()}
    ),
    "Event": st.fixed_dictionaries(
        {
            **_header,
            "kind": st.sampled_from(["fault", "watchdog", "invalid_input", "zone_entered"]),
            "service": st.sampled_from(["plant", "sensor"]),
            "value": st.none() | _num(VALUE_MAX),
            "detail": st.text(max_size=1000),
        }
    ),
    "LoopStats": st.fixed_dictionaries(
        {
            **_header,
            "service": st.sampled_from(["plant", "position"]),
            "window_s": _time,
            "rate_hz": _num(1e6, 0.0),
            "cycles": _seq,
            "inputs": st.dictionaries(
                st.sampled_from(["plant/state/*", "setpoint"]),
                st.fixed_dictionaries(
                    {
                        "received": _seq,
                        "age_ms": st.tuples(_num(VALUE_MAX), _num(VALUE_MAX), _num(VALUE_MAX)),
                        "stale": _seq,
                    }
                ),
                max_size=2,
            ),
            "published": st.dictionaries(st.sampled_from(["setpoint", "sensor/force"]), _seq, max_size=2),
            "inbox_depth": _seq,
            "dropped": _seq,
            "cpu_percent": _num(1e4, 0.0),
            "extra": st.dictionaries(st.sampled_from(["chain_lag_ms", "x"]), _num(VALUE_MAX), max_size=2),
        }
    ),
}
STRATEGIES["PlantTrace"] = st.fixed_dictionaries(
    {**_header, "states": st.lists(STRATEGIES["PlantState"], min_size=1, max_size=3)}
)
# the teach pendant's controls (issue 15)
STRATEGIES["StopRequest"] = st.fixed_dictionaries({**_header, "reason": st.text(max_size=200)})
STRATEGIES["HandTarget"] = st.fixed_dictionaries({**_header, "target": _vec(POSITION_MAX), "engaged": st.booleans()})
STRATEGIES["TeachCommand"] = st.fixed_dictionaries(
    {**_header, "action": st.sampled_from(["start", "stop"]), "name": st.from_regex(r"\A[A-Za-z0-9_\-]{1,64}\Z")}
)
STRATEGIES["SupervisorMode"] = st.fixed_dictionaries({**_header, "supervised": st.booleans()})


def test_every_message_type_is_fuzzed() -> None:
    assert set(STRATEGIES) == set(MESSAGES)


@pytest.mark.parametrize("name", sorted(MESSAGES))
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_extreme_valid_messages_decode(name: str, data: st.DataObject) -> None:
    """Anything inside the bounds validates and survives the wire unchanged."""
    model = MESSAGES[name]
    msg = model.model_validate(data.draw(STRATEGIES[name]))
    assert decode(model, msg.model_dump_json(), dof=2 if model.joint_fields else None) == msg


@pytest.mark.parametrize(
    ("name", "field", "value", "text"),
    [
        ("PlantState", "q", [ANGLE_MAX * 1.01, 0.0], "less than or equal to 25"),
        ("PlantState", "time", -1.0, "greater than or equal to 0"),
        ("PlantState", "force_raw", [FORCE_MAX * 2, 0.0], "less than or equal to 10000"),
        ("DampingCommand", "b_j", [1e300, 0.0], "less than or equal to 1000000"),
        ("DampingCommand", "b_c", -1.0, "greater than or equal to 0"),
        ("MotorCommand", "seq", 10**18, "less than or equal to 9007199254740992"),
        ("HandCommand", "anchor", [1e6, 0.0], "less than or equal to 100"),
        ("HandTarget", "target", [1e6, 0.0], "less than or equal to 100"),
        ("TeachCommand", "name", "../../etc/passwd", "should match pattern"),
    ],
)
def test_out_of_bounds_rejected_with_the_bound(name: str, field: str, value: object, text: str) -> None:
    model = MESSAGES[name]
    base = model.model_validate(_minimal(name)).model_dump(mode="json")
    base[field] = value
    with pytest.raises(Exception, match=text) as e:
        model.model_validate(base)
    assert field in str(e.value)


def _minimal(name: str) -> dict[str, Any]:
    """A small valid message of each type."""
    h = {"seq": 1, "time": 0.5}
    return {
        "PlantState": {**h, "q": [0.1, 0.2], "qd": [0.0, 0.0], "force_raw": [0.0, 0.0], "source": "fmu"},
        "ForceSample": {**h, "force": [0.0, 0.0], "valid": True, "q": [0.1, 0.2]},
        "DampingCommand": {
            **h,
            "kappa": 0.5,
            "b_c": 0.0,
            "b_j": [0.0, 0.0],
            "singular_zone": False,
            "joint_zones": [False, False],
        },
        "JointSetpoint": {**h, "q_des": [0.0, 1.0], "qd_des": [0.0, 0.0], "source_time": 0.5},
        "MotorCommand": {**h, "torque": [0.0, 0.0], "enable": True},
        "HandCommand": {**h, "anchor": [0.3, 0.2], "anchor_velocity": [0.0, 0.0], "engaged": True},
        "Event": {**h, "kind": "fault", "service": "plant"},
        "HandTarget": {**h, "target": [0.3, 0.2], "engaged": True},
        "TeachCommand": {**h, "action": "start", "name": "path1"},
    }[name]


# ---------------------------------------------------------------------- through the cores
GAINS: Gains = load_gains()
ROBOT = load_robot()


def _messages() -> st.SearchStrategy[tuple[PlantState, ForceSample, DampingCommand, JointSetpoint]]:
    return st.tuples(
        STRATEGIES["PlantState"].map(lambda d: decode(PlantState, PlantState.model_validate(d).model_dump_json(), 2)),
        STRATEGIES["ForceSample"].map(ForceSample.model_validate),
        STRATEGIES["DampingCommand"].map(DampingCommand.model_validate),
        STRATEGIES["JointSetpoint"].map(JointSetpoint.model_validate),
    )


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(steps=st.lists(_messages(), min_size=1, max_size=4), baseline=st.booleans())
def test_extreme_valid_messages_through_every_core(
    steps: list[tuple[PlantState, ForceSample, DampingCommand, JointSetpoint]], baseline: bool
) -> None:
    """What the services do with each message, on cores that live through several of them,
    then one ordinary cycle: no exception, and every output fits the message it goes out in."""
    cores = make_cores(ROBOT, GAINS)
    imp = (
        Impedance.for_arm(GAINS.impedance.baseline(), cores.arm, safety_limits(load_robot(), GAINS))
        if baseline
        else cores.impedance
    )
    op = Operator(load_scenario(DEFAULT_SCENARIO), (cores.arm.lengths[0], cores.arm.lengths[1]))
    traj = tracking_trajectory()
    l1, l2 = cores.arm.lengths[0], cores.arm.lengths[1]
    ordinary = (
        PlantState(seq=9, time=1.0, q=[0.1, 1.2], qd=[0.0, 0.0], force_raw=(1.0, 2.0), source="fmu"),
        ForceSample(seq=9, time=1.0, force=(5.0, 0.0), valid=True, q=[0.1, 1.2]),
        DampingCommand(
            seq=9, time=1.0, kappa=0.5, b_c=0.0, b_j=[0.0, 0.0], singular_zone=False, joint_zones=[False, False]
        ),
        JointSetpoint(seq=9, time=1.0, source_time=1.0, q_des=[0.1, 1.2], qd_des=[0.0, 0.0]),
    )
    for ps, fs, dc, sp in [*steps, ordinary]:
        q = (ps.q[0], ps.q[1])
        f = cores.sensor.step(ps.force_raw, q, DT, held=ps.status.enabling)
        ForceSample(seq=ps.seq, time=ps.time, force=f.force, valid=f.valid, taring=f.taring, q=list(q))
        s = cores.supervisor.step(q)
        DampingCommand(
            seq=ps.seq,
            time=ps.time,
            kappa=s.kappa,
            b_c=s.b_c,
            b_j=list(s.b_j),
            singular_zone=s.singular_zone,
            joint_zones=list(s.joint_zones),
        )
        o = imp.step(
            ImpedanceInput(
                t=fs.time,
                q=(fs.q[0], fs.q[1]),
                force=fs.force,
                force_valid=fs.valid,
                force_time=fs.time,
                b_c=dc.b_c,
                b_j=(dc.b_j[0], dc.b_j[1]),
                damping_time=dc.time,
                engaged=fs.engaged,
                enabling=fs.enabling and not fs.taring,
            ),
            DT,
        )
        JointSetpoint(seq=fs.seq, time=fs.time, source_time=fs.time, q_des=list(o.q_des), qd_des=list(o.qd_des))
        assert all(math.isfinite(v) for v in (*o.x_des, *o.v_des, *o.damping))
        p = cores.position.step(
            PositionInput(t=ps.time, q=q, q_des=tuple(sp.q_des), qd_des=tuple(sp.qd_des), setpoint_time=sp.time), DT
        )
        MotorCommand(seq=ps.seq, time=ps.time, torque=list(p.torque), enable=p.enable)
        tool = ps.truth.ee if ps.truth is not None else fk2(q[0], q[1], l1, l2)
        felt = ps.truth.contact_force if ps.truth is not None else (0.0, 0.0)
        h = op.step(ps.time, tool, felt)
        HandCommand(seq=ps.seq, time=ps.time, anchor=h.anchor, anchor_velocity=h.velocity, engaged=h.engaged)
        rq, rqd, _ = traj.sample(ps.time)
        JointSetpoint(seq=ps.seq, time=ps.time, source_time=ps.time, q_des=list(rq), qd_des=list(rqd))
    Event(seq=1, time=0.0, kind="fault", service="plant", value=s.kappa)


# ---------------------------------------------------------------------- nonsense, called directly
def _inp(**kw: Any) -> ImpedanceInput:
    base: dict[str, Any] = {
        "t": 0.0,
        "q": (0.1, 1.2),
        "force": (20.0, 0.0),
        "force_valid": True,
        "force_time": 0.0,
        "b_c": 0.0,
        "b_j": (0.0, 0.0),
        "damping_time": 0.0,
    }
    base.update(kw)
    return ImpedanceInput(**base)


def _guide(imp: Impedance, n: int = 50) -> None:
    for k in range(n):
        imp.step(_inp(t=k * DT, force_time=k * DT, damping_time=k * DT), DT)


@pytest.mark.parametrize(
    ("inp", "dt"),
    [
        ({"q": (NAN, 1.2)}, DT),
        ({"q": (1e308, 1e308)}, DT),
        ({"t": NAN}, DT),
        ({"force_time": NAN}, DT),
        ({}, NAN),
        ({}, -DT),
        ({}, 0.0),
        ({}, 1e-300),
        ({}, math.inf),
    ],
    ids=["q-nan", "q-1e308", "t-nan", "force-time-nan", "dt-nan", "dt-negative", "dt-zero", "dt-tiny", "dt-inf"],
)
def test_impedance_nonsense_holds_the_setpoint(inp: dict[str, Any], dt: float) -> None:
    imp = make_cores(ROBOT, GAINS).impedance
    _guide(imp)
    held = imp.q
    o = imp.step(_inp(**{"t": 0.05, "force_time": 0.05, "damping_time": 0.05, **inp}), dt)
    assert o.fault and o.stopping and o.q_des == held and o.qd_des == (0.0, 0.0) and o.v_des == (0.0, 0.0)
    # sense again: starts from the measured pose, no jump
    o = imp.step(_inp(t=0.06, force_time=0.06, damping_time=0.06), DT)
    assert not o.fault and math.dist(o.q_des, (0.1, 1.2)) < 1e-3


@pytest.mark.parametrize(
    ("b_c", "b_j"),
    [(NAN, (0.0, 0.0)), (-5.0, (0.0, 0.0)), (0.0, (NAN, 0.0)), (0.0, (-1.0, 0.0)), (math.inf, (0.0, 0.0))],
    ids=["b_c-nan", "b_c-negative", "b_j-nan", "b_j-negative", "b_c-inf"],
)
def test_impedance_nonsense_damping_is_the_fallback(b_c: float, b_j: tuple[float, float]) -> None:
    """A damping command that is not one counts as stale: the fallback (largest) damping, stopping."""
    imp = make_cores(ROBOT, GAINS).impedance
    o = imp.step(_inp(b_c=b_c, b_j=b_j), DT)
    assert o.damping_stale and o.stopping
    assert all(math.isfinite(v) for v in (*o.q_des, *o.qd_des, *o.damping))
    assert o.damping[0] >= GAINS.impedance.fallback_damping.b_c + GAINS.impedance.stop_damping


def test_impedance_huge_joint_damping_is_bounded() -> None:
    """b_j 1e300 (overflowed the mapped joint damping): capped, finite, the arm barely moves."""
    imp = make_cores(ROBOT, GAINS).impedance
    for k in range(100):
        t = k * DT
        o = imp.step(_inp(t=t, force_time=t, damping_time=t, b_j=(1e300, 1e300), b_c=1e300), DT)
        assert all(math.isfinite(v) for v in (*o.q_des, *o.qd_des, *o.damping)) and not o.fault
    assert math.hypot(*o.v_des) < 1e-3


@pytest.mark.parametrize("dt", [NAN, -DT, 0.0, math.inf])
def test_sensor_nonsense_dt_gives_an_invalid_zero_sample(dt: float) -> None:
    p = make_cores(ROBOT, GAINS).sensor
    p.set_bias((0.0, 0.0))
    p.step((5.0, 0.0), (0.0, 0.0), DT)
    o = p.step((5.0, 0.0), (0.0, 0.0), dt)
    assert not o.valid and o.force == (0.0, 0.0)
    assert p.step((5.0, 0.0), (0.0, 0.0), DT).valid  # the filter was not poisoned
    assert math.isfinite(p.step((5.0, 0.0), (1e308, 1e308), DT).force[0])


def test_supervisor_nonsense_gives_the_largest_damping() -> None:
    sup = make_cores(ROBOT, GAINS).supervisor
    for q in ((NAN, 0.0), (1e308, 1e308), (0.0,)):
        o = sup.step(q)
        assert o.b_c == sup.b_c_max and o.b_j == sup.b_j_max and o.singular_zone and all(o.joint_zones)


@pytest.mark.parametrize("dt", [NAN, -DT, 0.0, math.inf])
def test_position_nonsense_dt_turns_the_torque_off(dt: float) -> None:
    ctrl = make_cores(ROBOT, GAINS).position
    o = ctrl.step(PositionInput(t=0.0, q=(0.0, 1.0), q_des=(0.1, 1.0), qd_des=(0.0, 0.0), setpoint_time=0.0), dt)
    assert o.fault and not o.enable and o.torque == (0.0, 0.0)


@pytest.mark.parametrize("sp_time", [NAN, -1.0])
def test_position_nonsense_setpoint_time_holds(sp_time: float) -> None:
    ctrl = make_cores(ROBOT, GAINS).position
    o = ctrl.step(PositionInput(t=1.0, q=(0.0, 1.0), q_des=(1.0, 1.0), qd_des=(0.0, 0.0), setpoint_time=sp_time), DT)
    assert o.holding and abs(o.torque[0]) < 1e-9


def test_position_setpoint_beyond_the_bounds_holds() -> None:
    ctrl = make_cores(ROBOT, GAINS).position
    o = ctrl.step(PositionInput(t=1.0, q=(0.0, 1.0), q_des=(1e300, 1.0), qd_des=(0.0, 0.0), setpoint_time=1.0), DT)
    assert o.holding and abs(o.torque[0]) < 1e-9


def test_operator_nonsense_keeps_the_hand_still() -> None:
    op = Operator(load_scenario(DEFAULT_SCENARIO))
    for k in range(2000):
        last = op.step(k * DT, (0.3, 0.3))
    for t, tool, felt in ((NAN, (0.3, 0.3), (0.0, 0.0)), (2.0, (NAN, 0.0), (0.0, 0.0)), (2.0, (0.3, 0.3), (1e308, 0))):
        o = op.step(t, tool, felt)
        assert o.anchor == last.anchor and o.velocity == (0.0, 0.0)


def test_replay_nonsense_time_holds_the_first_sample() -> None:
    traj = tracking_trajectory()
    q, qd, moving = traj.sample(NAN)
    assert q == (float(traj.q[0][0]), float(traj.q[0][1])) and qd == (0.0, 0.0) and not moving
