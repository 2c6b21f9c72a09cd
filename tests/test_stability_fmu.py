"""Model validation: the coupled models against closed-loop FMU runs of the real cores, measured, not imposed.

The runs (``leadthrough/stability/closed_loop.py``) wire the real sensor, supervisor,
impedance and position cores (with ``Reference``) to the ScaraPlant FMU with the timing the
nodes give the system in lockstep: the plant applies command k over the period after state k,
the chain ticks every ``rates.chain_every`` plant periods of the shipped deploy file and its
setpoint is taken over one chain period later.
Nothing in a run knows the models. The models are then built for that timing and compared
with what the runs show:

* **servo loop**: a Schroeder multisine on one joint's reference (the other joint's reference
  fixed); ``L = Q/E`` by the DFT over whole periods, compared with the loop-at-a-time model of
  ``coupled.servo_loop`` up to 2 x its crossover, over elbow angles, hand off and on. The
  servo delay is identified from the data (the delay that makes the model fit best), not
  assumed.
* **hand mode**: the operator's hand anchor is stepped by 5 mm (in x, then in y) while the
  whole chain guides the arm; the tool-point trajectories are compared with the lifted
  model's closed loop, and the two hand modes (damping ratio, frequency) are identified from
  both by the same fit.

Linear regime: the model has no Coulomb friction and no force deadband, so the runs switch
them off (FMU parameter ``jointN_coulomb = 0``, gains ``force_deadband = 0``); everything else
is as shipped. Each test also mutates the model (1 ms more delay, 25 % more inertia, no hand
force on the joints) and shows that the same tolerance rejects it.
"""

from __future__ import annotations

import dataclasses
import math

import control as ct
import numpy as np
import pytest
import scipy.optimize

from leadthrough.gains import Gains, load_gains
from leadthrough.stability import check, coupled
from leadthrough.stability.closed_loop import ClosedLoop
from leadthrough.stability.margins import loop_margins, response
from services.common.deploy import load_deploy
from services.common.robot import load_robot

DT = 1e-3
PERIOD = 1.0  # s, multisine period (resolution 2 pi rad/s)
LINEAR = {"joint1_coulomb": 0.0, "joint2_coulomb": 0.0}
GAIN_TOL_DB = 0.5
PHASE_TOL_DEG = 2.0


def _gains() -> Gains:
    g = load_gains()
    return g.model_copy(update={"impedance": g.impedance.model_copy(update={"force_deadband": 0.0})})


def _servo(delay: float = 0.0) -> coupled.Servo:
    return dataclasses.replace(check.servo_timing(_gains(), load_deploy().deploy), delay=delay)


def _chain_timing() -> tuple[int, int, float]:
    """The shipped deploy file's chain: plant periods per tick, take-over samples, period [s]."""
    d = load_deploy().deploy
    return d.rates.chain_every, check.takeover_samples(d), d.rates.chain_period


# ---------------------------------------------------------------------- servo loop


def _multisine(w_max: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Excited harmonics of 1/PERIOD up to w_max [rad/s], amplitudes [rad] (0.02 rad/s each), Schroeder phases."""
    h = np.unique(np.round(np.geomspace(2, w_max / (2 * math.pi / PERIOD), 30)).astype(int))
    w = 2 * math.pi * h / PERIOD
    n = np.arange(len(w))
    return w, 0.02 / w, -math.pi * n * (n + 1) / len(w)


def _measure_servo(joint: int, q2: float, hand: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop run; the excited w [rad/s] and the measured L = Q/E of ``joint``."""
    overrides = dict(LINEAR)
    if hand:
        overrides.update({"hand_stiffness": hand[0], "hand_damping": hand[1]})
    q0 = (0.3, q2)
    w, amp, phase = _multisine(380.0)
    with ClosedLoop(load_robot(), _gains(), q0, overrides=overrides) as cl:
        if hand:
            cl.grip()
            cl.guiding = False  # the hand holds the handle; the chain does not move the reference
        for k in range(round(3 * PERIOD / DT)):
            r = list(q0)
            r[joint] += float(np.sum(amp * np.sin(w * k * DT + phase)))
            cl.step(q_ref=(r[0], r[1]))
        q = cl.log.array("q")[:, joint]
        e = cl.log.array("r")[:, joint] - q
    n = round(PERIOD / DT)
    bins = np.round(w * PERIOD / (2 * math.pi)).astype(int)
    spec_q = np.mean([np.fft.rfft(q[(i + 1) * n : (i + 2) * n])[bins] for i in range(2)], axis=0)
    spec_e = np.mean([np.fft.rfft(e[(i + 1) * n : (i + 2) * n])[bins] for i in range(2)], axis=0)
    return w, spec_q / spec_e


def _errors(w: np.ndarray, measured: np.ndarray, loop: ct.StateSpace, w_max: float) -> tuple[float, float, str]:
    """Largest gain [dB] and phase [deg] error of the model ``loop`` for w <= w_max, and a printable table."""
    keep = w <= w_max
    model = response(loop, w[keep])
    ge = 20 * np.log10(np.abs(measured[keep]) / np.abs(model))
    pe = np.degrees(np.angle(measured[keep] / model))
    table = "\n".join(
        f"w={x:6.1f} rad/s  |L| {20 * np.log10(abs(m)):6.1f} dB  err {g:+.2f} dB {p:+.2f} deg"
        for x, m, g, p in zip(w[keep], model, ge, pe, strict=True)
    )
    return float(np.max(np.abs(ge))), float(np.max(np.abs(pe))), table


SERVO_CASES = [
    (0, 20.0, None),
    (0, 110.0, None),
    (1, 20.0, None),
    (1, 90.0, (2000.0, 20.0)),
    (0, 60.0, (3000.0, 10.0)),
]


@pytest.mark.parametrize(
    ("joint", "q2_deg", "hand"),
    SERVO_CASES,
    ids=["joint1-q2=20", "joint1-q2=110", "joint2-q2=20", "joint2-q2=90-hand2000", "joint1-q2=60-hand3000"],
)
def test_servo_loop_matches_fmu_and_mutations_fail(joint: int, q2_deg: float, hand: tuple[float, float] | None) -> None:
    robot = load_robot()
    q2 = math.radians(q2_deg)
    arm = check.arm_at(robot, q2, (hand[0], hand[1], 0.0) if hand else (0.0, 0.0, 0.0))
    w, measured = _measure_servo(joint, q2, hand)
    loop = coupled.servo_loop(arm, _servo(), joint)
    w_c = loop_margins(loop).crossover
    w_max = w[w >= 2.0 * w_c].min()  # the first excited frequency at or above 2 x crossover
    assert np.sum(w <= w_max) >= 15
    ge, pe, table = _errors(w, measured, loop, w_max)
    assert ge < GAIN_TOL_DB and pe < PHASE_TOL_DEG, table
    # the delay, measured: the servo delay that fits the data best (the plant applies command k
    # over the period after state k: zero beyond the hold)
    delays = np.arange(0.0, 2.0e-3, 0.05e-3)
    fits = [_errors(w, measured, coupled.servo_loop(arm, _servo(d), joint), w_max)[1] for d in delays]
    assert delays[int(np.argmin(fits))] <= 0.1e-3, f"identified servo delay {delays[int(np.argmin(fits))]} s"
    # mutated models fail the same tolerance
    late = coupled.servo_loop(arm, _servo(1e-3), joint)
    heavy = coupled.servo_loop(dataclasses.replace(arm, mass=arm.mass * 1.25, rotor=arm.rotor * 1.25), _servo(), joint)
    for name, mutant in (("1 ms more delay", late), ("25 % more inertia", heavy)):
        mg, mp, _ = _errors(w, measured, mutant, w_max)
        assert mg >= GAIN_TOL_DB or mp >= PHASE_TOL_DEG, f"the model with {name} passed: {mg:.2f} dB, {mp:.2f} deg"


def test_pre_issue_14_servo_model_does_not_fit() -> None:
    """The old SISO model (the joint's own inertia M_ii, the other joint ignored) misses the coupled loop."""
    from leadthrough.stability import models
    from services.common.robot import PlanarArm

    robot = load_robot()
    q2 = math.radians(20.0)
    w, measured = _measure_servo(0, q2, None)
    arm = PlanarArm(robot)
    inertia = float(arm.mass_matrix(np.array([0.0, q2]))[0, 0])
    g = _gains().position.joints[0]
    old = models.servo_loop(inertia, robot.joints[0].friction.viscous, g.kp, g.ki, g.kd, g.tau_d, DT, 0.0)
    w_max = w[w >= 2.0 * loop_margins(old).crossover].min()
    ge, pe, _ = _errors(w, measured, old, w_max)
    assert ge >= GAIN_TOL_DB or pe >= PHASE_TOL_DEG


# ---------------------------------------------------------------------- hand mode

STEP = 0.005  # m, hand anchor step
T_END = 3.0  # s after the step
Q1 = 0.3  # rad, joint 1 during the runs (the model is built at q1 = 0 and rotated)


def _measure_hand(q2: float, hand: tuple[float, float], direction: int) -> np.ndarray:
    """Tool-point deviation [m] at the chain ticks after the anchor steps by STEP along x or y, (n, 2)."""
    # sensor noise off too: it is a disturbance, not dynamics, and with two close, well-damped
    # modes it moves the fitted frequencies by ~3 % (with it off the fit agrees to 0.3 %)
    overrides = {**LINEAR, "force_sensor_noise_std": 0.0, "hand_stiffness": hand[0], "hand_damping": hand[1]}
    every, take, _ = _chain_timing()
    with ClosedLoop(load_robot(), _gains(), (Q1, q2), every=every, takeover=take, overrides=overrides) as cl:
        cl.tare()
        cl.grip()
        for _ in range(100):
            cl.step()
        while cl.k % cl.every:
            cl.step()
        assert cl.hand is not None
        ee0 = np.array(cl.out.ee)
        anchor = np.array(cl.hand.hand_anchor)
        anchor[direction] += STEP
        i0 = len(cl.log.tick_t)
        cl.move_anchor((float(anchor[0]), float(anchor[1])))
        for _ in range(round(T_END / cl.dt)):
            cl.step()
        out: np.ndarray = cl.log.array("tick_ee")[i0:] - ee0
        return out


def _model_hand(
    q2: float, hand: tuple[float, float], direction: int, mutant: str = ""
) -> tuple[np.ndarray, np.ndarray]:
    """The lifted model's tool-point deviation for the same step (n, 2), and its closed-loop poles in s [1/s]."""
    gains = _gains()
    robot = load_robot()
    servo = _servo(1e-3 if mutant == "delay" else 0.0)
    arm = check.arm_at(robot, q2, (hand[0], hand[1], 0.0))
    if mutant == "no hand force":
        arm = dataclasses.replace(arm, hand_on_robot=False)
    if mutant == "inertia":
        arm = dataclasses.replace(arm, mass=arm.mass * 1.25, rotor=arm.rotor * 1.25)
    every, take, t_c = _chain_timing()
    chain = coupled.Chain(
        every,
        take,
        gains.sensor.cutoff_hz,
        np.array(gains.impedance.mass),
        check.damping_cases(gains, robot, q2)["supervisor"],
    )
    closed = coupled.hand_model(arm, servo, chain).closed()
    a, b, c, d = (np.asarray(x) for x in (closed.A, closed.B, closed.C, closed.D))
    rot = np.array([[math.cos(Q1), -math.sin(Q1)], [math.sin(Q1), math.cos(Q1)]])
    step = np.zeros(2)
    step[direction] = STEP
    u = rot.T @ step
    x = np.zeros(a.shape[0])
    out = []
    for _ in range(round(T_END / t_c)):
        out.append(rot @ (c @ x + d @ u)[2:4])
        x = a @ x + b @ u
    poles = np.log(np.linalg.eigvals(a).astype(complex) + 1e-300) / float(closed.dt)
    return np.array(out), poles


def _fit_modes(t: np.ndarray, ys: list[np.ndarray], guess: list[float]) -> list[tuple[float, float]]:
    """Two damped modes shared by all series ``ys`` (each (n, 2)), fitted from t >= 0.1 s: [(zeta, w_n [rad/s])].

    Variable projection: the modes' decay rates and frequencies by least squares, each
    series' amplitudes and final value by linear least squares.
    """
    keep = t >= 0.1
    tt = t[keep]
    data = np.hstack([y[keep] for y in ys])

    def basis(p: np.ndarray) -> np.ndarray:
        cols = [np.ones_like(tt)]
        for k in range(2):
            cols += [
                np.exp(p[2 * k] * tt) * np.cos(p[2 * k + 1] * tt),
                np.exp(p[2 * k] * tt) * np.sin(p[2 * k + 1] * tt),
            ]
        return np.stack(cols, 1)

    def residual(p: np.ndarray) -> np.ndarray:
        phi = basis(p)
        coef, *_ = np.linalg.lstsq(phi, data, rcond=None)
        return np.asarray((phi @ coef - data).ravel())

    r = scipy.optimize.least_squares(residual, np.array(guess), bounds=([-20, 2, -20, 2], [-0.1, 30, -0.1, 30]))
    modes = [
        (-r.x[2 * k] / math.hypot(r.x[2 * k], r.x[2 * k + 1]), math.hypot(r.x[2 * k], r.x[2 * k + 1])) for k in range(2)
    ]
    return sorted(modes, key=lambda m: m[1])


HAND_CASES = [(38.0, (2000.0, 20.0)), (90.0, (2000.0, 20.0)), (60.0, (3000.0, 10.0))]
TRAJ_TOL = 0.02  # rms trajectory error / step
ZETA_TOL = 0.02
FREQ_TOL = 0.02


@pytest.mark.parametrize(("q2_deg", "hand"), HAND_CASES, ids=["q2=38-K2000", "q2=90-K2000", "q2=60-K3000-B10"])
def test_hand_mode_matches_fmu_and_mutations_fail(q2_deg: float, hand: tuple[float, float]) -> None:
    q2 = math.radians(q2_deg)
    measured = [_measure_hand(q2, hand, d) for d in (0, 1)]
    model = [_model_hand(q2, hand, d) for d in (0, 1)]
    n = min(len(measured[0]), len(model[0][0]))
    t = np.arange(n) * _chain_timing()[2]
    err = max(float(np.sqrt(np.mean((m[:n] - p[0][:n]) ** 2))) / STEP for m, p in zip(measured, model, strict=True))
    assert err < TRAJ_TOL, f"trajectory rms error {err:.4f} of the step"
    poles = model[0][1]
    # the hand modes: the slow, lightly damped pair inside the fit's bounds (not the force
    # filter's fast pair, whose small imaginary part also lies below 30 rad/s)
    hand_poles = sorted((p for p in poles if 2.0 < p.imag < 30.0 and -20.0 < p.real < 0), key=lambda p: p.imag)[:2]
    guess = [v for p in hand_poles for v in (p.real, p.imag)]
    fit_meas = _fit_modes(t, [m[:n] for m in measured], guess)
    fit_model = _fit_modes(t, [p[0][:n] for p in model], guess)
    for (zm, wm), (zp, wp), p in zip(fit_meas, fit_model, hand_poles, strict=True):
        # the fit recovers the model's own poles, and the run's modes agree with them
        assert abs(zp - (-p.real / abs(p))) < 0.01 and abs(wp / abs(p) - 1) < 0.01
        assert abs(zm - zp) < ZETA_TOL and abs(wm / wp - 1) < FREQ_TOL, (fit_meas, fit_model)
    # without the hand force on the joints (the pre-issue-14 model) the trajectories miss
    nohand = [_model_hand(q2, hand, d, "no hand force")[0] for d in (0, 1)]
    err_mut = max(float(np.sqrt(np.mean((m[:n] - p[:n]) ** 2))) / STEP for m, p in zip(measured, nohand, strict=True))
    assert err_mut >= TRAJ_TOL, f"the model without the hand force passed: {err_mut:.4f}"
    fit_mut = _fit_modes(t, [p[:n] for p in nohand], guess)
    assert any(
        abs(zm - zu) >= ZETA_TOL or abs(wm / wu - 1) >= FREQ_TOL
        for (zm, wm), (zu, wu) in zip(fit_meas, fit_mut, strict=True)
    ), (fit_meas, fit_mut)
