"""Serial planar arm: configuration, kinematics, dexterity and (2-link) rigid-body dynamics.

Conventions: joint angles ``q`` [rad] are relative (joint i measured from link i-1), the
tool point is the end of the last link, positions are in the base frame [m].

Dexterity. The paper defines ``kappa = sqrt(lambda_min / lambda_max)`` of "the Jacobian".
The eigenvalues of a 2-link ``J`` are complex over most of the workspace, so ``lambda`` is read
as the eigenvalues of ``J J^T``; then ``kappa = sigma_min / sigma_max`` (the inverse condition
number of ``J``), 0 at a singularity and 1 at an isotropic configuration. For a 2-link arm it
depends on ``q2`` only (and the link lengths).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from contracts.fields import Finite, NonNeg, Pos, Strict
from services.common.config import DEPLOY_DIR, load_model

#: The simulated plants' default start pose [rad] (the FMU plant and the board emulator).
START_POSE: tuple[float, float] = (0.0, 1.2)

FloatArray = NDArray[np.float64]

DEFAULT_ROBOT = DEPLOY_DIR / "robots" / "fum_scara.yaml"


class LinkConfig(Strict):
    """One rigid link: length [m], mass [kg], COM distance from its joint [m], inertia [kg*m^2]."""

    length: Pos
    mass: Pos
    com: NonNeg
    inertia: NonNeg


class GearCompliance(Strict):
    """Torsional compliance of a gear, joint side: stiffness [N*m/rad] and damping [N*m*s/rad].

    Given, the joint is a two-mass system (rotor and link coupled through the gear) with the
    encoder on the motor side; absent, the joint is rigid.
    """

    stiffness: Pos
    damping: NonNeg


class MotorConfig(Strict):
    """Motor and gear: rotor inertia [kg*m^2, motor side], gear ratio, joint-side torque limit [N*m],
    holding brake's slip torque [N*m, joint side].

    ``gear``: optional gear compliance (the stability check models it; the FMU simulates it).
    """

    rotor_inertia: NonNeg
    gear_ratio: Pos
    torque_max: Pos
    encoder_counts_per_rev: Annotated[int, Field(gt=0)]
    gear: GearCompliance | None = None
    brake_torque: NonNeg = 0.0  # N*m, joint side: the holding brake's slip torque (0: no brake)


class FrictionConfig(Strict):
    """Joint-side friction: viscous [N*m*s/rad] and Coulomb [N*m]."""

    viscous: NonNeg
    coulomb: NonNeg


class JointConfig(Strict):
    """A revolute joint: range and critical zone [deg], end stop offset past the range [deg]."""

    range_deg: tuple[Finite, Finite]
    critical_deg: tuple[Finite, Finite]
    end_stop_offset_deg: NonNeg
    motor: MotorConfig
    friction: FrictionConfig

    @model_validator(mode="after")
    def _ordered(self) -> JointConfig:
        lo, hi = self.range_deg
        clo, chi = self.critical_deg
        if not lo < hi:
            raise ValueError(f"range_deg must be [low, high] with low < high, got {list(self.range_deg)}")
        if not lo < clo < chi < hi:
            raise ValueError(
                f"critical_deg {list(self.critical_deg)} must lie strictly inside range_deg {list(self.range_deg)}"
            )
        return self


class EndStopConfig(Strict):
    """Hard end stop modelled as a spring [N*m/rad] and damper [N*m*s/rad]."""

    stiffness: Pos
    damping: NonNeg


class BrakeConfig(Strict):
    """Holding brakes, engaged: a spring [N*m/rad] and damper [N*m*s/rad] about the pose where
    they caught the arm, slipping at each joint's ``motor.brake_torque``."""

    stiffness: Pos = 1.0e5
    damping: NonNeg = 200.0


class ForceSensorConfig(Strict):
    """2-axis force sensor in the tool frame: range [N], noise std [N], bias [N]."""

    range: Pos
    noise_std: NonNeg
    bias: tuple[Finite, Finite]


class HandConfig(Strict):
    """The operator's hand: spring [N/m] and damper [N*s/m] between anchor and tool point."""

    stiffness: NonNeg
    damping: NonNeg


class BoardCalibration(Strict):
    """The robot board's calibration: its integer counts <-> SI units (see docs/board-protocol.md).

    Counts per motor revolution and gear ratios are ``joints[i].motor``'s; here per joint:
    encoder direction (+1/-1) and the count reading at q = 0; the DAC torque scale
    [N*m joint side per count] and its limit [counts]; the force sensor's calibration
    matrix [N per ADC count] (F = force_matrix @ (adc - force_offset_counts)) and its ADC
    limit [counts].
    """

    encoder_sign: list[Literal[-1, 1]] = Field(min_length=1)
    encoder_offset_counts: list[int] = Field(min_length=1)
    dac_scale: list[Pos] = Field(min_length=1)
    dac_max_counts: Annotated[int, Field(gt=0, le=32767)] = 32767
    force_matrix: tuple[tuple[Finite, Finite], tuple[Finite, Finite]]
    force_offset_counts: tuple[int, int] = (0, 0)
    adc_max_counts: Annotated[int, Field(gt=0, le=2**31 - 1)] = 32767

    @model_validator(mode="after")
    def _consistent(self) -> BoardCalibration:
        n = {len(self.encoder_sign), len(self.encoder_offset_counts), len(self.dac_scale)}
        if len(n) != 1:
            raise ValueError("encoder_sign, encoder_offset_counts and dac_scale must have one entry per joint")
        (a, b), (c, d) = self.force_matrix
        if abs(a * d - b * c) <= 1e-300:
            raise ValueError("force_matrix must be invertible")
        return self


class RobotConfig(Strict):
    """Everything about the robot that the services, the FMU and the stability check share."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_\-]+$")]
    links: list[LinkConfig] = Field(min_length=2)
    joints: list[JointConfig] = Field(min_length=2)
    end_stop: EndStopConfig
    brake: BrakeConfig = BrakeConfig()
    friction_smoothing_velocity: Pos
    force_sensor: ForceSensorConfig
    hand: HandConfig
    board: BoardCalibration | None = None  # the real robot's board (plant: board)

    @model_validator(mode="after")
    def _same_dof(self) -> RobotConfig:
        if len(self.links) != len(self.joints):
            raise ValueError(f"links has {len(self.links)} entries but joints has {len(self.joints)}")
        return self

    @model_validator(mode="after")
    def _board_dof(self) -> RobotConfig:
        if self.board is not None and len(self.board.encoder_sign) != len(self.joints):
            n = len(self.board.encoder_sign)
            raise ValueError(f"board calibration has {n} joints, the robot {len(self.joints)}")
        return self

    @property
    def dof(self) -> int:
        """Number of joints."""
        return len(self.joints)


def load_robot(path: Path | str = DEFAULT_ROBOT) -> RobotConfig:
    """Load and validate a robot YAML file (errors name the file and the field)."""
    return load_model(path, RobotConfig)


class PlanarArm:
    """Kinematics and dynamics of a serial planar arm built from a :class:`RobotConfig`.

    FK, Jacobian and dexterity work for any number of links; the analytic IK and the
    dynamics are for the 2-link case (the FUM SCARA).
    """

    def __init__(self, config: RobotConfig) -> None:
        self.config = config
        self.lengths: tuple[float, ...] = tuple(link.length for link in config.links)
        self.dof = config.dof
        self.q_min = np.radians([j.range_deg[0] for j in config.joints])
        self.q_max = np.radians([j.range_deg[1] for j in config.joints])
        self.q_crit_min = np.radians([j.critical_deg[0] for j in config.joints])
        self.q_crit_max = np.radians([j.critical_deg[1] for j in config.joints])

    # ------------------------------------------------------------------ kinematics
    def fk(self, q: FloatArray) -> FloatArray:
        """Tool-point position [m], shape (2,), for joint angles ``q`` [rad], shape (n,)."""
        phi = np.cumsum(q)
        lengths = np.asarray(self.lengths)
        return np.array([np.dot(lengths, np.cos(phi)), np.dot(lengths, np.sin(phi))])

    def jacobian(self, q: FloatArray) -> FloatArray:
        """Tool-point Jacobian d(x, y)/dq [m/rad], shape (2, n)."""
        phi = np.cumsum(q)
        lengths = np.asarray(self.lengths)
        # column i: sum over links k >= i of L_k * (-sin phi_k, cos phi_k)
        cx = np.cumsum((-lengths * np.sin(phi))[::-1])[::-1]
        cy = np.cumsum((lengths * np.cos(phi))[::-1])[::-1]
        return np.vstack([cx, cy])

    def kappa(self, q: FloatArray) -> float:
        """Dexterity ``sigma_min / sigma_max`` of the Jacobian (0 singular .. 1 isotropic)."""
        s = np.linalg.svd(self.jacobian(q), compute_uv=False)
        return float(s[-1] / s[0]) if s[0] > 0 else 0.0

    def ik(self, x: FloatArray, elbow: float = 1.0) -> FloatArray:
        """Analytic 2-link inverse kinematics on the elbow branch ``sign(q2) = sign(elbow)``.

        Points out of reach are projected onto the reachable annulus (``cos q2`` clipped to
        [-1, 1]), so the result is always finite. Returns ``q`` [rad], shape (2,).
        """
        if self.dof != 2:
            raise NotImplementedError("analytic IK is for 2-link arms")
        q1, q2 = ik2(float(x[0]), float(x[1]), self.lengths[0], self.lengths[1], elbow)
        return np.array([q1, q2])

    def q2_at_kappa(self, kappa: float) -> float:
        """Smallest |q2| [rad] at which a 2-link arm has dexterity ``kappa`` (monotone in [0, 90 deg])."""
        if self.dof != 2:
            raise NotImplementedError("kappa inversion is for 2-link arms")
        lo, hi = 0.0, math.pi / 2
        l1, l2 = self.lengths[0], self.lengths[1]
        if kappa >= kappa2(hi, l1, l2):
            return hi
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if kappa2(mid, l1, l2) < kappa:
                lo = mid
            else:
                hi = mid
        return hi

    # ------------------------------------------------------------------ dynamics (2-link)
    def reflected_inertia(self) -> FloatArray:
        """Rotor inertia seen at each joint, ``J_m N^2`` [kg*m^2], shape (n,)."""
        return np.array([j.motor.rotor_inertia * j.motor.gear_ratio**2 for j in self.config.joints])

    def mass_matrix(self, q: FloatArray, include_rotor: bool = True) -> FloatArray:
        """Joint-space inertia M(q) [kg*m^2], shape (2, 2), optionally with reflected rotor inertia."""
        a1, a2, a3 = self._inertia_params()
        c2 = math.cos(float(q[1]))
        m11 = a1 + 2.0 * a2 * c2
        m12 = a3 + a2 * c2
        m = np.array([[m11, m12], [m12, a3]])
        if include_rotor:
            m += np.diag(self.reflected_inertia())
        return m

    def coriolis(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        """Coriolis and centrifugal torques C(q, qd) qd [N*m], shape (2,)."""
        _, a2, _ = self._inertia_params()
        h = a2 * math.sin(float(q[1]))
        return np.array([-h * (2.0 * qd[0] * qd[1] + qd[1] ** 2), h * qd[0] ** 2])

    def _inertia_params(self) -> tuple[float, float, float]:
        if self.dof != 2:
            raise NotImplementedError("the rigid-body model is for 2-link arms")
        l1 = self.config.links[0]
        l2 = self.config.links[1]
        a1 = l1.inertia + l1.mass * l1.com**2 + l2.inertia + l2.mass * (l1.length**2 + l2.com**2)
        a2 = l2.mass * l1.length * l2.com
        a3 = l2.inertia + l2.mass * l2.com**2
        return a1, a2, a3

    def max_link_inertia(self) -> FloatArray:
        """Worst case of M_ii(q) over the joint ranges (no rotor) [kg*m^2], shape (n,)."""
        q2 = np.linspace(self.q_min[1], self.q_max[1], 721)
        diag = np.array([np.diag(self.mass_matrix(np.array([0.0, a]), include_rotor=False)) for a in q2])
        return np.asarray(diag.max(axis=0))


# ---------------------------------------------------------------------- scalar 2-link helpers
# The 1 kHz cores call these with plain floats: on 2x2 problems numpy's per-call overhead
# (~1 us) dominates, and scalar math is several times faster (see bench/cores.py).


def fk2(q1: float, q2: float, l1: float, l2: float) -> tuple[float, float]:
    """2-link tool-point position [m] for joint angles [rad]."""
    p = q1 + q2
    return l1 * math.cos(q1) + l2 * math.cos(p), l1 * math.sin(q1) + l2 * math.sin(p)


def jac2(q1: float, q2: float, l1: float, l2: float) -> tuple[float, float, float, float]:
    """2-link Jacobian entries (j11, j12, j21, j22) [m/rad]."""
    p = q1 + q2
    s12, c12 = l2 * math.sin(p), l2 * math.cos(p)
    return -l1 * math.sin(q1) - s12, -s12, l1 * math.cos(q1) + c12, c12


def kappa2(q2: float, l1: float, l2: float) -> float:
    """Dexterity sigma_min/sigma_max of a 2-link arm; depends on q2 only.

    With J evaluated at q1 = 0: |J|_F^2 = l1^2 + 2 l2^2 + 2 l1 l2 cos q2, |det J| = l1 l2 |sin q2|.
    """
    f = l1 * l1 + 2.0 * l2 * l2 + 2.0 * l1 * l2 * math.cos(q2)
    d = l1 * l2 * abs(math.sin(q2))
    smax2 = 0.5 * (f + math.sqrt(max(f * f - 4.0 * d * d, 0.0)))
    return math.sqrt(d * d / (smax2 * smax2)) if smax2 > 0.0 else 0.0


def kappa_of(j11: float, j12: float, j21: float, j22: float) -> float:
    """sigma_min/sigma_max of a 2x2 matrix, from its Frobenius norm and determinant."""
    f = j11 * j11 + j12 * j12 + j21 * j21 + j22 * j22
    d = abs(j11 * j22 - j12 * j21)
    disc = math.sqrt(max(f * f - 4.0 * d * d, 0.0))
    smax2 = 0.5 * (f + disc)
    if smax2 <= 0.0:
        return 0.0
    smin2 = d * d / smax2
    return math.sqrt(smin2 / smax2)


def ik2(x: float, y: float, l1: float, l2: float, elbow: float) -> tuple[float, float]:
    """Analytic 2-link IK on the branch sign(q2) = sign(elbow); out-of-reach points are projected."""
    c2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    c2 = min(1.0, max(-1.0, c2))
    s2 = math.sqrt(1.0 - c2 * c2)
    if elbow < 0:
        s2 = -s2
    q2 = math.atan2(s2, c2)
    q1 = math.atan2(y, x) - math.atan2(l2 * s2, l1 + l2 * c2)
    q1 = math.atan2(math.sin(q1), math.cos(q1))
    return q1, q2
