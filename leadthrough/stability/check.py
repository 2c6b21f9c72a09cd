"""The stability check: build every loop from the robot, gains and deploy files, grade the margins.

Two families of loops (derivations in ``docs/stability.md``):

* **servo joint i** -- per joint, ``1 / (J s^2 + b s)`` under the position core's discrete PID
  at the position rate, with one sample of computation delay plus the declared transport
  latency ``plant_position + position_plant``. ``J`` is swept over the whole inertia the joint
  can see: from the smallest Schur complement ``M_ii - M_ij^2 / M_jj`` (the other joint free,
  fastest crossover) to the largest ``M_ii`` (the other joint locked), rotor included.
* **hand guiding** -- the operator's arm (``K_h``, ``B_h``) against the admittance
  ``1 / (M_d s + B)`` integrated to a position, through the force filter, the transport
  delay ``max(setpoint_delay_cycles periods, plant_sensor + sensor_impedance + impedance_position + 1 period)``,
  and the closed servo loop of each joint at sampled configurations. With an isotropic hand and
  admittance the Cartesian loop ``J diag(T_1, T_2) J^-1`` has the eigen-loops ``T_1`` and
  ``T_2``, so the two SISO loops per configuration are exact for the decoupled servo model.

Every loop must have all closed-loop poles inside the unit circle and meet the gains file's
``stability:`` requirements.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import control as ct
import numpy as np

from leadthrough.gains import Gains, check_compatible
from leadthrough.stability import models
from leadthrough.stability.margins import Margins, loop_margins
from services.common.config import ConfigError
from services.common.deploy import Deploy
from services.common.robot import PlanarArm, RobotConfig
from services.supervisor.core import Supervisor


@dataclass(frozen=True)
class Grid:
    """How finely the check samples: inertias per joint, configurations, K_h and B values."""

    inertias: int = 5
    configurations: int = 5
    stiffness: int = 5
    damping: int = 4


@dataclass(frozen=True)
class LoopCase:
    """One analysed loop: its family name, where it is (case parameters), the model and margins.

    ``latency`` [s]: the declared transport latency of that loop (for the delay-margin requirement).
    """

    loop: str
    case: dict[str, float]
    margins: Margins
    latency: float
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


@dataclass
class Report:
    """All rows, the analysed cases and the run time [s]."""

    rows: list[Row]
    cases: list[LoopCase]
    elapsed: float
    inputs: dict[str, str]

    @property
    def passed(self) -> bool:
        """Every requirement met."""
        return all(r.passed for r in self.rows)


# ---------------------------------------------------------------------- inertia bracket


def inertia_bracket(arm: PlanarArm, samples: int = 721) -> tuple[tuple[float, float], ...]:
    """Per joint ``(J_min, J_max)`` [kg*m^2] over the joint-2 range, rotor inertia included.

    ``J_max = max_q M_ii(q)`` (the other joint held still by its servo); ``J_min = min_q
    (M_ii - M_ij^2 / M_jj)``, the inertia joint i sees when the other joint is free (above the
    other servo's bandwidth). The true effective inertia lies between the two.
    """
    q2 = np.linspace(arm.q_min[1], arm.q_max[1], samples)
    mats = np.array([arm.mass_matrix(np.array([0.0, a]), include_rotor=True) for a in q2])
    out = []
    for i in range(2):
        j = 1 - i
        locked = mats[:, i, i]
        free = mats[:, i, i] - mats[:, i, j] ** 2 / mats[:, j, j]
        out.append((float(free.min()), float(locked.max())))
    return tuple(out)


# ---------------------------------------------------------------------- loops


def servo_delay(deploy: Deploy) -> float:
    """Servo-loop input delay [s]: one position period (computation) + plant->position + position->plant."""
    return 1.0 / deploy.rates.plant + deploy.latency.plant_position + deploy.latency.position_plant


def hand_chain_delay(deploy: Deploy) -> float:
    """Hand-chain delay [s] ahead of the servo.

    A setpoint takes over one chain period after the measurement it came from (its time);
    if the chain's transport (sensor, impedance, position links) plus one servo period were
    longer, that would count instead.
    """
    lat = deploy.latency
    r = deploy.rates
    tp = 1.0 / r.plant
    transport = lat.plant_sensor + lat.sensor_impedance + lat.impedance_position + tp
    return max(r.chain_period, transport)


def servo_cases(robot: RobotConfig, gains: Gains, deploy: Deploy, grid: Grid) -> list[LoopCase]:
    """Servo loops of every joint over the inertia bracket (see :func:`inertia_bracket`)."""
    arm = PlanarArm(robot)
    dt = 1.0 / deploy.rates.plant
    delay = servo_delay(deploy)
    latency = deploy.latency.plant_position + deploy.latency.position_plant
    cases = []
    for i, (jmin, jmax) in enumerate(inertia_bracket(arm)):
        g = gains.position.joints[i]
        b = robot.joints[i].friction.viscous
        for inertia in np.linspace(jmin, jmax, grid.inertias):
            loop = models.servo_loop(float(inertia), b, g.kp, g.ki, g.kd, g.tau_d, dt, delay)
            cases.append(
                LoopCase(
                    f"servo joint {i + 1}",
                    {"inertia": float(inertia), "viscous": b, "delay": delay},
                    loop_margins(loop),
                    latency,
                    loop,
                )
            )
    return cases


def damping_range(gains: Gains, arm: PlanarArm) -> tuple[float, float]:
    """Smallest and largest Cartesian damping [N*s/m] the impedance core can apply.

    ``B_d`` alone up to ``B_d + B_c,max + joint_damping_cartesian_max`` (the core bounds the
    mapped joint damping to that value); without the supervisors, ``B_d`` only.
    """
    imp = gains.impedance
    lo, hi = min(imp.damping), max(imp.damping)
    if imp.supervisor_enabled:
        sup = Supervisor(gains.supervisor, (arm.lengths[0], arm.lengths[1]))
        hi += sup.b_c_max + imp.joint_damping_cartesian_max
    return lo, hi


def hand_configurations(gains: Gains, arm: PlanarArm, n: int) -> list[float]:
    """Sampled elbow angles q2 [rad] from the kappa floor (safety layer) to the joint-2 limit.

    The servo inertia depends on q2 only (and is even in q2), so positive q2 cover the workspace.
    """
    lo = arm.q2_at_kappa(gains.impedance.safety.kappa_min) if gains.impedance.safety.enabled else 0.0
    hi = float(max(abs(arm.q_min[1]), abs(arm.q_max[1])))
    return [float(x) for x in np.linspace(lo, hi, n)]


def hand_cases(robot: RobotConfig, gains: Gains, deploy: Deploy, grid: Grid, gains_path: str) -> list[LoopCase]:
    """Hand-guiding loops over configurations x joint eigen-directions x K_h x B (x M_d)."""
    arm = PlanarArm(robot)
    req = gains.stability
    k_lo, k_hi = req.hand_stiffness
    if k_lo > k_hi:
        raise ConfigError(f"{gains_path}: stability.hand_stiffness: must be [low, high] with low <= high")
    dt = 1.0 / deploy.rates.plant
    delay = servo_delay(deploy)
    chain = models.fractional_delay(hand_chain_delay(deploy) / dt, dt)
    latency = deploy.latency.plant_sensor + deploy.latency.sensor_impedance + deploy.latency.impedance_position
    filt = models.force_filter(gains.sensor.cutoff_hz, deploy.rates.chain_period)
    filt = ct.ss(filt.A, filt.B, filt.C, filt.D, dt)
    b_lo, b_hi = damping_range(gains, arm)
    stiffness = np.unique(np.linspace(k_lo, k_hi, grid.stiffness))
    dampings = np.unique(np.linspace(b_lo, b_hi, grid.damping))
    masses = sorted(set(gains.impedance.mass))
    rot = arm.reflected_inertia()
    servo_cache: dict[tuple[int, float], ct.StateSpace] = {}
    adm_cache: dict[tuple[float, float], ct.StateSpace] = {}
    cases = []
    for q2 in hand_configurations(gains, arm, grid.configurations):
        m_q = arm.mass_matrix(np.array([0.0, q2]), include_rotor=False)
        for i in range(2):
            inertia = float(m_q[i, i] + rot[i])
            key = (i, round(inertia, 12))
            if key not in servo_cache:
                g = gains.position.joints[i]
                servo_cache[key] = models.servo_closed(
                    inertia,
                    robot.joints[i].friction.viscous,
                    g.kp,
                    g.ki,
                    g.kd,
                    g.tau_d,
                    g.ff_velocity,
                    g.ff_acceleration,
                    dt,
                    delay,
                )
            servo = servo_cache[key]
            for mass in masses:
                for b in dampings:
                    akey = (mass, float(b))
                    if akey not in adm_cache:
                        adm_cache[akey] = models.admittance(mass, float(b), dt)
                    for k in stiffness:
                        if k == 0.0 and req.hand_damping == 0.0:
                            continue  # no hand, no loop
                        loop = models.hand_loop(servo, filt, adm_cache[akey], chain, float(k), req.hand_damping)
                        cases.append(
                            LoopCase(
                                "hand guiding",
                                {
                                    "q2_deg": math.degrees(q2),
                                    "direction": float(i + 1),
                                    "inertia": inertia,
                                    "mass": mass,
                                    "damping": float(b),
                                    "hand_stiffness": float(k),
                                    "hand_damping": req.hand_damping,
                                },
                                loop_margins(loop, neutral_modes=1 if k == 0.0 else 0),
                                latency,
                                loop,
                            )
                        )
    return cases


# ---------------------------------------------------------------------- grading


def _describe(case: LoopCase) -> str:
    c = case.case
    if case.loop.startswith("servo"):
        return f"J={c['inertia']:.3f} kg·m², delay {c['delay'] * 1e3:.2f} ms"
    return (
        f"q2={c['q2_deg']:.0f}°, joint-{c['direction']:.0f} direction, M={c['mass']:g} kg, "
        f"B={c['damping']:.0f} N·s/m, K_h={c['hand_stiffness']:.0f} N/m"
    )


def grade(cases: list[LoopCase], gains: Gains) -> list[Row]:
    """One row per loop family and metric: the worst case over the grid against the requirement."""
    req = gains.stability
    rows: list[Row] = []
    for loop in dict.fromkeys(c.loop for c in cases):
        group = [c for c in cases if c.loop == loop]
        pm_req = req.hand_phase_margin_deg if loop == "hand guiding" else req.phase_margin_deg

        def worst(key: str, group: list[LoopCase] = group) -> LoopCase:
            return min(group, key=lambda x: float(getattr(x.margins, key)))

        def dm_ratio(c: LoopCase) -> float:
            need = req.delay_margin_factor * c.latency
            return c.margins.delay_margin / need if need > 0 else math.inf

        unstable = [c for c in group if not c.margins.stable]
        wp = max(group, key=lambda c: c.margins.max_pole)
        rows.append(
            Row(loop, "closed-loop |pole| max", wp.margins.max_pole, 1.0, "", not unstable, _describe(wp), wp.case)
        )
        for key, metric, required, unit in (
            ("gain_margin_db", "gain margin", req.gain_margin_db, "dB"),
            ("phase_margin_deg", "phase margin", pm_req, "deg"),
            ("disk_margin", "disk margin", req.disk_margin, ""),
        ):
            w = worst(key)
            value = float(getattr(w.margins, key))
            ok = value >= required and not unstable
            rows.append(Row(loop, metric, value, required, unit, ok, _describe(w), w.case))
        wd = min(group, key=dm_ratio)
        need = req.delay_margin_factor * wd.latency
        rows.append(
            Row(
                loop,
                "delay margin",
                wd.margins.delay_margin,
                need,
                "s",
                wd.margins.delay_margin >= need and not unstable,
                _describe(wd),
                wd.case,
            )
        )
    return rows


def run_check(
    robot: RobotConfig,
    gains: Gains,
    deploy: Deploy,
    grid: Grid | None = None,
    inputs: dict[str, str] | None = None,
) -> Report:
    """Build and grade every loop; ``inputs`` names the files (for the report and error messages)."""
    t0 = time.perf_counter()
    names = inputs or {}
    check_compatible(robot, gains, names.get("gains", "gains"))
    grid = grid or Grid()
    cases = servo_cases(robot, gains, deploy, grid)
    cases += hand_cases(robot, gains, deploy, grid, names.get("gains", "gains"))
    rows = grade(cases, gains)
    return Report(rows, cases, time.perf_counter() - t0, dict(names))


def worst_cases(report: Report) -> dict[str, LoopCase]:
    """Per loop family, the case with the smallest phase margin (or an unstable one): for plots."""
    out: dict[str, LoopCase] = {}
    for c in report.cases:
        cur = out.get(c.loop)
        key = (c.margins.stable, c.margins.phase_margin_deg)
        if cur is None or key < (cur.margins.stable, cur.margins.phase_margin_deg):
            out[c.loop] = c
    return out
