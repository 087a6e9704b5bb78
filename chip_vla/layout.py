"""The shared vector layouts of chip_vla: the 35-float action and the 58-float state.

This module is the single source of the feature names and slices of DESIGN.md
("Action vector", "State vector"). Every part of the pipeline (data, model, runtime)
imports the slices from here; nothing else spells them out.

Rotations use the 6D representation of Isaac-GR00T / pytorch3d ``matrix_to_rotation_6d``:
the first two **rows** of the rotation matrix, ``(r00 r01 r02 r10 r11 r12)``; see
:mod:`chip_vla.rotations` for the conversions.
"""

from __future__ import annotations

from dataclasses import dataclass

# ----------------------------------------------------------------------------- points
POINTS: tuple[str, ...] = ("head", "left_wrist", "right_wrist")
"""The three tracked points, in action/state order."""

HANDS: tuple[str, ...] = ("left", "right")

# G1 actuator order (29), as in the model built by chip_vla.runtime.g1 and Unitree's motor order.
JOINT_NAMES: tuple[str, ...] = (
    "left_hip_pitch_joint",
    "left_hip_roll_joint",
    "left_hip_yaw_joint",
    "left_knee_joint",
    "left_ankle_pitch_joint",
    "left_ankle_roll_joint",
    "right_hip_pitch_joint",
    "right_hip_roll_joint",
    "right_hip_yaw_joint",
    "right_knee_joint",
    "right_ankle_pitch_joint",
    "right_ankle_roll_joint",
    "waist_yaw_joint",
    "waist_roll_joint",
    "waist_pitch_joint",
    "left_shoulder_pitch_joint",
    "left_shoulder_roll_joint",
    "left_shoulder_yaw_joint",
    "left_elbow_joint",
    "left_wrist_roll_joint",
    "left_wrist_pitch_joint",
    "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint",
    "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint",
    "right_elbow_joint",
    "right_wrist_roll_joint",
    "right_wrist_pitch_joint",
    "right_wrist_yaw_joint",
)
NUM_JOINTS = len(JOINT_NAMES)

POSE_DIM = 9  # pos (3) + rot6d (6)
ACTION_DIM = 35
STATE_DIM = 58

# Physical range of the compliance command 1/k [m/N] (0 = stiffest bounded mode).
COMPLIANCE_MIN = 0.0
COMPLIANCE_MAX = 0.05


def _pose_names(point: str) -> list[str]:
    return [f"{point}.pos.{a}" for a in "xyz"] + [f"{point}.rot6d.{i}" for i in range(6)]


@dataclass(frozen=True)
class Field:
    """A named slice of a flat vector."""

    name: str
    start: int
    stop: int

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)

    @property
    def size(self) -> int:
        return self.stop - self.start


# ----------------------------------------------------------------------------- action (35)
def _pose_fields(offset: int) -> tuple[Field, ...]:
    """``<point>.pos`` (3) and ``<point>.rot6d`` (6) of each of :data:`POINTS`, in order, from ``offset``:
    head 0:3 / 3:9, left_wrist 9:12 / 12:18, right_wrist 18:21 / 21:27 (plus ``offset``)."""
    out: list[Field] = []
    for i, p in enumerate(POINTS):
        o = offset + POSE_DIM * i
        out += [Field(f"{p}.pos", o, o + 3), Field(f"{p}.rot6d", o + 3, o + POSE_DIM)]
    return tuple(out)


ACTION_FIELDS: tuple[Field, ...] = (
    *_pose_fields(0),  # 0:27, the 3-point targets
    Field("left.compliance", 27, 28),
    Field("right.compliance", 28, 29),
    Field("left.hand", 29, 30),
    Field("right.hand", 30, 31),
    Field("base.vx", 31, 32),
    Field("base.vy", 32, 33),
    Field("base.yaw_rate", 33, 34),
    Field("base.height", 34, 35),
)
ACTION = {f.name: f.slice for f in ACTION_FIELDS}

ACTION_POSES = slice(0, 27)
"""The 3-point targets (head, left wrist, right wrist), each pos(3)+rot6d(6)."""
ACTION_COMPLIANCE = slice(27, 29)
ACTION_HANDS = slice(29, 31)
ACTION_BASE = slice(31, 35)

ACTION_NAMES: tuple[str, ...] = tuple(
    [n for p in POINTS for n in _pose_names(p)]
    + ["left.compliance", "right.compliance", "left.hand", "right.hand"]
    + ["base.vx", "base.vy", "base.yaw_rate", "base.height"]
)

# ----------------------------------------------------------------------------- state (58)
STATE_FIELDS: tuple[Field, ...] = (
    Field("joints", 0, 29),
    *_pose_fields(29),  # 29:56, the measured 3-point poses
    Field("left.grasp", 56, 57),
    Field("right.grasp", 57, 58),
)
STATE = {f.name: f.slice for f in STATE_FIELDS}
STATE_JOINTS = slice(0, 29)
STATE_POSES = slice(29, 56)
STATE_GRASP = slice(56, 58)

STATE_NAMES: tuple[str, ...] = tuple(
    [f"joint.{j.removesuffix('_joint')}" for j in JOINT_NAMES]
    + [n for p in POINTS for n in _pose_names(p)]
    + ["left.grasp", "right.grasp"]
)


def pose_slice(point: str, offset: int = 0) -> slice:
    """Slice of the pos+rot6d block of ``point`` in a vector whose poses start at ``offset``."""
    if point not in POINTS:
        raise KeyError(f"unknown point {point!r}; points are: {', '.join(POINTS)}")
    i = POINTS.index(point)
    return slice(offset + POSE_DIM * i, offset + POSE_DIM * (i + 1))


def _check() -> None:
    for fields, dim, names in ((ACTION_FIELDS, ACTION_DIM, ACTION_NAMES), (STATE_FIELDS, STATE_DIM, STATE_NAMES)):
        pos = 0
        for f in fields:
            if f.start != pos:
                raise RuntimeError(f"layout gap before {f.name}")
            pos = f.stop
        if pos != dim or len(names) != dim:
            raise RuntimeError(f"layout size {pos}/{len(names)} != {dim}")


_check()
