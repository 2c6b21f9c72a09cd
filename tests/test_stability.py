"""The stability check: shipped gains pass, bad inputs fail in the right loop, reference margins."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import control as ct
import numpy as np
import pytest
import scipy.signal
import yaml

from leadthrough.cli import main
from leadthrough.stability import models
from leadthrough.stability.cli import check_files
from leadthrough.stability.margins import disk_margin, frequency_grid, loop_margins, response
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy

# NOTES reference case (python-control 0.10.2 section)
J, B, KP, KI, KD, WF, DT = 0.01, 0.1, 64.8, 626.0, 1.19, 1257.0, 1e-3
FIXTURE = Path(__file__).parent / "fixtures" / "shipped-issue14"


def _set(tree: Any, path: str, value: Any) -> None:
    node = tree
    *head, last = path.split(".")
    for key in head:
        node = node[int(key)] if isinstance(node, list) else node.setdefault(key, {})
    node[int(last) if isinstance(node, list) else last] = value


def _write_variant(
    tmp_path: Path,
    gains: dict[str, Any] | None = None,
    latency: dict[str, float] | None = None,
    requirements: dict[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Deploy and requirements files in tmp_path with the shipped robot; gains, latency and requirements overridden."""
    g = yaml.safe_load((DEPLOY_DIR / "gains.yaml").read_text())
    for path, value in (gains or {}).items():
        _set(g, path, value)
    r = yaml.safe_load((DEPLOY_DIR / "requirements.yaml").read_text())
    r["configurations"] = 3  # coarse: the failing loops are found on 3 elbow angles too
    for path, value in (requirements or {}).items():
        _set(r, path, value)
    d = yaml.safe_load((DEPLOY_DIR / "single-host.yaml").read_text())
    d["robot"] = str(DEPLOY_DIR / "robots" / "fum_scara.yaml")
    d["gains"] = "gains.yaml"
    d["latency"].update(latency or {})
    if latency and ("plant_position" in latency or "position_plant" in latency):
        d["servo"] = "process"  # the servo round trip's latency counts only with its own process
    (tmp_path / "gains.yaml").write_text(yaml.safe_dump(g))
    (tmp_path / "deploy.yaml").write_text(yaml.safe_dump(d))
    (tmp_path / "requirements.yaml").write_text(yaml.safe_dump(r))
    return tmp_path / "deploy.yaml", tmp_path / "requirements.yaml"


def _report(files: tuple[Path, Path]) -> Any:
    return check_files(files[0], requirements=files[1])


def _failing(files: tuple[Path, Path]) -> set[tuple[str, str]]:
    return {(r.loop, r.metric) for r in _report(files).rows if not r.passed}


def _cli(files: tuple[Path, Path], *extra: str) -> int:
    return main(["check-stability", "--deploy", str(files[0]), "--requirements", str(files[1]), *extra])


# ---------------------------------------------------------------------- shipped files


@pytest.mark.parametrize("name", ["single-host.yaml", "two-host.yaml"])
def test_shipped_gains_pass(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    # its run time is printed by the check itself (speed is reported, not asserted in tests)
    assert main(["check-stability", "--deploy", str(DEPLOY_DIR / name)]) == 0
    out = capsys.readouterr().out
    for loop in ("servo joint 1", "servo joint 2", "hand guiding"):
        assert loop in out
    assert "FAIL" not in out


@pytest.mark.parametrize("name", ["single-host.yaml", "two-host.yaml"])
def test_pre_issue_14_gains_fail_in_the_hand_loop(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    """The gains shipped before issue 14 (kept as a fixture) fail the hand loop, and only it
    and what follows from it: its transient after a hold (the hold and resume runs)."""
    assert main(["check-stability", "--deploy", str(FIXTURE / name), "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    failing = {(r["loop"], r["metric"]) for r in data["rows"] if not r["passed"]}
    assert ("hand guiding", "phase margin") in failing
    assert all(loop in ("hand guiding", "hold and resume") for loop, _ in failing), failing


def test_json_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["check-stability", "--json", "--plots", str(tmp_path / "plots")])
    data = json.loads(capsys.readouterr().out)
    assert code == 0 and data["passed"] is True
    assert data["inputs"]["requirements"].endswith("requirements.yaml")
    metrics = {(r["loop"], r["metric"]) for r in data["rows"]}
    assert ("hand guiding", "phase margin") in metrics and ("servo joint 2", "delay margin") in metrics
    pngs = sorted(p.name for p in (tmp_path / "plots").glob("*.png"))
    assert "servo-joint-1-bode.png" in pngs and "hand-guiding-nyquist.png" in pngs
    assert all((tmp_path / "plots" / p).stat().st_size > 5000 for p in pngs)


# ---------------------------------------------------------------------- bad inputs, right loop named


def test_derivative_gain_too_high_fails_servo_loop(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = _write_variant(tmp_path, {"position.joints.0.kd": 300.0})
    failing = _failing(files)
    assert ("servo joint 1", "gain margin") in failing and ("servo joint 1", "phase margin") in failing
    assert not any(loop == "servo joint 2" for loop, _ in failing)
    assert _cli(files) == 1
    assert "FAIL: servo joint 1 gain margin" in capsys.readouterr().out


def test_low_virtual_mass_against_stiff_hand_fails_hand_loop(tmp_path: Path) -> None:
    low = _failing(_write_variant(tmp_path, {"impedance.mass": [5.0, 5.0]}))
    assert ("hand guiding", "gain margin") in low or ("hand guiding", "closed-loop |pole| max") in low
    assert all(loop in ("hand guiding", "hold and resume") for loop, _ in low), low
    unstable = _failing(_write_variant(tmp_path, {"impedance.mass": [1.0, 1.0]}))
    assert ("hand guiding", "closed-loop |pole| max") in unstable


def test_operator_arm_mass_matters(tmp_path: Path) -> None:
    """A heavier operator arm on the handle costs the hand loop margin (it was not modelled before issue 14)."""
    light = _report(_write_variant(tmp_path, requirements={"operator.mass.high": 0.0}))
    heavy = _report(_write_variant(tmp_path, requirements={"operator.mass.high": 8.0}))

    def gm(report: Any) -> float:
        return float(next(r.value for r in report.rows if r.loop == "hand guiding" and r.metric == "gain margin"))

    assert gm(heavy) < gm(light) - 3.0


def test_latency_beyond_delay_margin_fails_servo_loop(tmp_path: Path) -> None:
    files = _write_variant(tmp_path, latency={"plant_position": 0.004})
    rows = {(r.loop, r.metric): r for r in _report(files).rows}
    dm = rows[("servo joint 1", "delay margin")]
    assert not dm.passed and dm.value < dm.required
    assert not rows[("servo joint 2", "delay margin")].passed


def test_servo_in_plant_takes_no_servo_transport_latency(tmp_path: Path) -> None:
    """servo: in_plant: the declared plant <-> position latency does not count (a function call)."""
    files = _write_variant(tmp_path, latency={"plant_position": 0.004})
    d = yaml.safe_load(files[0].read_text())
    d["servo"] = "in_plant"
    files[0].write_text(yaml.safe_dump(d))
    rows = {(r.loop, r.metric): r for r in _report(files).rows}
    assert rows[("servo joint 1", "delay margin")].passed and rows[("servo joint 2", "delay margin")].passed


def test_delay_margin_floor_is_one_sample(tmp_path: Path) -> None:
    """Zero declared latency does not make the delay-margin requirement zero."""
    zero = {
        k: 0.0 for k in ("plant_position", "position_plant", "plant_sensor", "sensor_impedance", "impedance_position")
    }
    rows = {(r.loop, r.metric): r for r in _report(_write_variant(tmp_path, latency=zero)).rows}
    assert rows[("servo joint 1", "delay margin")].required == pytest.approx(1e-3)
    chain_period = load_deploy(DEPLOY_DIR / "single-host.yaml").deploy.rates.chain_period
    assert rows[("hand guiding", "delay margin")].required == pytest.approx(chain_period)  # 5 ms at 200 Hz
    files = _write_variant(tmp_path, requirements={"delay_margin_min_samples": 0.5})
    assert _cli(files) == 2


def test_chain_transport_counts_in_whole_samples(tmp_path: Path) -> None:
    from leadthrough.stability.check import takeover_samples

    two_host = load_deploy(DEPLOY_DIR / "two-host.yaml").deploy
    rates = two_host.rates
    assert takeover_samples(two_host) == rates.chain_every  # 2.3 ms: absorbed
    # plant_sensor 0.3 ms + these: one chain period + 2.4 ms -> 3 plant samples (at 1 kHz) after it
    over = {"sensor_impedance": rates.chain_period, "impedance_position": 0.0021}
    files = _write_variant(tmp_path, latency=over)
    assert takeover_samples(load_deploy(files[0]).deploy) == rates.chain_every + math.ceil(0.0024 * rates.plant)
    rows = {(r.loop, r.metric): r for r in _report(files).rows}
    base = {(r.loop, r.metric): r for r in _report(_write_variant(tmp_path)).rows}
    assert rows[("hand guiding", "phase margin")].value < base[("hand guiding", "phase margin")].value


# ---------------------------------------------------------------------- a gains file cannot lower its bar


def test_gains_file_cannot_set_requirements(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = _write_variant(tmp_path, {"position.joints.0.kd": 54.0, "stability": {"phase_margin_deg": 0.0}})
    assert _cli(files) == 2
    err = capsys.readouterr().err
    assert "stability" in err and "requirements.yaml" in err
    # without the section the halved derivative gain fails the shipped requirements
    files = _write_variant(tmp_path, {"position.joints.0.kd": 54.0})
    assert ("servo joint 1", "phase margin") in _failing(files)


# ---------------------------------------------------------------------- invalid input: exit 2


def test_invalid_field_exits_2_naming_file_and_field(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = _write_variant(tmp_path, {"position.joints.1.kp": -5.0})
    assert _cli(files) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "gains.yaml") in err and "position.joints[1].kp" in err


def test_reversed_operator_range_and_missing_files_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = _write_variant(tmp_path, requirements={"operator.stiffness": {"low": 3000.0, "high": 0.0}})
    assert _cli(files) == 2
    err = capsys.readouterr().err
    assert "requirements.yaml" in err and "operator.stiffness" in err
    assert main(["check-stability", "--deploy", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml" in capsys.readouterr().err
    assert main(["check-stability", "--robot", str(tmp_path / "robot.yaml")]) == 2
    assert "robot.yaml" in capsys.readouterr().err
    assert main(["check-stability", "--requirements", str(tmp_path / "req.yaml")]) == 2
    assert "req.yaml" in capsys.readouterr().err


# ---------------------------------------------------------------------- reference margins


def _tustin_pid() -> ct.TransferFunction:
    td = 1.0 / WF
    cont = ct.tf([KD + KP * td, KP + KI * td, KI], [td, 1.0, 0.0])
    return ct.c2d(cont, DT, "tustin")


def test_notes_reference_case() -> None:
    """NOTES: GM 15.6 dB, PM 54.7 deg, w_c 129.5 rad/s, delay margin 7.37 ms; 8 extra samples destabilise.

    Those figures are for a Tustin-discretised PID (checked here); the position core's law
    (backward-Euler integral and derivative) has about 3 deg less phase margin, asserted below
    so that the difference is documented, not hidden.
    """
    plant = models.joint_plant(J, B, DT, DT)[0, 0]  # ZOH + one computation sample
    loop = ct.ss(_tustin_pid()) * plant
    m = loop_margins(loop)
    assert m.gain_margin_db == pytest.approx(15.6, abs=0.05)
    assert m.phase_margin_deg == pytest.approx(54.7, abs=0.05)
    assert m.crossover == pytest.approx(129.5, abs=0.1)
    assert m.delay_margin == pytest.approx(7.37e-3, abs=0.01e-3)
    for extra, stable in ((7, True), (8, False)):
        delayed = models.delay_chain(extra, DT) * loop
        assert loop_margins(delayed).stable is stable
    coded = loop_margins(models.servo_loop(J, B, KP, KI, KD, 1.0 / WF, DT, DT))
    assert coded.phase_margin_deg == pytest.approx(51.36, abs=0.05)
    assert coded.gain_margin_db == pytest.approx(14.81, abs=0.05)


def test_servo_loop_matches_independent_scipy_response() -> None:
    """The as-coded loop equals scipy's ZOH plant times the PID difference equation evaluated at z."""
    delay = 1.6e-3
    loop = models.servo_loop(J, B, KP, KI, KD, 1.0 / WF, DT, delay)
    # independent: ZOH at DT/10 with an integer delay of 16 fine samples is the same sampled system
    fine = DT / 10
    num, den, _ = scipy.signal.cont2discrete(([1.0], [J, B, 0.0]), fine, method="zoh")
    w = np.geomspace(1.0, 0.9 * math.pi / DT, 200)
    # a coarse ZOH input is a fine input held for 10 samples: hold filter sum_{i<10} z_f^-i
    shift = round(delay / fine)

    def held(wk: np.ndarray) -> np.ndarray:
        zk = np.exp(1j * wk * fine)
        _, p_f = scipy.signal.freqz(np.ravel(num), den, worN=wk * fine)
        return np.asarray(p_f * sum(zk**-i for i in range(10)) * zk**-shift)

    # sampling the fine output every 10th sample folds the 10 aliases: (1/10) sum_k H(w + k 2 pi / DT)
    p = sum(held(w + k * 2 * math.pi / DT) for k in range(10)) / 10
    z = np.exp(1j * w * DT)
    td = 1.0 / WF
    c = KP + KI * DT * z / (z - 1) + KD * (z - 1) / ((td + DT) * z - td)
    np.testing.assert_allclose(response(loop, w), c * p, rtol=1e-6)
    ref = ct.stability_margins(ct.frd(c * p, w), returnall=True)
    m = loop_margins(loop)
    assert m.phase_margin_deg == pytest.approx(float(np.min(ref[1])), abs=0.05)
    assert m.gain_margin_db == pytest.approx(20 * math.log10(float(np.min(ref[0][ref[0] > 1]))), abs=0.05)


def test_fractional_delay_plant_matches_fine_simulation() -> None:
    """joint_plant with a 1.37-sample input delay reproduces a fine-step simulation of the held torque."""
    delay = 1.37e-3
    sysd = models.joint_plant(0.2, 0.5, DT, delay)
    rng = np.random.default_rng(1)
    u = rng.normal(size=60)
    _, y = ct.forced_response(sysd, T=np.arange(60) * DT, U=u)
    fine = DT / 100
    a = np.array([[0.0, 1.0], [0.0, -0.5 / 0.2]])
    b = np.array([[0.0], [1.0 / 0.2]])
    phi, gam = models.zoh_integrals(a, b, fine)
    x = np.zeros(2)
    shift = round(delay / fine)
    u_fine = np.concatenate([np.zeros(shift), np.repeat(u, 100)])
    q = []
    for k in range(60 * 100):
        if k % 100 == 0:
            q.append(x[0])
        x = phi @ x + gam[:, 0] * u_fine[k]
    np.testing.assert_allclose(y[0], q, rtol=1e-9, atol=1e-12)


def test_disk_margin_matches_python_control() -> None:
    loop = models.servo_loop(1.0, 1.0, 3600.0, 30000.0, 108.0, 8e-4, DT, 1.6e-3)
    w = frequency_grid(DT)
    dm, _, _ = ct.disk_margins(loop, w)
    assert disk_margin(response(loop, w)) == pytest.approx(float(np.min(dm)), rel=1e-9)
    assert loop_margins(loop).disk_margin == pytest.approx(float(np.min(dm)), rel=1e-9)


def test_low_frequency_phase_crossing_is_seen() -> None:
    """PID on 1/(J s^2 + b s) with J/b > kp/ki crosses -180 deg at low frequency: a gain-reduction margin."""
    m = loop_margins(models.servo_loop(1.325, 1.0, 3600.0, 30000.0, 108.0, 8e-4, DT, 1.6e-3))
    assert any(g < 0 for g in m.gain_margins_db) and any(g > 0 for g in m.gain_margins_db)
    assert m.gain_margin_db == min(abs(g) for g in m.gain_margins_db)


def test_component_models_match_core_difference_equations() -> None:
    """Filter, admittance and Thiran delay against the cores' recursions run sample by sample."""
    from services.sensor.core import ForceProcessor, SensorConfig

    n = 50
    f_in = np.sin(np.arange(n) * 0.3) * 10.0
    proc = ForceProcessor(SensorConfig(cutoff_hz=30.0, tare_time=0.0), 200.0)
    proc.step((0.0, 0.0), (0.0, 0.0), DT)  # primes the filter at zero
    core = [proc.step((float(f), 0.0), (0.0, 0.0), DT).force[0] for f in f_in]
    _, y = ct.forced_response(models.force_filter(30.0, DT), T=np.arange(n) * DT, U=f_in)
    np.testing.assert_allclose(y, core, rtol=1e-9, atol=1e-12)
    # admittance: (M/dt + B) v+ = M/dt v + F, x+ = x + dt v+
    m_d, b_d = 25.0, 125.0
    v = x = 0.0
    xs = []
    for f in f_in:
        v = (m_d / DT * v + f) / (m_d / DT + b_d)
        x += DT * v
        xs.append(x)
    _, y = ct.forced_response(models.admittance(m_d, b_d, DT), T=np.arange(n) * DT, U=f_in)
    np.testing.assert_allclose(y, xs, rtol=1e-9, atol=1e-15)
    # fractional delay: unit gain, group delay ~ the requested samples at low frequency
    fd = models.fractional_delay(1.9, DT)
    w = np.array([1.0, 10.0])
    h = response(fd, w)
    np.testing.assert_allclose(np.abs(h), 1.0, rtol=1e-12)
    np.testing.assert_allclose(-np.angle(h) / (w * DT), 1.9, rtol=1e-3)


# ---------------------------------------------------------------------- coupled plant: compliance


def test_compliant_joint_is_a_two_mass_system() -> None:
    """Gear compliance: the free plant's modes are the analytic two-mass ones; a stiff gear is the rigid joint."""
    import dataclasses

    from leadthrough.stability import coupled

    rigid = coupled.ArmLinear(np.diag([1.0, 0.2]), np.array([0.3, 0.1]), np.zeros(2), np.eye(2))
    k, c = np.array([1e4, 2e3]), np.zeros(2)
    a, _, _, _ = coupled.plant_continuous(dataclasses.replace(rigid, gear_stiffness=k, gear_damping=c))
    freqs = sorted({round(abs(x.imag), 6) for x in np.linalg.eigvals(a) if abs(x.imag) > 1})
    expect = sorted(
        round(math.sqrt(ki * (1 / jl + 1 / jr)), 6) for ki, jl, jr in zip(k, (1.0, 0.2), (0.3, 0.1), strict=True)
    )
    assert freqs == pytest.approx(expect, rel=1e-9)
    z = np.zeros(2)
    servo = coupled.Servo(
        np.array([3600.0, 540.0]),
        np.array([1e4, 1500.0]),
        np.array([108.0, 16.2]),
        np.full(2, 8e-4),
        z,
        z,
        1e-3,
        1.6e-3,
    )
    stiff = dataclasses.replace(rigid, gear_stiffness=np.array([1e10, 1e10]), gear_damping=np.array([1e3, 1e3]))
    w = np.geomspace(1.0, 1000.0, 50)
    for j in (0, 1):
        np.testing.assert_allclose(
            response(coupled.servo_loop(stiff, servo, j), w),
            response(coupled.servo_loop(rigid, servo, j), w),
            rtol=1e-3,
        )


def test_fmu_refuses_a_compliant_robot() -> None:
    from plant_fmu.plant import robot_parameters
    from services.common.robot import load_robot

    robot = load_robot()
    motor = robot.joints[0].motor.model_copy(update={"gear": {"stiffness": 1e5, "damping": 10.0}})
    joints = [robot.joints[0].model_copy(update={"motor": motor}), robot.joints[1]]
    with pytest.raises(ValueError, match="rigid joints"):
        robot_parameters(robot.model_copy(update={"joints": joints}))
