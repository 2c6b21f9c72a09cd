"""ScaraPlant FMU: FMI conformance, physics against independent results, sensors, determinism."""

from __future__ import annotations

import csv
import math
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from plant_fmu import plant as plant_mod
from plant_fmu.build import SOURCE_DIR, build_fmu
from plant_fmu.plant import PlantInputs, PlantOutputs, ScaraFMU, robot_parameters
from services.common.robot import PlanarArm, RobotConfig, load_robot

DT = 1e-3


@pytest.fixture(scope="session")
def fmu_path() -> Path:
    return build_fmu()


@pytest.fixture(scope="session")
def robot() -> RobotConfig:
    return load_robot()


Changes = list[dict[str, Any]]


def with_changes(
    robot: RobotConfig, *, links: Changes | None = None, joints: Changes | None = None, **top: Any
) -> RobotConfig:
    """A copy of ``robot`` with per-link / per-joint (friction/motor nested) / top-level changes, unvalidated."""
    new_links = [link.model_copy(update=(links[i] if links else {})) for i, link in enumerate(robot.links)]
    new_joints = []
    for i, joint in enumerate(robot.joints):
        ch = dict(joints[i]) if joints else {}
        fr = joint.friction.model_copy(update=ch.pop("friction", {}))
        mo = joint.motor.model_copy(update=ch.pop("motor", {}))
        new_joints.append(joint.model_copy(update={"friction": fr, "motor": mo, **ch}))
    return robot.model_copy(update={"links": new_links, "joints": new_joints, **top})


def frictionless(robot: RobotConfig) -> RobotConfig:
    zero = {"friction": {"viscous": 0.0, "coulomb": 0.0}}
    return with_changes(robot, joints=[zero, zero])


def quiet_sensor(robot: RobotConfig, bias: tuple[float, float] = (0.0, 0.0)) -> RobotConfig:
    return with_changes(robot, force_sensor=robot.force_sensor.model_copy(update={"noise_std": 0.0, "bias": bias}))


def run(p: ScaraFMU, inp: PlantInputs, n: int, dt: float = DT) -> list[PlantOutputs]:
    return [p.step(dt, inp) for _ in range(n)]


def rot(phi: float) -> np.ndarray:
    """Rotation by phi [rad]."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


# ---------------------------------------------------------------------- FMI conformance


def test_fmpy_validate_reports_no_problems(fmu_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(fmu_path)], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "No problems found" in res.stdout


def test_fmpy_simulate_runs_from_the_command_line(fmu_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.csv"
    cmd = [
        sys.executable,
        "-m",
        "fmpy",
        "simulate",
        str(fmu_path),
        "--stop-time",
        "0.1",
        "--start-values",
        "torque_1",
        "5",
        "enable",
        "true",
        "--output-file",
        str(out),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    rows = list(csv.DictReader(out.open()))
    assert float(rows[-1]["time"]) == pytest.approx(0.1)
    assert float(rows[-1]["torque_applied_1"]) == 5.0
    assert float(rows[-1]["qd1"]) > 0.0  # the arm moved


def test_every_fmi3_function_is_exported(fmu_path: Path, robot: RobotConfig) -> None:
    header = (SOURCE_DIR / "sources" / "fmi3Functions.h").read_text()
    names = set(re.findall(r"^#define (fmi3\w+) ", header, re.M)) - {"fmi3Version"}
    names = {n for n in names if not n.endswith("TYPE")}
    assert len(names) > 70
    with ScaraFMU(robot, fmu_path=fmu_path) as p:
        missing = [n for n in sorted(names) if not hasattr(p._fmu.dll, n)]
    assert missing == []


def test_model_description_matches_config_h_and_wrapper(fmu_path: Path, robot: RobotConfig) -> None:
    from fmpy import read_model_description

    md = read_model_description(str(fmu_path))
    by_vr = {v.valueReference: v for v in md.modelVariables}
    # Float64 value references in config.h are the enum order
    enum = re.search(r"typedef enum \{(.*?)N_FLOAT64", (SOURCE_DIR / "sources" / "config.h").read_text(), re.S)
    assert enum is not None
    c_names = re.findall(r"\bvr_(\w+)", re.sub(r"/\*.*?\*/", "", enum.group(1), flags=re.S))
    assert [(i, n) for i, n in enumerate(c_names)] == [(i, by_vr[i].name) for i in range(len(c_names))]
    assert all(by_vr[vr].type == "Float64" for vr in range(len(c_names)))
    names = [by_vr[vr].name for vr in plant_mod.VR_OUTPUTS_F64]
    assert names[0] == "time" and names[-1] == "torque_applied_2"
    assert [by_vr[vr].name for vr in plant_mod.VR_INPUTS_F64] == [
        "torque_1",
        "torque_2",
        "hand_anchor_x",
        "hand_anchor_y",
        "hand_velocity_x",
        "hand_velocity_y",
    ]
    assert [by_vr[vr].name for vr in plant_mod.VR_INPUTS_BOOL] == ["enable", "brake", "hand_engaged"]
    assert [by_vr[vr].name for vr in plant_mod.VR_OUTPUTS_BOOL] == ["end_stop_1", "end_stop_2", "brake_engaged"]
    # the modelDescription defaults are the YAML's, and every YAML value has a parameter
    starts = {v.name: v.start for v in md.modelVariables if v.causality == "parameter"}
    for name, value in robot_parameters(robot).items():
        assert float(starts[name]) == pytest.approx(value, rel=1e-15), name


def test_c_defaults_equal_model_description_starts(fmu_path: Path) -> None:
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(str(fmu_path))
    unzipdir = extract(str(fmu_path))
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier="ScaraPlant")
    fmu.instantiate()
    try:
        for v in md.modelVariables:
            if v.start is None or v.type not in ("Float64", "Int32", "UInt64", "Boolean"):
                continue
            got = getattr(fmu, f"get{v.type}")([v.valueReference])[0]
            expected = {"Float64": float, "Int32": int, "UInt64": int}.get(v.type, lambda s: s == "true")(v.start)
            assert got == pytest.approx(expected, rel=1e-15), v.name
    finally:
        fmu.freeInstance()


# ---------------------------------------------------------------------- physics


def test_energy_and_momentum_conserved_in_free_motion(fmu_path: Path, robot: RobotConfig) -> None:
    """Friction off, hand off, motion inside the range: E = 1/2 qd' M(q) qd (Python model) stays constant."""
    r = frictionless(robot)
    arm = PlanarArm(r)
    with ScaraFMU(r, q0=(0.2, -0.8), fmu_path=fmu_path) as p:
        # joint-2 motor kick: an internal torque, so the total angular momentum stays zero
        run(p, PlantInputs(torque=(0.0, 0.2), enable=True), 100)
        outs = run(p, PlantInputs(), 10_000)
    energy, momentum = [], []
    for o in outs:
        q, qd = np.array(o.q_true), np.array(o.qd)
        mq = arm.mass_matrix(q) @ qd
        energy.append(0.5 * qd @ mq)
        momentum.append(mq[0])  # d/dt (dL/dqd1) = 0 without joint-1 torque
    e0 = energy[0]
    assert e0 > 1e-3  # a real motion: q2 sweeps about a radian
    assert abs(outs[-1].q_true[1] - outs[0].q_true[1]) > 0.5
    assert max(abs(e - e0) for e in energy) / e0 < 1e-3
    assert max(abs(m) for m in momentum) < 1e-9
    assert not any(o.end_stop[0] or o.end_stop[1] for o in outs)


def test_single_joint_first_order_velocity_response(fmu_path: Path, robot: RobotConfig) -> None:
    """Link 2 as a point mass on the elbow (com 0, inertia 0): M is diagonal and constant, so joint 1
    obeys J w' = tau - b w: w(t) = tau/b (1 - exp(-t b/J)), q(t) = q0 + tau/b (t - J/b (1 - exp(-t b/J)))."""
    r = with_changes(
        robot,
        links=[{}, {"com": 0.0, "inertia": 0.0}],
        joints=[{"friction": {"coulomb": 0.0}}, {"friction": {"coulomb": 0.0}}],
    )
    arm = PlanarArm(r)
    m = arm.mass_matrix(np.zeros(2))
    assert m[0, 1] == 0.0
    J, b, tau, q0 = m[0, 0], r.joints[0].friction.viscous, 2.0, -1.5
    with ScaraFMU(r, q0=(q0, 0.3), fmu_path=fmu_path) as p:
        outs = run(p, PlantInputs(torque=(tau, 0.0), enable=True), 1500)
    for o in outs[::50]:
        t = o.t
        w = tau / b * (1 - math.exp(-t * b / J))
        q = q0 + tau / b * (t - J / b * (1 - math.exp(-t * b / J)))
        assert o.qd[0] == pytest.approx(w, rel=1e-9, abs=1e-12)
        assert o.q_true[0] == pytest.approx(q, rel=1e-9, abs=1e-12)
        assert o.q_true[1] == 0.3 and o.qd[1] == 0.0


def test_coulomb_friction_steady_velocity(fmu_path: Path, robot: RobotConfig) -> None:
    """Same decoupled joint with smoothed Coulomb friction: steady w solves tau = b w + c tanh(w / v_s)."""
    r = with_changes(robot, links=[{}, {"com": 0.0, "inertia": 0.0}], joints=[{"friction": {"viscous": 5.0}}, {}])
    b, c, vs, tau = 5.0, r.joints[0].friction.coulomb, r.friction_smoothing_velocity, 3.0
    lo, hi = 0.0, tau / b
    for _ in range(100):  # bisection on the monotone friction curve
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if b * mid + c * math.tanh(mid / vs) < tau else (lo, mid)
    with ScaraFMU(r, q0=(-1.0, 0.0), fmu_path=fmu_path) as p:
        o = run(p, PlantInputs(torque=(tau, 0.0), enable=True), 4000)[-1]  # 22 time constants
    assert o.qd[0] == pytest.approx(lo, rel=1e-8)


def test_motor_saturation_and_enable(fmu_path: Path, robot: RobotConfig) -> None:
    with ScaraFMU(robot, fmu_path=fmu_path) as p:
        o = p.step(DT, PlantInputs(torque=(500.0, -500.0), enable=True))
        assert o.torque_applied == (robot.joints[0].motor.torque_max, -robot.joints[1].motor.torque_max)
        o = p.step(DT, PlantInputs(torque=(500.0, -500.0), enable=False))
        assert o.torque_applied == (0.0, 0.0)


def hand_push(robot: RobotConfig, q: np.ndarray, offset: tuple[float, float]) -> tuple[np.ndarray, PlantInputs]:
    """Hand anchor ``offset`` [m] from the tool point at ``q``: the static hand force and the inputs."""
    arm = PlanarArm(robot)
    anchor = arm.fk(q) + np.array(offset)
    force = robot.hand.stiffness * np.array(offset)
    return force, PlantInputs(hand_anchor=(float(anchor[0]), float(anchor[1])), hand_engaged=True)


def test_static_balance_motor_torque_equals_jt_f(fmu_path: Path, robot: RobotConfig) -> None:
    """The hand pushes on the arm; motor torques -J^T F (Python Jacobian) hold it exactly still."""
    r = quiet_sensor(robot)
    q0 = np.array([0.3, 1.2])
    force, inp = hand_push(r, q0, (0.02, -0.015))
    tau = -PlanarArm(r).jacobian(q0).T @ force
    held = PlantInputs(
        torque=(float(tau[0]), float(tau[1])), enable=True, hand_anchor=inp.hand_anchor, hand_engaged=True
    )
    with ScaraFMU(r, q0=(0.3, 1.2), fmu_path=fmu_path) as p:
        outs = run(p, held, 500)
        assert np.allclose(outs[-1].q_true, q0, atol=1e-9, rtol=0)
        assert np.allclose(outs[-1].qd, 0.0, atol=1e-8)
        assert np.allclose(outs[-1].contact_force, force, rtol=1e-9)
        # without the motors the same push moves the arm
        moved = run(p, PlantInputs(hand_anchor=inp.hand_anchor, hand_engaged=True), 100)[-1]
        assert np.linalg.norm(np.array(moved.q_true) - q0) > 1e-3


def test_static_balance_brake_holds_with_spring_deflection(fmu_path: Path, robot: RobotConfig) -> None:
    """Held by the brake (spring K_b toward the engage angle), the arm deflects by
    (K_b I + K_h J'J)^-1 J' F0: the brake carries the joint torque J^T F."""
    r = quiet_sensor(robot)
    q0 = np.array([-0.4, 0.9])
    force0, inp = hand_push(r, q0, (-0.01, 0.02))
    brake = PlantInputs(brake=True, hand_anchor=inp.hand_anchor, hand_engaged=True)
    with ScaraFMU(r, q0=(-0.4, 0.9), fmu_path=fmu_path) as p:
        kb = p.get_real("brake_stiffness")
        o = run(p, brake, 1000)[-1]
    jac = PlanarArm(r).jacobian(q0)
    dq = np.linalg.solve(kb * np.eye(2) + r.hand.stiffness * jac.T @ jac, jac.T @ force0)
    assert o.brake_engaged
    assert np.allclose(np.array(o.q_true) - q0, dq, rtol=1e-2, atol=1e-8)
    assert np.allclose(kb * (np.array(o.q_true) - q0), jac.T @ np.array(o.contact_force), rtol=1e-2)


def test_brake_slips_beyond_its_holding_torque(fmu_path: Path, robot: RobotConfig) -> None:
    inp = PlantInputs(torque=(40.0, 0.0), enable=True, brake=True)
    with ScaraFMU(robot, fmu_path=fmu_path) as p:
        held = run(p, inp, 300)[-1]  # 40 N*m < 100 N*m holding torque
    with ScaraFMU(robot, fmu_path=fmu_path, overrides={"joint1_brake_torque": 20.0}) as p:
        slipped = run(p, inp, 300)[-1]
    assert abs(held.q_true[0]) < 1e-3 and abs(held.qd[0]) < 1e-3
    assert slipped.q_true[0] > 0.05


@pytest.mark.parametrize(("joint", "sign"), [(0, 1.0), (1, -1.0)])
def test_end_stop_holds_the_joint_at_maximum_torque(
    fmu_path: Path, robot: RobotConfig, joint: int, sign: float
) -> None:
    jc = robot.joints[joint]
    limit = math.radians(jc.range_deg[1] if sign > 0 else jc.range_deg[0])
    stop = limit + sign * math.radians(jc.end_stop_offset_deg)
    q0 = [0.0, 0.0]
    q0[joint] = limit - sign * 0.2
    torque = [0.0, 0.0]
    torque[joint] = sign * 1e3  # saturates at torque_max
    with ScaraFMU(robot, q0=(q0[0], q0[1]), fmu_path=fmu_path) as p:
        outs = run(p, PlantInputs(torque=(torque[0], torque[1]), enable=True), 3000)
    o = outs[-1]
    past_stop = sign * (o.q_true[joint] - stop)
    assert o.end_stop[joint] and not o.end_stop[1 - joint]
    assert 0.0 < sign * (o.q_true[joint] - limit) < math.radians(1.0)  # within 1 deg past the range
    assert past_stop == pytest.approx(jc.motor.torque_max / robot.end_stop.stiffness, rel=0.02)
    assert abs(o.qd[joint]) < 1e-4
    assert not any(x.end_stop[joint] for x in outs[:20])


def test_encoder_quantisation(fmu_path: Path, robot: RobotConfig) -> None:
    r = with_changes(robot, joints=[{"motor": {"encoder_counts_per_rev": 1000}}, {}])
    quanta = [2 * math.pi / (j.motor.encoder_counts_per_rev * j.motor.gear_ratio) for j in r.joints]
    with ScaraFMU(r, q0=(0.1, -0.2), fmu_path=fmu_path) as p:
        outs = run(p, PlantInputs(torque=(8.0, -4.0), enable=True), 300)
    changes = 0
    for o in outs:
        for j in range(2):
            k = o.q[j] / quanta[j]
            assert abs(k - round(k)) < 1e-6
            assert 0.0 <= o.q_true[j] - o.q[j] < quanta[j]
        changes += o.q != outs[0].q
    assert changes > 100


def test_force_sensor_reads_hand_force_in_tool_frame(fmu_path: Path, robot: RobotConfig) -> None:
    bias = robot.force_sensor.bias
    r = quiet_sensor(robot, bias=bias)
    q0 = np.array([0.7, -1.1])
    force, inp = hand_push(r, q0, (0.03, 0.01))
    with ScaraFMU(r, q0=(0.7, -1.1), fmu_path=fmu_path) as p:
        o = p.step(1e-4, inp)
    phi = o.q_true[0] + o.q_true[1]
    expected = rot(phi).T @ np.array(o.contact_force) + np.array(bias)
    assert np.allclose(o.force_sensor, expected, rtol=1e-12, atol=1e-12)
    assert np.allclose(o.contact_force, force, rtol=1e-2)
    # x along link 2: a pull along the link reads on x only
    link_dir = rot(phi) @ np.array([1.0, 0.0])
    a = PlanarArm(r).fk(q0) + 0.01 * link_dir
    along = PlantInputs(hand_anchor=(float(a[0]), float(a[1])), hand_engaged=True)
    with ScaraFMU(r, q0=(0.7, -1.1), fmu_path=fmu_path) as p:
        o = p.step(1e-4, along)
    assert o.force_sensor[0] - bias[0] == pytest.approx(10.0, rel=1e-2)  # the arm starts to move
    assert o.force_sensor[1] - bias[1] == pytest.approx(0.0, abs=0.05)


def test_force_sensor_clips_at_its_range(fmu_path: Path, robot: RobotConfig) -> None:
    r = quiet_sensor(robot)
    _, inp = hand_push(r, np.zeros(2), (0.5, 0.0))  # 500 N
    with ScaraFMU(r, fmu_path=fmu_path) as p:
        o = p.step(1e-4, inp)
    assert o.force_sensor[0] == r.force_sensor.range


def test_hand_drags_the_arm_and_disengages(fmu_path: Path, robot: RobotConfig) -> None:
    """The hand anchor moves at 0.1 m/s; the tool point follows it, lagging by the spring (friction)."""
    with ScaraFMU(robot, q0=(0.0, 1.0), fmu_path=fmu_path) as p:
        ee0 = np.array(p.outputs().ee)
        anchor = ee0.copy()
        v = np.array([0.0, 0.1])
        for _ in range(1000):
            o = p.step(
                DT, PlantInputs(hand_anchor=(anchor[0], anchor[1]), hand_velocity=(v[0], v[1]), hand_engaged=True)
            )
            anchor = anchor + v * DT
        assert np.linalg.norm(np.array(o.ee) - anchor) < 0.03
        assert o.ee[1] - ee0[1] > 0.07
        assert p.step(DT, PlantInputs(hand_anchor=(9.0, 9.0))).contact_force == (0.0, 0.0)


# ---------------------------------------------------------------------- solver, determinism, state


def test_fixed_rk4_steps_are_counted(fmu_path: Path, robot: RobotConfig) -> None:
    with ScaraFMU(robot, fmu_path=fmu_path, solver_step=1e-4) as p:
        p.step(1e-3, PlantInputs())
        assert p.solver_steps == 10
        p.step(1.25e-3, PlantInputs())  # 12 steps + a 0.05 ms remainder
        assert p.solver_steps == 23
        for _ in range(10_000):
            p.step(1e-3, PlantInputs())
        assert p.solver_steps == 100_023
        assert p.time == pytest.approx(10.00225, abs=1e-9)


def _scenario(p: ScaraFMU) -> Iterator[PlantOutputs]:
    for k in range(600):
        yield p.step(
            DT,
            PlantInputs(
                torque=(3.0 * math.sin(k * 0.01), -1.0),
                enable=True,
                hand_anchor=(0.5, 0.2),
                hand_engaged=k > 200,
                brake=k > 500,
            ),
        )


def test_same_seed_identical_other_seed_changes_only_noise(fmu_path: Path, robot: RobotConfig) -> None:
    runs: dict[int, list[list[PlantOutputs]]] = {}
    for seed in (7, 7, 8):
        with ScaraFMU(robot, seed=seed, q0=(0.2, 0.4), fmu_path=fmu_path) as p:
            runs.setdefault(seed, []).append(list(_scenario(p)))
    a, b = runs[7]
    (c,) = runs[8]
    assert a == b
    fields = [f for f in PlantOutputs.__slots__ if f != "force_sensor"]
    for x, y in zip(a, c, strict=True):
        assert all(getattr(x, f) == getattr(y, f) for f in fields)
        assert x.force_sensor[0] != y.force_sensor[0] and x.force_sensor[1] != y.force_sensor[1]
    # the noise has the configured spread
    noise = np.array([o.force_sensor for o in a[:200]]) - np.array(robot.force_sensor.bias)
    assert np.std(noise) == pytest.approx(robot.force_sensor.noise_std, rel=0.15)


def test_state_save_restore_is_bit_identical(fmu_path: Path, robot: RobotConfig) -> None:
    with ScaraFMU(robot, seed=3, fmu_path=fmu_path) as p:
        for _ in _scenario(p):
            pass
        s = p.get_state()
        t0 = p.time
        first = [p.step(DT, PlantInputs(torque=(1.0, 2.0), enable=True, hand_engaged=True)) for _ in range(300)]
        p.set_state(s)
        assert p.time == t0
        again = [p.step(DT, PlantInputs(torque=(1.0, 2.0), enable=True, hand_engaged=True)) for _ in range(300)]
        assert first == again
        p.free_state(s)
        with pytest.raises(ValueError, match="not saved by this ScaraFMU"):
            p.set_state(s)
        with ScaraFMU(robot, fmu_path=fmu_path) as other:
            s2 = other.get_state()
            with pytest.raises(ValueError):
                p.set_state(s2)


# ---------------------------------------------------------------------- parameter checks


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"links": [{"mass": -1.0}, {}]}, "link1_mass"),
        ({"links": [{}, {"length": 0.0}]}, "link2_length"),
        ({"links": [{"inertia": float("nan")}, {}]}, "link1_inertia"),
        ({"joints": [{}, {"motor": {"encoder_counts_per_rev": -5}}]}, "joint2_encoder_counts"),
        ({"joints": [{"motor": {"gear_ratio": 0.0}}, {}]}, "joint1_gear_ratio"),
        ({"joints": [{"range_deg": (10.0, -10.0)}, {}]}, "joint1_q_min"),
        ({"joints": [{"friction": {"viscous": -0.1}}, {}]}, "joint1_viscous"),
    ],
)
def test_bad_robot_parameters_are_refused(
    fmu_path: Path, robot: RobotConfig, change: dict[str, Any], name: str
) -> None:
    with pytest.raises(ValueError, match=name):
        ScaraFMU(with_changes(robot, **change), fmu_path=fmu_path)


def test_bad_wrapper_arguments_are_refused(fmu_path: Path, robot: RobotConfig) -> None:
    with pytest.raises(ValueError, match="solver_step = 0 is refused: must be > 0"):
        ScaraFMU(robot, solver_step=0.0, fmu_path=fmu_path)
    with pytest.raises(ValueError, match="q2_start"):
        ScaraFMU(robot, q0=(0.0, 3.0), fmu_path=fmu_path)
    with pytest.raises(ValueError, match="seed"):
        ScaraFMU(robot, seed=-1, fmu_path=fmu_path)
    with pytest.raises(ValueError, match="no parameter 'q1'"):
        ScaraFMU(robot, overrides={"q1": 1.0}, fmu_path=fmu_path)
    with pytest.raises(ValueError, match="brake_stiffness"):
        ScaraFMU(robot, overrides={"brake_stiffness": -1.0}, fmu_path=fmu_path)


def test_c_model_refuses_bad_values_through_plain_fmpy(fmu_path: Path) -> None:
    """Independent of the wrapper: the FMU itself refuses bad values with a logged message."""
    from fmpy import simulate_fmu
    from fmpy.fmi1 import FMICallException

    messages: list[bytes] = []

    def logger(env: object, status: int, category: bytes, message: bytes) -> None:
        messages.append(message)

    with pytest.raises(FMICallException):
        simulate_fmu(str(fmu_path), stop_time=0.01, start_values={"link1_mass": -2.0}, logger=logger)
    assert any(b"link1_mass = -2 is refused" in m for m in messages)
    with pytest.raises(FMICallException):
        simulate_fmu(str(fmu_path), stop_time=0.01, start_values={"solver_step": 0.0}, logger=logger)
    assert any(b"solver_step" in m for m in messages)


def test_fixed_parameters_cannot_change_after_initialization(fmu_path: Path, robot: RobotConfig) -> None:
    from fmpy.fmi1 import FMICallException

    with ScaraFMU(robot, fmu_path=fmu_path) as p:
        with pytest.raises(FMICallException):
            p._fmu.setFloat64([1], [1.0])
        assert "fixed parameter" in p._last_message()
        assert p.get_real("link1_length") == robot.links[0].length


# ---------------------------------------------------------------------- build and clean-up


def test_close_removes_extracted_files(fmu_path: Path, robot: RobotConfig) -> None:
    p = ScaraFMU(robot, fmu_path=fmu_path)
    tmp = p._tmp
    assert (tmp / "modelDescription.xml").is_file()
    p.close()
    p.close()  # idempotent
    assert not tmp.exists()


def _drag(p: ScaraFMU, steps: int, seed_force: float, first: int = 0) -> list[tuple[float, ...]]:
    """Pull the hand along y for plant periods ``first .. first + steps - 1`` with a motor torque
    ``seed_force`` [N*m]; the outputs."""
    out: list[tuple[float, ...]] = []
    for k in range(first, first + steps):
        o = p.step(
            DT,
            PlantInputs(
                torque=(seed_force, -seed_force),
                enable=True,
                hand_anchor=(0.3, 0.35 + 1e-4 * k),
                hand_velocity=(0.0, 0.1),
                hand_engaged=True,
            ),
        )
        out.append((*o.q, *o.qd, *o.contact_force, *o.force_sensor))
    return out


def test_instances_of_a_shared_library_are_independent(fmu_path: Path, robot: RobotConfig) -> None:
    """Instances taken from one :class:`FmuLibrary`, interleaved and reused after a close, give
    exactly what instances with a library of their own give (sensor noise included); closing the
    library deletes its files, and a closed library refuses to give out more."""
    from plant_fmu.plant import FmuLibrary

    def own(seed: int, torque: float) -> list[tuple[float, ...]]:
        with ScaraFMU(robot, q0=(0.2, 1.2), seed=seed, fmu_path=fmu_path) as p:
            return _drag(p, 300, torque)

    lib = FmuLibrary(fmu_path)
    a = ScaraFMU(robot, q0=(0.2, 1.2), seed=1, library=lib)
    b = ScaraFMU(robot, q0=(0.2, 1.2), seed=2, library=lib)
    got_a, got_b = [], []
    for i in range(3):  # interleaved: two live instances of one loaded library
        got_a += _drag(a, 100, 0.5, 100 * i)
        got_b += _drag(b, 100, -0.3, 100 * i)
    a.close()
    assert len(lib._free) == 1 and lib.dir.is_dir()  # the library stays loaded for the next run
    c = ScaraFMU(robot, q0=(0.2, 1.2), seed=1, library=lib)  # a's loaded library, a fresh instance
    assert lib._free == []
    got_c = _drag(c, 300, 0.5)
    b.close()
    c.close()
    assert got_a == got_c == own(1, 0.5) and got_b == own(2, -0.3) and got_a != got_b
    lib.close()
    assert not lib.dir.exists()
    with pytest.raises(RuntimeError, match="closed"):
        ScaraFMU(robot, library=lib)


def test_build_only_when_sources_change(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil

    from plant_fmu import build

    src = tmp_path / "ScaraPlant"
    shutil.copytree(SOURCE_DIR, src)
    monkeypatch.setattr(build, "SOURCE_DIR", src)
    monkeypatch.setattr(build, "BUILD_DIR", tmp_path / "out")
    monkeypatch.setattr(build, "FMU_PATH", tmp_path / "out" / "ScaraPlant.fmu")
    fmu = build.build_fmu()
    first = fmu.stat().st_mtime_ns
    assert build.is_up_to_date(fmu)
    assert build.build_fmu() == fmu and fmu.stat().st_mtime_ns == first
    model_c = src / "sources" / "model.c"
    model_c.write_text(model_c.read_text() + "\n/* changed */\n")
    assert not build.is_up_to_date(fmu)
    build.build_fmu()
    assert fmu.stat().st_mtime_ns != first and build.is_up_to_date(fmu)


def test_pypi_cmake_is_used_when_none_is_on_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil

    from plant_fmu import build

    monkeypatch.setenv("PATH", str(tmp_path))
    assert shutil.which("cmake") is None
    with build._cmake_on_path():
        found = shutil.which("cmake")
        assert found is not None
        assert subprocess.run([found, "--version"], capture_output=True).returncode == 0
    assert shutil.which("cmake") is None
