"""Typed messages between the runtime's parts: controller input, proprioception, motor commands."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from chip_vla import layout
from chip_vla.rotations import RotationError, rot6d_to_matrix
from chip_vla.runtime.errors import ChipRuntimeError


class CommandError(ChipRuntimeError, ValueError):
    """A malformed controller command (wrong length, NaN, undecodable rotation)."""


@dataclass
class ThreePoint:
    """3-point poses in the root (pelvis) frame: positions (3, 3) and rotations (3, 3, 3).

    Row ``i`` is :data:`chip_vla.layout.POINTS` ``[i]`` (head, left_wrist, right_wrist).
    """

    pos: np.ndarray
    rot: np.ndarray

    @classmethod
    def from_vector(cls, v: np.ndarray) -> ThreePoint:
        """From the 27-float pos+rot6d block (action 0:27 / state 29:56)."""
        v = np.asarray(v, dtype=np.float64)
        if v.shape != (27,):
            raise CommandError(f"3-point block must have 27 floats (3 x [pos 3, rot6d 6]), got shape {v.shape}")
        if not np.isfinite(v).all():
            bad = [layout.ACTION_NAMES[i] for i in np.flatnonzero(~np.isfinite(v))]
            raise CommandError(f"3-point targets contain NaN/inf at {bad[:4]}; expected finite values")
        blocks = v.reshape(3, 9)
        try:
            rot = rot6d_to_matrix(blocks[:, 3:9], strict=True)
        except RotationError as e:
            raise CommandError(f"3-point rot6d cannot be decoded: {e}") from e
        return cls(pos=blocks[:, 0:3].copy(), rot=rot)

    def to_vector(self) -> np.ndarray:
        """The 27-float block: per point, position then rot6d (the first two rows of its rotation)."""
        rot6d = np.asarray(self.rot, dtype=np.float64)[:, :2, :].reshape(3, 6)
        return np.concatenate((np.asarray(self.pos, dtype=np.float64), rot6d), axis=1).reshape(27)

    def copy(self) -> ThreePoint:
        return ThreePoint(self.pos.copy(), self.rot.copy())


def blend(prev: ControlInput, cmd: ControlInput, s: float, prev_vec: np.ndarray | None = None,
          cmd_vec: np.ndarray | None = None) -> ControlInput:
    """``cmd`` with its 3-point targets a fraction ``s`` of the way from ``prev``'s (linear in position and
    rot6d, re-orthonormalised); compliance, closure and base commands are ``cmd``'s. ``s >= 1`` is ``cmd``.

    prev_vec / cmd_vec: the targets' 27-float vectors when the caller has them already (one policy step
    blends the same two commands several times)."""
    if s >= 1.0:
        return cmd
    v0 = prev.targets.to_vector() if prev_vec is None else prev_vec
    v1 = cmd.targets.to_vector() if cmd_vec is None else cmd_vec
    v = (1.0 - s) * v0 + s * v1
    return ControlInput(ThreePoint.from_vector(v), cmd.compliance, cmd.hands, cmd.base)


@dataclass
class BaseCommand:
    """Kinematic-planner command in the root frame."""

    vx: float = 0.0  # forward velocity [m/s]
    vy: float = 0.0  # lateral velocity [m/s]
    yaw_rate: float = 0.0  # [rad/s]
    height: float = 0.74  # pelvis height above the floor [m]


@dataclass
class ControlInput:
    """Everything the compliant local controller takes each control step (DESIGN.md contract)."""

    targets: ThreePoint
    compliance: np.ndarray  # (2,) 1/k [m/N] per hand (left, right)
    hands: np.ndarray  # (2,) closure 0..1
    base: BaseCommand = field(default_factory=BaseCommand)

    @classmethod
    def from_action(cls, action: np.ndarray) -> ControlInput:
        """Decode the 35-float action of DESIGN.md."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (layout.ACTION_DIM,):
            raise CommandError(f"action must have {layout.ACTION_DIM} floats, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            bad = [layout.ACTION_NAMES[i] for i in np.flatnonzero(~np.isfinite(a))]
            raise CommandError(f"action contains NaN/inf at {bad[:4]}; expected finite values")
        b = a[layout.ACTION_BASE]
        return cls(targets=ThreePoint.from_vector(a[layout.ACTION_POSES]),
                   compliance=a[layout.ACTION_COMPLIANCE].copy(), hands=a[layout.ACTION_HANDS].copy(),
                   base=BaseCommand(float(b[0]), float(b[1]), float(b[2]), float(b[3])))

    def to_action(self) -> np.ndarray:
        return np.concatenate([self.targets.to_vector(), self.compliance, self.hands,
                               [self.base.vx, self.base.vy, self.base.yaw_rate, self.base.height]])


@dataclass
class Proprio:
    """Proprioception (what the G1's low-level state gives, plus a base pose estimate)."""

    q: np.ndarray  # (29,) joint positions [rad]
    dq: np.ndarray  # (29,) joint velocities [rad/s]
    base_pos: np.ndarray  # (3,) pelvis position in the world [m] (estimate on the robot)
    base_quat: np.ndarray  # (4,) pelvis orientation wxyz (IMU)
    base_linvel: np.ndarray  # (3,) pelvis linear velocity, world [m/s]
    base_angvel: np.ndarray  # (3,) pelvis angular velocity, body frame [rad/s] (gyro)
    time: float = 0.0  # [s]


@dataclass
class MotorCommand:
    """Per-motor command, Unitree LowCmd semantics: tau = kp (q - q_m) + kd (dq - dq_m) + tau_ff.

    ``coupling`` optionally adds joint-coupled stiffness and damping ``C (q - q_m) + E (dq - dq_m)``
    (zero diagonals) that the backend evaluates at its own rate (every physics step in the sim, the
    500 Hz thread on the robot): the off-diagonal part of a task-space impedance linearised at the
    control step.
    """

    q: np.ndarray  # (29,)
    dq: np.ndarray  # (29,)
    kp: np.ndarray  # (29,)
    kd: np.ndarray  # (29,)
    tau: np.ndarray  # (29,)
    coupling: list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None  # [(joints (n,), C, E (n, n))]

    @classmethod
    def zeros(cls, n: int = layout.NUM_JOINTS) -> MotorCommand:
        z = np.zeros(n)
        return cls(z.copy(), z.copy(), z.copy(), z.copy(), z.copy())

    @classmethod
    def damping(cls, q: np.ndarray, kd: float | np.ndarray = 2.0) -> MotorCommand:
        """The safe mode: no stiffness, joint damping only."""
        n = len(q)
        return cls(np.asarray(q, float).copy(), np.zeros(n), np.zeros(n), np.full(n, kd, float) * np.ones(n),
                   np.zeros(n))
