"""The stability check: build every loop from the robot, gains and deploy files, grade it against the requirements.

Two loop families, both on the coupled two-joint arm (``leadthrough/stability/coupled.py``,
derivations in ``docs/stability.md``):

* **servo joint i** -- the loop-at-a-time servo loop of joint i at the plant rate (the other
  joint's servo closed, the operator's hand on the handle or not), the position core's exact
  discrete PID, one computation sample plus the servo round trip's latency
  (``plant_position + position_plant``, 0 with ``servo: in_plant``); over elbow
  angles from 0 to the joint-2 limit.
* **hand guiding** -- the multirate loop lifted to the chain rate: the operator's arm (K_h,
  B_h, m_h) acting on the robot, the force sampled at the chain tick, the sensor filter and
  the admittance at the chain rate, the setpoint taken over a whole number of plant samples
  later and reconstructed into the 1 kHz reference, both joints' servo loops. Broken at the
  measured force (2 x 2); its margins are the smallest of the characteristic loci (both axes
  perturbed alike: a common gain, phase or delay of the chain) and the loop-at-a-time loops in
  ``directions`` directions; over elbow angles from the kappa floor to the joint-2 limit, the
  damping the supervisors command there and their fallback maximum, and the operator's arm
  ranges.

Every closed loop must have all poles inside the unit circle and meet ``deploy/requirements.yaml``.

* **hold and resume** (``hold_resume`` in the requirements) -- not a linear model: closed-loop
  runs of the real cores against the FMU (``leadthrough/stability/closed_loop.py``) with the
  link watchdog, the operator's hand guiding steadily while the hand chain stalls; graded on
  the tiers' outcome, the setpoint guiding resumes from, the reference's jump and the tool's
  speed after the resume (:func:`hold_resume`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from itertools import product

import control as ct
import numpy as np

from leadthrough.gains import Gains, check_compatible, safety_limits
from leadthrough.stability import coupled
from leadthrough.stability.closed_loop import HoldRun, HoldScenario, hold_resume_runs
from leadthrough.stability.margins import (
    Margins,
    loop_at_a_time,
    loop_margins,
    mimo_response,
    sampled_margins,
    tracked_eigenvalues,
)
from leadthrough.stability.requirements import Requirements
from services.common.deploy import Deploy
from services.common.robot import PlanarArm, RobotConfig, ik2
from services.impedance.core import Impedance
from services.position.core import LinkTiers
from services.supervisor.core import Supervisor

HAND = "hand guiding"
HOLD = "hold and resume"
#: The hold/resume runs: the tool starts here [m] (mid-workspace, elbow ~86 deg, no supervisor
#: damping anywhere on the way) and the hand moves along +y [rad] (both joints turn), reaching
#: its speed over a raised-cosine ramp [s] and keeping it [s] before the stall.
HOLD_START = (0.42, -0.13)
HOLD_HEADING = math.pi / 2
HOLD_RAMP, HOLD_CRUISE = 0.8, 0.5


@dataclass(frozen=True)
class LoopCase:
    """One analysed loop: its family, where it is (case parameters), its margins.

    ``latency`` [s]: the loop's declared transport latency, ``sample`` [s]: its own period (the
    delay-margin floor is counted in these); ``model``: the SISO loop (servo) or the 2 x 2 loop
    broken at the measured force (hand).
    """

    loop: str
    case: dict[str, float]
    margins: Margins
    latency: float
    sample: float
    model: ct.StateSpace = field(repr=False, compare=False)


@dataclass(frozen=True)
class Row:
    """One line of the report: the worst ``metric`` of ``loop`` over its grid, and where it is."""

    loop: str
    metric: str
    value: float
    required: float
    unit: str
    passed: bool
    worst_case: str
    case: dict[str, float]
    bound: str = "≥"  # how value compares with required ("≤", "=": at most, exactly)
    advisory: bool = False  # reported against its bound, does not fail the check
    info: bool = False  # a figure without a bound


@dataclass
class Report:
    """All rows, the analysed cases, the run time [s] and the input files."""

    rows: list[Row]
    cases: list[LoopCase]
    elapsed: float
    inputs: dict[str, str]
    hold_runs: list[HoldRun] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        """Every requirement met (advisory rows and figures without a bound aside)."""
        return all(r.passed or r.advisory for r in self.rows)


# ---------------------------------------------------------------------- timing and parameters


def servo_timing(gains: Gains, deploy: Deploy) -> coupled.Servo:
    """The position core's gains and the servo delay: one plant period + the servo round trip's
    latency (plant_position + position_plant; 0 with ``servo: in_plant``) [s]."""
    dt = 1.0 / deploy.rates.plant
    js = gains.position.joints

    def arr(key: str) -> np.ndarray:
        return np.array([float(getattr(g, key)) for g in js])

    delay = dt + deploy.servo_latency
    return coupled.Servo(
        arr("kp"), arr("ki"), arr("kd"), arr("tau_d"), arr("ff_velocity"), arr("ff_acceleration"), dt, delay
    )


def chain_latency(deploy: Deploy) -> float:
    """Declared transport of the hand chain, plant -> sensor -> impedance -> position [s]."""
    lat = deploy.latency
    return lat.plant_sensor + lat.sensor_impedance + lat.impedance_position


def takeover_samples(deploy: Deploy) -> int:
    """Plant samples from a chain tick to the position controller taking its setpoint over.

    The setpoint is for one chain period after the measurement; a transport below that is
    absorbed, a longer one makes the position controller take it at the first plant sample
    after it arrives (whole samples: a sampled pipeline has no fractional delay).
    """
    n = deploy.rates.chain_every
    arrival = math.ceil(chain_latency(deploy) * deploy.rates.plant - 1e-9)
    return max(n, arrival)


def arm_at(robot: RobotConfig, q2: float, hand: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> coupled.ArmLinear:
    """The linearised arm at ``(0, q2)`` [rad] with the operator's arm ``(K_h, B_h, m_h)`` on the handle."""
    arm = PlanarArm(robot)
    q = np.array([0.0, q2])
    gear = [j.motor.gear for j in robot.joints]
    compliant = all(g is not None for g in gear)
    return coupled.ArmLinear(
        arm.mass_matrix(q, include_rotor=False),
        np.asarray(arm.reflected_inertia(), dtype=float),
        np.array([j.friction.viscous for j in robot.joints]),
        arm.jacobian(q),
        hand[0],
        hand[1],
        hand[2],
        np.array([g.stiffness for g in gear if g is not None]) if compliant else None,
        np.array([g.damping for g in gear if g is not None]) if compliant else None,
    )


def elbow_angles(lo: float, hi: float, n: int) -> list[float]:
    """``n`` elbow angles [rad] from ``lo`` to ``hi`` (the dynamics depend on q2 only, and are even in it)."""
    return [float(x) for x in np.linspace(lo, hi, n)]


def operator_cases(req: Requirements) -> list[tuple[float, float, float]]:
    """``(K_h, B_h, m_h)`` over the operator ranges: stiffness sampled, damping and mass at both ends."""
    op = req.operator
    ks = np.unique(np.linspace(op.stiffness.low, op.stiffness.high, op.stiffness_points))
    bs = sorted({op.damping.low, op.damping.high})
    ms = sorted({op.mass.low, op.mass.high})
    return [(float(k), float(b), float(m)) for k, b, m in product(ks, bs, ms) if k > 0 or b > 0 or m > 0]


# ---------------------------------------------------------------------- servo loops


def servo_cases(robot: RobotConfig, gains: Gains, deploy: Deploy, req: Requirements) -> list[LoopCase]:
    """Loop-at-a-time servo loops of both joints, hand released and held (stiffest, heaviest arm)."""
    arm = PlanarArm(robot)
    servo = servo_timing(gains, deploy)
    latency = deploy.servo_latency
    op = req.operator
    hands = sorted({(0.0, 0.0, 0.0), (op.stiffness.high, op.damping.low, op.mass.high)})
    q2_max = float(max(abs(arm.q_min[1]), abs(arm.q_max[1])))
    cases = []
    for q2 in elbow_angles(0.0, q2_max, 2 * req.configurations - 1):
        for hand in hands:
            lin = arm_at(robot, q2, hand)
            for i in range(2):
                loop = coupled.servo_loop(lin, servo, i)
                case = {"q2_deg": math.degrees(q2), "hand_stiffness": hand[0], "hand_mass": hand[2]}
                cases.append(LoopCase(f"servo joint {i + 1}", case, loop_margins(loop), latency, servo.dt, loop))
    return cases


# ---------------------------------------------------------------------- hand loop


def damping_cases(gains: Gains, robot: RobotConfig, q2: float) -> dict[str, np.ndarray]:
    """The Cartesian damping B [N*s/m] (2, 2) at ``(0, q2)``: what the supervisors command there, and their fallback.

    The fallback (a silent supervisor) is the largest damping they can ever command; without
    supervisors only ``B_d`` applies.
    """
    arm = PlanarArm(robot)
    imp = Impedance.for_arm(gains.impedance, arm, safety_limits(robot, gains))
    q = (0.0, q2)
    out: dict[str, np.ndarray] = {}

    def mat(b: tuple[float, float, float]) -> np.ndarray:
        return np.array([[b[0], b[1]], [b[1], b[2]]])

    if gains.impedance.supervisor_enabled:
        sup = Supervisor(gains.supervisor, (arm.lengths[0], arm.lengths[1])).step(q)
        out["supervisor"] = mat(imp.damping_at(q, sup.b_c, (sup.b_j[0], sup.b_j[1])))
        fb = gains.impedance.fallback_damping
        out["fallback"] = mat(imp.damping_at(q, fb.b_c, fb.b_j))
    else:
        out["B_d"] = mat(imp.damping_at(q, 0.0, (0.0, 0.0)))
    return out


def hand_margins(model: coupled.HandModel, req: Requirements, neutral: bool) -> Margins:
    """Margins of the 2 x 2 hand loop: the worst of its characteristic loci and of its loop-at-a-time loops.

    ``neutral``: the operator's arm has no stiffness, so the guided arm's position is free in
    both axes, an integrator the force cannot see (two closed-loop eigenvalues at ``z = 1``,
    left out).
    """
    loop = model.loop()
    dt = float(loop.dt)
    w = np.geomspace(1e-2, math.pi / dt * (1 - 1e-6), req.frequency_points)
    lw = mimo_response(loop, w)
    sets = [sampled_margins(w, ev, dt) for ev in tracked_eigenvalues(lw).T]
    sets += [
        sampled_margins(w, loop_at_a_time(lw, a), dt) for a in np.linspace(0, math.pi, req.directions, endpoint=False)
    ]
    pm = min(sets, key=lambda m: m.phase_margin_deg)
    poles = np.linalg.eigvals(np.asarray(model.closed().A))
    for _ in range(2 if neutral else 0):
        k = int(np.argmin(np.abs(poles - 1.0)))
        if abs(poles[k] - 1.0) < 1e-6:
            poles = np.delete(poles, k)
    max_pole = float(np.max(np.abs(poles))) if poles.size else 0.0
    stable = max_pole < 1.0 - 1e-9
    return Margins(
        min(m.gain_margin_db for m in sets),
        pm.phase_margin_deg,
        pm.crossover,
        min(m.delay_margin for m in sets),
        min(m.disk_margin for m in sets) if stable else 0.0,
        max_pole,
    )


def hand_cases(robot: RobotConfig, gains: Gains, deploy: Deploy, req: Requirements) -> list[LoopCase]:
    """The lifted hand loop over elbow angles x damping cases x operator arms."""
    arm = PlanarArm(robot)
    servo = servo_timing(gains, deploy)
    safety = gains.impedance.safety
    lo = arm.q2_at_kappa(safety.kappa_min) if safety.enabled else math.radians(1.0)
    q2_max = float(max(abs(arm.q_min[1]), abs(arm.q_max[1])))
    take = takeover_samples(deploy)
    t_c = deploy.rates.chain_period
    latency = chain_latency(deploy)
    cases = []
    for q2 in elbow_angles(lo, q2_max, req.configurations):
        for name, damping in damping_cases(gains, robot, q2).items():
            chain = coupled.Chain(
                deploy.rates.chain_every, take, gains.sensor.cutoff_hz, np.array(gains.impedance.mass), damping
            )
            for hand in operator_cases(req):
                model = coupled.hand_model(arm_at(robot, q2, hand), servo, chain)
                case = {
                    "q2_deg": math.degrees(q2),
                    "damping": float(np.max(np.linalg.eigvalsh(damping))),
                    "fallback": 1.0 if name == "fallback" else 0.0,
                    "hand_stiffness": hand[0],
                    "hand_damping": hand[1],
                    "hand_mass": hand[2],
                }
                m = hand_margins(model, req, neutral=hand[0] == 0.0)
                cases.append(LoopCase(HAND, case, m, latency, t_c, model.loop()))
    return cases


# ---------------------------------------------------------------------- grading


def _describe(case: LoopCase) -> str:
    c = case.case
    if case.loop.startswith("servo"):
        hand = f"hand {c['hand_stiffness']:.0f} N/m, {c['hand_mass']:g} kg" if c["hand_stiffness"] else "hand off"
        return f"q2={c['q2_deg']:.0f}°, {hand}"
    sup = "fallback" if c["fallback"] else "B"
    return (
        f"q2={c['q2_deg']:.0f}°, {sup} ≤{c['damping']:.0f} N·s/m, K_h={c['hand_stiffness']:.0f} N/m, "
        f"B_h={c['hand_damping']:g} N·s/m, m_h={c['hand_mass']:g} kg"
    )


def delay_requirement(case: LoopCase, req: Requirements) -> float:
    """Required delay margin [s]: ``factor`` x declared latency, never below ``min_samples`` of the loop's period."""
    return max(req.delay_margin_factor * case.latency, req.delay_margin_min_samples * case.sample)


def grade(cases: list[LoopCase], req: Requirements) -> list[Row]:
    """One row per loop family and metric: the worst case over the grid against the requirement."""
    rows: list[Row] = []
    for loop in dict.fromkeys(c.loop for c in cases):
        group = [c for c in cases if c.loop == loop]
        lr = req.hand if loop == HAND else req.servo
        unstable = [c for c in group if not c.margins.stable]
        wp = max(group, key=lambda c: c.margins.max_pole)
        rows.append(
            Row(loop, "closed-loop |pole| max", wp.margins.max_pole, 1.0, "", not unstable, _describe(wp), wp.case)
        )
        for key, metric, required, unit in (
            ("gain_margin_db", "gain margin", lr.gain_margin_db, "dB"),
            ("phase_margin_deg", "phase margin", lr.phase_margin_deg, "deg"),
            ("disk_margin", "disk margin", lr.disk_margin, ""),
        ):
            w = min(group, key=lambda x, k=key: float(getattr(x.margins, k)))  # type: ignore[misc]
            value = float(getattr(w.margins, key))
            rows.append(
                Row(loop, metric, value, required, unit, value >= required and not unstable, _describe(w), w.case)
            )
        wd = min(group, key=lambda c: c.margins.delay_margin / delay_requirement(c, req))
        need = delay_requirement(wd, req)
        ok = wd.margins.delay_margin >= need and not unstable
        rows.append(Row(loop, "delay margin", wd.margins.delay_margin, need, "s", ok, _describe(wd), wd.case))
    return rows


def run_check(
    robot: RobotConfig,
    gains: Gains,
    deploy: Deploy,
    req: Requirements,
    inputs: dict[str, str] | None = None,
) -> Report:
    """Build and grade every loop; ``inputs`` names the files (for the report and error messages)."""
    t0 = time.perf_counter()
    names = inputs or {}
    check_compatible(robot, gains, names.get("gains", "gains"))
    cases = servo_cases(robot, gains, deploy, req)
    cases += hand_cases(robot, gains, deploy, req)
    rows = grade(cases, req)
    hold_rows, runs = hold_resume(robot, gains, deploy, req)
    return Report(rows + hold_rows, cases, time.perf_counter() - t0, dict(names), runs)


def worst_cases(report: Report) -> dict[str, LoopCase]:
    """Per loop family, the case with the smallest phase margin (or an unstable one): for plots."""
    out: dict[str, LoopCase] = {}
    for c in report.cases:
        cur = out.get(c.loop)
        key = (c.margins.stable, c.margins.phase_margin_deg)
        if cur is None or key < (cur.margins.stable, cur.margins.phase_margin_deg):
            out[c.loop] = c
    return out


# ---------------------------------------------------------------------- hold and resume


def stall_outcomes(stall: float, kind: str, deploy: Deploy, tiers: LinkTiers) -> set[str]:
    """What the link watchdog's tiers make of a hand-chain stall of ``stall`` [s]: ``{"ride"}``
    (no hold), ``{"resume"}`` (held, guiding resumes by itself) or, past the lost tier, ``{"resume",
    "brake"}`` (the latch may brake; the figures are then not graded).

    The stall covers ``n`` chain ticks; the position side then goes ``(n + 1)`` chain periods
    without a new setpoint (``n`` for a ``process`` stall, whose held setpoint arrives when it
    ends), so its newest setpoint gets one plant period less old than that, and at most that
    plus the transport beyond a chain period past its own time.
    """
    t_c, dt = deploy.rates.chain_period, 1.0 / deploy.rates.plant
    n = math.ceil(stall / t_c - 1e-9)
    age = (n + (0 if kind == "process" else 1)) * t_c - dt
    past_due = age + takeover_samples(deploy) * dt - t_c
    if age > tiers.brake_after:
        return {"resume", "brake"}
    if age > tiers.hold_after + 1e-9 or past_due > tiers.horizon + 1e-9:
        return {"resume"}
    return {"ride"}


def _outcome(run: HoldRun) -> str:
    """What a run did: ``ride`` (no hold), ``resume``, ``brake`` (the latch) or ``safety stop``."""
    if run.safety_stop:
        return "safety stop"
    if run.braked:
        return "brake"
    if run.resumed:
        return "resume"
    return "hold" if run.hold > 0 else "ride"


def _hold_case(run: HoldRun) -> tuple[str, dict[str, float]]:
    what = (
        f"{run.kind} stall {run.stall * 1e3:.0f} ms at {run.speed:g} m/s, K_h={run.stiffness:.0f} N/m, "
        f"B_h={run.damping:g} N·s/m"
    )
    case = {
        "stall_s": run.stall,
        "speed": run.speed,
        "hand_stiffness": run.stiffness,
        "hand_damping": run.damping,
        "process": 1.0 if run.kind == "process" else 0.0,
    }
    return what, case


def hold_resume(robot: RobotConfig, gains: Gains, deploy: Deploy, req: Requirements) -> tuple[list[Row], list[HoldRun]]:
    """The hold/resume runs (``req.hold_resume``; none without it) at the deploy file's chain
    timing, and their rows: the tiers' outcome and the resume's source (counts of runs that
    break the rule), the reference's jump and the tool's speed after the resume (worst run),
    and as figures the hold's length, the servo target's step and the hand force's overshoot."""
    hr = req.hold_resume
    if hr is None:
        return [], []
    op = req.operator
    stiffness = [k for k in np.unique(np.linspace(op.stiffness.low, op.stiffness.high, op.stiffness_points)) if k > 0]
    l1, l2 = robot.links[0].length, robot.links[1].length
    sc = HoldScenario(
        q0=ik2(HOLD_START[0], HOLD_START[1], l1, l2, 1.0),
        heading=HOLD_HEADING,
        speeds=tuple(hr.speeds),
        stalls=tuple(hr.stalls),
        kinds=tuple(hr.kinds),
        hands=tuple((float(k), op.damping.low) for k in stiffness),
        ramp=HOLD_RAMP,
        cruise=HOLD_CRUISE,
        settle=hr.settle,
    )
    rates, take = deploy.rates, takeover_samples(deploy)
    runs = hold_resume_runs(robot, gains, sc, rate=rates.plant, every=rates.chain_every, takeover=take)
    tiers = gains.position.tiers()
    graded = [r for r in runs if r.resumed]
    rows: list[Row] = []

    def due(run: HoldRun) -> str:
        return "/".join(sorted(stall_outcomes(run.stall, run.kind, deploy, tiers)))

    def count(metric: str, key: str, bad: list[HoldRun], rule: str, tiered: bool = False) -> None:
        what, case = _hold_case(bad[0]) if bad else (rule, {})
        if bad and tiered:
            what += f": {_outcome(bad[0])} ({due(bad[0])} due)"
        ok = not bad
        rows.append(Row(HOLD, metric, float(len(bad)), 0.0, "runs", ok, what, case, "=", key in hr.advisory))

    def worst(metric: str, key: str, value: str, required: float, unit: str) -> None:
        info, advisory = key == "", key in hr.advisory
        if not graded:  # nothing to grade: fine unless some stall should have resumed (the outcome row says which)
            ok = info or all(stall_outcomes(r.stall, r.kind, deploy, tiers) != {"resume"} for r in runs)
            rows.append(Row(HOLD, metric, math.nan, required, unit, ok, "no run resumed", {}, "≤", advisory, info))
            return
        w = max(graded, key=lambda r: float(getattr(r, value)))
        v = float(getattr(w, value))
        what, case = _hold_case(w)
        rows.append(Row(HOLD, metric, v, required, unit, info or v <= required, what, case, "≤", advisory, info))

    wrong = [r for r in runs if _outcome(r) not in stall_outcomes(r.stall, r.kind, deploy, tiers)]
    count("stall outcome", "outcome", wrong, f"{len(runs)} stalls as the tiers say: no brake, no safety stop", True)
    unheld = [r for r in runs if r.resumed and not r.held_source]
    count("resumed from the held pose", "source", unheld, "every resume answered a sample of the held arm")
    worst("reference jump at resume", "jump", "jump", hr.jump_max, "m")
    worst("tool speed after resume", "speed", "speed_max", hr.speed_max, "m/s")
    worst("hold duration", "", "hold", math.nan, "s")
    worst("servo target step at resume", "", "target_step", math.nan, "m")
    worst("hand force overshoot", "", "overshoot", math.nan, "%")
    return rows, runs
