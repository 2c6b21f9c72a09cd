"""Model validation: the linear servo model against the FMU plant in closed loop with the real PID core.

Experiment per case: the position core (``services/position/core.py``) runs at 1 kHz in Python
against the ScaraPlant FMU with the deploy file's servo timing reproduced exactly: the torque
computed from the encoder reading at sample k starts to act one sample plus the declared
transport latency later (each 1 ms period is split into two FMU steps at the latency instant).
The setpoint of the joint under test is a slow ramp (bias velocity) plus a multisine; the other
joint holds still.

Friction linearisation: the FMU has Coulomb friction ``c tanh(qd / v_s)`` (c = 1-2 N*m, v_s =
0.01 rad/s), a hard nonlinearity at qd = 0. Riding on a bias velocity of 0.3 rad/s with the
multisine's peak velocity kept below half of it, qd stays >= 0.15 rad/s = 15 v_s, where the
Coulomb term is a constant torque (slope ``c/v_s sech^2(15)`` ~ 1e-11 N*m*s/rad) that the
integrator absorbs: the joint is linear with its viscous friction only, which is what the model
assumes. Feedforward is switched off so that the measured ``Q/E`` is the loop transfer ``L``.

``L(jw) = Q(jw) / E(jw)`` is estimated by the DFT over whole periods after the start
transient, ``q`` with the known ramp removed, and compared with the model of
``leadthrough.stability.models.servo_loop`` at the same inertia (``M_ii(q) + J_rotor``; the other
joint is held by its servo and by stiction) for every excited frequency up to the model's
crossover.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import plant_fmu.plant as fmu_plant
from leadthrough.gains import load_gains
from leadthrough.stability import models
from leadthrough.stability.check import servo_delay
from leadthrough.stability.margins import loop_margins, response
from services.common.deploy import load_deploy
from services.common.robot import PlanarArm, load_robot
from services.position.core import PositionConfig, PositionController, PositionInput

DT = 0.001
V_BIAS = 0.3  # rad/s
PERIOD = 1.0  # s, multisine period (frequency resolution 2 pi rad/s)
SETTLE = 1.0  # s


def _multisine(w_max: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Excited harmonics of 1/PERIOD up to w_max [rad/s], amplitudes [rad], Schroeder phases."""
    harmonics = np.unique(np.round(np.geomspace(2, w_max / (2 * math.pi / PERIOD), 16)).astype(int))
    w = 2 * math.pi * harmonics / PERIOD
    amp = (0.5 * V_BIAS / len(w)) / w  # sum of velocity amplitudes = V_BIAS / 2
    n = np.arange(len(w))
    phase = -math.pi * n * (n + 1) / len(w)
    return w, amp, phase


def _run(joint: int, q0: tuple[float, float], latency: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-loop run; returns the excited w [rad/s] and the measured Q(w), E(w) of ``joint``."""
    robot = load_robot()
    gains = load_gains()
    cfg = gains.position
    joints = [g.model_copy(update={"ff_velocity": 0.0, "ff_acceleration": 0.0}) for g in cfg.joints]
    pos = PositionController(
        PositionConfig(joints=joints, velocity_filter_tau=cfg.velocity_filter_tau, setpoint_timeout=1.0),
        tuple(j.motor.torque_max for j in robot.joints),
    )
    w, amp, phase = _multisine(220.0)
    n_total = round((SETTLE + 2 * PERIOD) / DT)
    q_log = np.zeros(n_total)
    e_log = np.zeros(n_total)
    ramp = np.zeros(n_total)
    pending: list[tuple[float, float]] = [(0.0, 0.0), (0.0, 0.0)]  # torques computed at k-1 and k-2
    with fmu_plant.ScaraFMU(robot, seed=0, q0=q0) as plant:
        out = plant.outputs()
        for k in range(n_total):
            t = k * DT
            q_des = list(q0)
            r = V_BIAS * t
            q_des[joint] = q0[joint] + r + float(np.sum(amp * np.sin(w * t + phase)))
            res = pos.step(PositionInput(t, out.q, tuple(q_des), (0.0, 0.0), t), DT)
            q_log[k] = out.q[joint]
            e_log[k] = q_des[joint] - out.q[joint]
            ramp[k] = q0[joint] + r
            # the torque of sample k acts from t_k + DT + latency on
            older, old = pending[1], pending[0]
            if latency > 0:
                plant.step(latency, fmu_plant.PlantInputs(torque=older, enable=True))
            out = plant.step(DT - latency, fmu_plant.PlantInputs(torque=old, enable=True))
            pending = [(res.torque[0], res.torque[1]), old]
            assert out.qd[joint] > 0.1 or t < 0.5, "the bias velocity must keep qd > 0 (friction linearisation)"
    start = round(SETTLE / DT)
    n = round(PERIOD / DT)
    qs = (q_log - ramp)[start:]
    es = e_log[start:]
    bins = np.round(w * PERIOD / (2 * math.pi)).astype(int)
    q_f = np.mean([np.fft.rfft(qs[i * n : (i + 1) * n])[bins] for i in range(2)], axis=0)
    e_f = np.mean([np.fft.rfft(es[i * n : (i + 1) * n])[bins] for i in range(2)], axis=0)
    return w, q_f, e_f


@pytest.mark.parametrize(
    ("joint", "q0"),
    [(0, (-0.3, math.radians(20.0))), (0, (-0.3, math.radians(110.0))), (1, (0.3, math.radians(20.0)))],
    ids=["joint1-q2=20deg", "joint1-q2=110deg", "joint2-q2=20deg"],
)
def test_servo_model_matches_fmu(joint: int, q0: tuple[float, float]) -> None:
    robot = load_robot()
    gains = load_gains()
    deploy = load_deploy().deploy
    arm = PlanarArm(robot)
    latency = deploy.latency.plant_position + deploy.latency.position_plant
    inertia = float(arm.mass_matrix(np.array(q0))[joint, joint])
    g = gains.position.joints[joint]
    loop = models.servo_loop(
        inertia, robot.joints[joint].friction.viscous, g.kp, g.ki, g.kd, g.tau_d, DT, servo_delay(deploy)
    )
    wc = loop_margins(loop).crossover
    w, q_f, e_f = _run(joint, q0, latency)
    measured = q_f / e_f
    model = response(loop, w)
    keep = w <= wc * 1.05
    assert keep.sum() >= 6, "too few excited frequencies below the crossover"
    gain_err = 20 * np.log10(np.abs(measured[keep]) / np.abs(model[keep]))
    phase_err = np.degrees(np.angle(measured[keep] / model[keep]))
    report = "\n".join(
        f"w={x:7.1f} rad/s  |L| model {20 * np.log10(abs(m)):6.1f} dB  err {ge:+.2f} dB  {pe:+.2f} deg"
        for x, m, ge, pe in zip(w[keep], model[keep], gain_err, phase_err, strict=True)
    )
    assert np.max(np.abs(gain_err)) < 3.0, report
    assert np.max(np.abs(phase_err)) < 10.0, report
