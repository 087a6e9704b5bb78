"""Configuration and per-step diagnostics of the model-based compliant controller.

Units: stiffness [N/m] (rotational [N m/rad]), damping [N s/m] ([N m s/rad]), positions in the root
(pelvis) frame [m], compliance ``1/k`` [m/N].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from chip_vla.layout import COMPLIANCE_MAX, COMPLIANCE_MIN
from chip_vla.runtime.control.kinematics import IKConfig
from chip_vla.runtime.control.locomotion import PlannerConfig, PlannerOutput

IMPLS = ("compiled", "python")


@dataclass(frozen=True)
class ReachEnvelope:
    """Box (root frame) and radius from the shoulder that wrist targets are saturated to."""

    lo: tuple[float, float, float] = (-0.15, -0.70, -0.45)
    hi: tuple[float, float, float] = (0.70, 0.70, 0.70)
    max_reach: float = 0.52  # from the shoulder pitch joint [m]
    head_lo: tuple[float, float, float] = (-0.25, -0.30, 0.15)
    head_hi: tuple[float, float, float] = (0.30, 0.30, 0.60)


@dataclass(frozen=True)
class ImpedanceConfig:
    """Wrist impedance."""

    k_max: float = 4000.0  # stiffest translational stiffness (1/k = 0) [N/m]
    k_min: float = 1.0 / COMPLIANCE_MAX  # softest, at 1/k = 0.05 [N/m]
    k_rot: float = 25.0  # rotational stiffness [N m/rad]
    max_force: float = 40.0  # spring force bound [N] (the arm motors saturate beyond ~this)
    zeta: float = 0.9  # damping ratio of the translational spring
    rot_damping: float = 0.6  # [N m s/rad]
    eff_mass: float = 1.2  # effective hand mass for the damping law [kg]
    min_joint_damping: float = 0.3  # [N m s/rad] null-space (elbow swivel) damping
    null_stiffness: float = 6.0  # null-space posture stiffness [N m/rad]
    unidirectional: bool = False  # compliant only along `axis` (hand frame), stiff across
    # hand-frame axis of the compliant direction: 3 numbers (both hands) or 6 (left hand's, then right hand's)
    axis: tuple[float, ...] = (0.0, 0.0, 1.0)
    damper_alpha: tuple[float, float] = (0.0, 0.0)  # target damper alpha per hand (0 = off)
    cross_stiffness: float = 0.0  # unidirectional: stiffness across the compliant axis [N/m] (0: k_max)


@dataclass(frozen=True)
class ControllerConfig:
    """Model-based compliant controller."""

    control_dt: float = 0.01  # control period [s] (physics steps in between; the arm coupling runs every step)
    impedance: ImpedanceConfig = field(default_factory=ImpedanceConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    reach: ReachEnvelope = field(default_factory=ReachEnvelope)
    waist_kp: float = 600.0  # [N m/rad]
    waist_kd: float = 12.0
    # leg PD gains per joint (hip pitch, roll, yaw, knee, ankle pitch, ankle roll) [N m/rad], [N m s/rad];
    # the ankles must be stiffer than the inverted pendulum (m g l ~ 240 N m/rad for both feet).
    leg_kp: tuple[float, ...] = (300.0, 300.0, 200.0, 350.0, 300.0, 150.0)
    leg_kd: tuple[float, ...] = (6.0, 6.0, 4.0, 8.0, 5.0, 3.0)
    ff_accel: bool = True  # feed-forward M * qdd_ref of the reference motion
    accel_filter: float = 0.3  # low-pass factor on qdd_ref (0..1, 1 = none)
    # "compiled": the step's stages as numba kernels calling MuJoCo's C functions (runtime/control/compiled.py);
    # "python": the numpy reference implementation (the oracle the parity tests compare against)
    impl: str = "compiled"

    def __post_init__(self) -> None:
        if not 0.001 <= self.control_dt <= 0.05:
            raise ValueError(f"ControllerConfig.control_dt must be in [0.001, 0.05] s, got {self.control_dt}")
        if self.impl not in IMPLS:
            raise ValueError(f"ControllerConfig.impl must be one of {IMPLS}, got {self.impl!r}")


@dataclass
class ControllerDiagnostics:
    """What the last step did (for logs, tests and the sim's assist); fresh arrays every step."""

    q_ref: np.ndarray
    wrist_target_r: np.ndarray  # (2, 3) wrist targets after saturation/damper
    stiffness: np.ndarray  # (2,) translational stiffness used [N/m]
    saturated: np.ndarray  # (29,) bool: command beyond the motor effort limit
    target_clipped: np.ndarray  # (3,) bool: target saturated to the envelope
    planner: PlannerOutput | None = None
    warnings: list[str] = field(default_factory=list)


def clamp_compliance(c: np.ndarray) -> tuple[np.ndarray, bool]:
    """1/k clamped to [COMPLIANCE_MIN, COMPLIANCE_MAX] m/N, and whether that changed it by more than rounding."""
    c = np.asarray(c, float)
    out = np.minimum(np.maximum(c, COMPLIANCE_MIN), COMPLIANCE_MAX)
    # float32 policies and interpolation give 0.05 + 1e-9: rounding, not a command out of range to warn about
    return out, bool((np.abs(out - c) > 1e-6).any())
