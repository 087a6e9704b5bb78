"""SONIC/CHIP conventions for a learned G1 whole-body policy: joint orders, motor constants, observation layout.

Sources (public): NVlabs GR00T-WholeBodyControl ``gear_sonic`` — its G1 robot config
(``gear_sonic/envs/manager_env/robots/g1.py``: articulation body order, ``G1_ISAACLAB_TO_MUJOCO_DOF``,
actuator groups, ``G1_MODEL_12_ACTION_SCALE = 0.25 * effort / stiffness``) and its ONNX deployment
notes (decoder observation ``his_*_10frame_step1`` terms, oldest frame first; action in IsaacLab
order, ``q_target = default + scale * a``). Indices and constants are stated here as data; the
IsaacLab <-> MuJoCo permutation is derived from the joint names, and the tests check it against
SONIC's published integer arrays.

**MuJoCo order** is :data:`chip_vla.layout.JOINT_NAMES` (= Unitree motor order 0..28). **IsaacLab
order** is the breadth-first order of the articulation (left/right/waist interleaved per level).
``values_mujoco = values_isaaclab[ISAACLAB_TO_MUJOCO]`` and ``values_isaaclab = values_mujoco[MUJOCO_TO_ISAACLAB]``.

Note: SONIC's G1 actuator groups give ``hip_pitch`` the 7520-22 motor (139 N m); mjlab's G1 (the
chip_vla sim) gives it the 7520-14 (88 N m). A SONIC policy is run with SONIC's gains and scale
(what it was trained with); the sim's motors clip at mjlab's effort limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from chip_vla.layout import JOINT_NAMES
from chip_vla.runtime.errors import ChipRuntimeError

ISAACLAB_JOINT_NAMES: tuple[str, ...] = tuple(f"{n}_joint" for n in (
    "left_hip_pitch", "right_hip_pitch", "waist_yaw",
    "left_hip_roll", "right_hip_roll", "waist_roll",
    "left_hip_yaw", "right_hip_yaw", "waist_pitch",
    "left_knee", "right_knee", "left_shoulder_pitch", "right_shoulder_pitch",
    "left_ankle_pitch", "right_ankle_pitch", "left_shoulder_roll", "right_shoulder_roll",
    "left_ankle_roll", "right_ankle_roll", "left_shoulder_yaw", "right_shoulder_yaw",
    "left_elbow", "right_elbow", "left_wrist_roll", "right_wrist_roll",
    "left_wrist_pitch", "right_wrist_pitch", "left_wrist_yaw", "right_wrist_yaw",
))


class LayoutError(ChipRuntimeError, ValueError):
    """An inconsistent joint order or observation layout."""


def order_maps(isaaclab_names: tuple[str, ...] = ISAACLAB_JOINT_NAMES) -> tuple[np.ndarray, np.ndarray]:
    """(isaaclab_to_mujoco, mujoco_to_isaaclab) index arrays, by joint name."""
    if sorted(isaaclab_names) != sorted(JOINT_NAMES):
        missing = sorted(set(JOINT_NAMES) - set(isaaclab_names))
        extra = sorted(set(isaaclab_names) - set(JOINT_NAMES))
        raise LayoutError(f"IsaacLab joint list must name the 29 G1 joints once each; missing {missing}, extra {extra}")
    i2m = np.array([isaaclab_names.index(j) for j in JOINT_NAMES])
    m2i = np.array([JOINT_NAMES.index(j) for j in isaaclab_names])
    return i2m, m2i


# ----------------------------------------------------------------------------- SONIC motor constants
NATURAL_FREQ = 10.0 * 2.0 * math.pi  # [rad/s]
DAMPING_RATIO = 2.0
ARMATURE = {"5020": 0.003609725, "7520_14": 0.010177520, "7520_22": 0.025101925, "4010": 0.00425}

# joint-name suffix -> (motor, multiplier of armature/stiffness/damping, effort limit [N m]) of SONIC's G1 config
_SONIC_ACTUATORS: dict[str, tuple[str, float, float]] = {
    "hip_pitch_joint": ("7520_22", 1.0, 139.0),
    "hip_roll_joint": ("7520_22", 1.0, 139.0),
    "hip_yaw_joint": ("7520_14", 1.0, 88.0),
    "knee_joint": ("7520_22", 1.0, 139.0),
    "ankle_pitch_joint": ("5020", 2.0, 50.0),
    "ankle_roll_joint": ("5020", 2.0, 50.0),
    "waist_yaw_joint": ("7520_14", 1.0, 88.0),
    "waist_roll_joint": ("5020", 2.0, 50.0),
    "waist_pitch_joint": ("5020", 2.0, 50.0),
    "shoulder_pitch_joint": ("5020", 1.0, 25.0),
    "shoulder_roll_joint": ("5020", 1.0, 25.0),
    "shoulder_yaw_joint": ("5020", 1.0, 25.0),
    "elbow_joint": ("5020", 1.0, 25.0),
    "wrist_roll_joint": ("5020", 1.0, 25.0),
    "wrist_pitch_joint": ("4010", 1.0, 5.0),
    "wrist_yaw_joint": ("4010", 1.0, 5.0),
}


@dataclass(frozen=True)
class JointGains:
    """Per-joint constants in MuJoCo order (29 each)."""

    kp: np.ndarray  # stiffness = armature * omega^2 [N m/rad]
    kd: np.ndarray  # damping = 2 * zeta * armature * omega [N m s/rad]
    effort: np.ndarray  # [N m]
    action_scale: np.ndarray  # 0.25 * effort / kp [rad per unit action]


def sonic_gains() -> JointGains:
    kp, kd, eff = [], [], []
    for j in JOINT_NAMES:
        keys = [k for k in _SONIC_ACTUATORS if j.endswith(k)]
        if len(keys) != 1:
            raise LayoutError(f"joint {j!r} matches SONIC actuator groups {keys}; expected exactly one")
        motor, mult, effort = _SONIC_ACTUATORS[keys[0]]
        arm = mult * ARMATURE[motor]
        kp.append(arm * NATURAL_FREQ**2)
        kd.append(2.0 * DAMPING_RATIO * arm * NATURAL_FREQ)
        eff.append(effort)
    kp_a, eff_a = np.array(kp), np.array(eff)
    return JointGains(kp_a, np.array(kd), eff_a, 0.25 * eff_a / kp_a)


# SONIC's default standing pose (MuJoCo order) [rad]
SONIC_DEFAULT_JOINT_POS: tuple[float, ...] = (
    -0.312, 0.0, 0.0, 0.669, -0.363, 0.0,
    -0.312, 0.0, 0.0, 0.669, -0.363, 0.0,
    0.0, 0.0, 0.0,
    0.2, 0.2, 0.0, 0.6, 0.0, 0.0, 0.0,
    0.2, -0.2, 0.0, 0.6, 0.0, 0.0, 0.0,
)


# ----------------------------------------------------------------------------- observation layout
@dataclass(frozen=True)
class ObsTerm:
    name: str
    size: int
    meaning: str


HISTORY = 10  # frames of each his_* term (50 Hz, oldest first)

SONIC_3POINT_TERMS: tuple[ObsTerm, ...] = (
    ObsTerm("vr_3point_local_target", 9, "[left_wrist, right_wrist, head] positions in the pelvis frame [m]"),
    ObsTerm("vr_3point_local_orn_target", 12, "the same three orientations as quaternions (w, x, y, z), w >= 0"),
    ObsTerm("compliance", 2, "[left, right] 1/k x 10 (1/k clamped to [0, 0.05] m/N -> [0, 0.5])"),
    ObsTerm("base_command", 4, "vx, vy [m/s], yaw_rate [rad/s], pelvis height [m] (root frame)"),
    ObsTerm("his_base_angular_velocity_10frame_step1", 3 * HISTORY, "pelvis angular velocity, body frame [rad/s]"),
    ObsTerm("his_body_joint_positions_10frame_step1", 29 * HISTORY, "joint positions - default, IsaacLab order [rad]"),
    ObsTerm("his_body_joint_velocities_10frame_step1", 29 * HISTORY, "joint velocities, IsaacLab order [rad/s]"),
    ObsTerm("his_last_actions_10frame_step1", 29 * HISTORY, "previous raw policy outputs, IsaacLab order"),
    ObsTerm("his_gravity_dir_10frame_step1", 3 * HISTORY, "unit gravity direction in the pelvis frame"),
)


@dataclass(frozen=True)
class ObsLayout:
    terms: tuple[ObsTerm, ...] = SONIC_3POINT_TERMS

    @property
    def size(self) -> int:
        return sum(t.size for t in self.terms)

    def offsets(self) -> dict[str, slice]:
        out, at = {}, 0
        for t in self.terms:
            out[t.name] = slice(at, at + t.size)
            at += t.size
        return out

    def describe(self) -> str:
        """The layout as a table (offset, size, name, meaning) for errors and docs."""
        rows = [f"{s.start:4d} {t.size:4d}  {t.name}: {t.meaning}" for t, s in zip(self.terms, self.offsets().values(),
                                                                                    strict=True)]
        return "\n".join(rows + [f"total {self.size}"])
