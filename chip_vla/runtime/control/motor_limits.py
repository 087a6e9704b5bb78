"""Joint and torque limits of the G1 and the per-tick evaluation of a :class:`MotorCommand` against the state.

:func:`evaluate_command` is what the robot backend's 500 Hz thread runs on the newest ``q, dq``:
the command's ``coupling`` blocks as feed-forward torque, the joint-range clamp of the targets and
the clamp of the predicted motor torque to the effort limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chip_vla.layout import JOINT_NAMES
from chip_vla.runtime.control.types import MotorCommand

# Joint range [rad] and motor effort limit [N m] of the G1 29-DoF (mjlab's MJCF and actuator constants,
# JOINT_NAMES order); tests/test_robot_loopback.py checks them against the compiled model.
G1_JOINT_RANGE: tuple[tuple[float, float], ...] = (
    (-2.5307, 2.8798), (-0.5236, 2.9671), (-2.7576, 2.7576), (-0.087267, 2.8798), (-0.87267, 0.5236),
    (-0.2618, 0.2618),
    (-2.5307, 2.8798), (-2.9671, 0.5236), (-2.7576, 2.7576), (-0.087267, 2.8798), (-0.87267, 0.5236),
    (-0.2618, 0.2618),
    (-2.618, 2.618), (-0.52, 0.52), (-0.52, 0.52),
    (-3.0892, 2.6704), (-1.5882, 2.2515), (-2.618, 2.618), (-1.0472, 2.0944), (-1.97222, 1.97222),
    (-1.61443, 1.61443), (-1.61443, 1.61443),
    (-3.0892, 2.6704), (-2.2515, 1.5882), (-2.618, 2.618), (-1.0472, 2.0944), (-1.97222, 1.97222),
    (-1.61443, 1.61443), (-1.61443, 1.61443),
)
G1_EFFORT: tuple[float, ...] = (88, 139, 88, 139, 50, 50, 88, 139, 88, 139, 50, 50, 88, 50, 50,
                                25, 25, 25, 25, 25, 5, 5, 25, 25, 25, 25, 25, 5, 5)


@dataclass(frozen=True)
class MotorLimits:
    """Per-joint limits the backend enforces (JOINT_NAMES order)."""

    q_min: np.ndarray  # (29,) [rad]
    q_max: np.ndarray  # (29,) [rad]
    effort: np.ndarray  # (29,) [N m]

    @classmethod
    def g1(cls) -> MotorLimits:
        r = np.array(G1_JOINT_RANGE, float)
        return cls(r[:, 0], r[:, 1], np.array(G1_EFFORT, float))

    @classmethod
    def from_model(cls, g1) -> MotorLimits:
        """From a compiled :class:`chip_vla.runtime.g1.G1Model` (joint ranges and motor effort limits)."""
        m = g1.model
        r = np.array([m.jnt_range[m.joint(j).id] for j in JOINT_NAMES], float)
        return cls(r[:, 0], r[:, 1], np.array([s.effort_limit for s in g1.motors], float))


# ----------------------------------------------------------------------------- command evaluation
@dataclass
class Evaluated:
    """One tick's motor targets (29 each) and what the clamps did."""

    q: np.ndarray
    dq: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau: np.ndarray
    q_clamped: np.ndarray  # (29,) bool
    torque_clamped: np.ndarray  # (29,) bool


def evaluate_command(cmd: MotorCommand, q: np.ndarray, dq: np.ndarray, limits: MotorLimits,
                     joint_margin: float = 0.0, torque_fraction: float = 1.0) -> Evaluated:
    """Motor targets for the current state ``q, dq``: coupling as feed-forward torque, then the clamps.

    tau_ff = tau + sum_blocks [C (q_des - q) + E (dq_des - dq)] over each block's joints; q_des is clipped
    to [q_min + margin, q_max - margin]; then tau_ff is shifted so that the predicted motor torque
    kp (q_des - q) + kd (dq_des - dq) + tau_ff lies within +-torque_fraction * effort.
    """
    tau = np.array(cmd.tau, float)
    if cmd.coupling:
        for idx, C, E in cmd.coupling:
            idx = np.asarray(idx)
            tau[idx] += C @ (cmd.q[idx] - q[idx]) + E @ (cmd.dq[idx] - dq[idx])
    lo, hi = limits.q_min + joint_margin, limits.q_max - joint_margin
    q_des = np.minimum(np.maximum(cmd.q, lo), hi)
    pred = cmd.kp * (q_des - q) + cmd.kd * (cmd.dq - dq) + tau
    lim = torque_fraction * limits.effort
    excess = pred - np.minimum(np.maximum(pred, -lim), lim)
    return Evaluated(q_des, np.array(cmd.dq, float), np.array(cmd.kp, float), np.array(cmd.kd, float),
                     tau - excess, q_des != cmd.q, excess != 0)
