"""Scripted teleoperator: a privileged stand-in for the VR operator, emitting 35-float actions at 20 Hz.

An expert reads the true sim state (object poses, ink cells) — privileged, as the issue allows —
and drives the same action interface a policy uses (DESIGN.md "Action vector"): 3-point targets
in the root frame, per-hand compliance 1/k, hand closure, base commands. It sets and *changes* the
compliance by phase (stiff to grasp, compliant to wipe, stiffer for heavier boxes), so the
demonstrations show what a policy must learn.

Scripts are generators (:meth:`ScriptedExpert.script`): each ``yield`` emits one action from the
current command state. Wrist targets are kept in the **world** frame (converted to the root frame
with the measured pelvis pose at every action) or in the **root** frame (they move with the body,
e.g. while walking). Moves are minimum-jerk. Seeded variation: each phase duration is scaled by
``1 ± timing_jitter`` and waypoints are offset by up to ``path_jitter_m``; the same seed gives the
same demonstration.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from chip_vla import layout
from chip_vla.constants import FPS
from chip_vla.rotations import matrix_to_rot6d
from chip_vla.runtime.control.types import BaseCommand

DT = 1.0 / FPS


def _slerp(R0: np.ndarray, R1: np.ndarray, s: float) -> np.ndarray:
    from chip_vla.rotations import axis_angle_to_matrix, matrix_to_axis_angle

    return R0 @ axis_angle_to_matrix(s * matrix_to_axis_angle(R0.T @ R1))


def min_jerk(s: float) -> float:
    s = float(np.clip(s, 0.0, 1.0))
    return 10 * s**3 - 15 * s**4 + 6 * s**5


@dataclass
class WristTarget:
    pos: np.ndarray  # (3,) in `frame`
    rot: np.ndarray  # (3, 3) orientation in `rot_frame`
    frame: str = "world"  # 'world', 'root' (moves with the pelvis) or 'path' (the planner's smooth path)
    rot_frame: str = "root"


class ScriptedExpert:
    """Base of the task experts (privileged; see module doc). Use :meth:`reset` then :meth:`select_action`."""

    needs_images = False
    name = "expert"

    def __init__(self, spec, compliance: tuple[float, float] | None = None):
        self.spec = spec
        self.compliance_override = compliance  # ablations: fixed 1/k per hand instead of the operator's choice

    # ------------------------------------------------------------------ lifecycle
    def reset(self, env, seed: int) -> None:
        self.env = env
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xE7E27]))
        ex = getattr(self.spec, "expert", None)
        self.timing_jitter = getattr(ex, "timing_jitter", 0.0)
        self.path_jitter = getattr(ex, "path_jitter_m", 0.0)
        hold = env.loop.hold_input()
        self.head_pos_r = hold.targets.pos[0].copy()
        self.head_rot_r = hold.targets.rot[0].copy()
        self.head0_pos_r, self.head0_rot_r = self.head_pos_r.copy(), self.head_rot_r.copy()
        self.wrists = [WristTarget(hold.targets.pos[1 + k].copy(), hold.targets.rot[1 + k].copy(), "root")
                       for k in range(2)]
        self.comp = np.array([self.spec.compliance.left, self.spec.compliance.right], float)
        self.close = np.zeros(2)
        self.base = BaseCommand(height=hold.base.height)
        self.phase = "start"
        self._gen = self.script()
        self._last: np.ndarray | None = None

    def select_action(self, obs) -> np.ndarray:
        try:
            next(self._gen)
        except StopIteration:
            pass
        self._last = self.action()
        return self._last

    def script(self) -> Iterator[None]:  # pragma: no cover - interface
        raise NotImplementedError
        yield

    # ------------------------------------------------------------------ frames
    def root_pose(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.env.d
        b = self.env.g1.root_body
        return d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy()

    def path_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The lower-body planner's smooth root path (xy, yaw; z = 0): a frame that does not sway with the gait."""
        xy, yaw = self.env.loop.controller.path_pose()
        c, s = np.cos(yaw), np.sin(yaw)
        return np.array([xy[0], xy[1], 0.0]), np.array([[c, -s, 0.0], [s, c, 0.0], [0, 0, 1.0]])

    def frame_pose(self, frame: str) -> tuple[np.ndarray, np.ndarray]:
        if frame == "world":
            return np.zeros(3), np.eye(3)
        if frame == "root":
            return self.root_pose()
        if frame == "path":
            return self.path_pose()
        raise ValueError(f"unknown frame {frame!r}; frames are: world, root, path")

    def convert(self, p: np.ndarray, src: str, dst: str) -> np.ndarray:
        if src == dst:
            return np.asarray(p, float).copy()
        o1, R1 = self.frame_pose(src)
        o2, R2 = self.frame_pose(dst)
        return R2.T @ (o1 + R1 @ np.asarray(p, float) - o2)

    def convert_rot(self, R: np.ndarray, src: str, dst: str) -> np.ndarray:
        if src == dst:
            return np.asarray(R, float).copy()
        return self.frame_pose(dst)[1].T @ self.frame_pose(src)[1] @ R

    def wrist_in(self, k: int, frame: str) -> np.ndarray:
        w = self.wrists[k]
        return self.convert(w.pos, w.frame, frame)

    def set_wrist(self, k: int, pos: np.ndarray, frame: str = "world") -> None:
        w = self.wrists[k]
        w.pos, w.frame = np.asarray(pos, float).copy(), frame

    def set_wrist_rot(self, k: int, R: np.ndarray, frame: str = "root") -> None:
        w = self.wrists[k]
        w.rot, w.rot_frame = np.asarray(R, float).copy(), frame

    def hold_in(self, frame: str) -> None:
        """Re-express both wrist targets (position and orientation) in ``frame`` without moving them."""
        for k, w in enumerate(self.wrists):
            self.set_wrist(k, self.wrist_in(k, frame), frame)
            self.set_wrist_rot(k, self.convert_rot(w.rot, w.rot_frame, frame), frame)

    def action(self) -> np.ndarray:
        a = np.zeros(layout.ACTION_DIM)
        a[layout.ACTION["head.pos"]] = self.head_pos_r
        a[layout.ACTION["head.rot6d"]] = matrix_to_rot6d(self.head_rot_r)
        for point, w in zip(layout.POINTS[1:], self.wrists, strict=True):
            a[layout.ACTION[f"{point}.pos"]] = self.convert(w.pos, w.frame, "root")
            a[layout.ACTION[f"{point}.rot6d"]] = matrix_to_rot6d(self.convert_rot(w.rot, w.rot_frame, "root"))
        comp = self.comp if self.compliance_override is None else np.asarray(self.compliance_override, float)
        a[layout.ACTION_COMPLIANCE] = np.clip(comp, layout.COMPLIANCE_MIN, layout.COMPLIANCE_MAX)
        a[layout.ACTION_HANDS] = self.close
        a[layout.ACTION_BASE] = [self.base.vx, self.base.vy, self.base.yaw_rate, self.base.height]
        return a

    def lean(self, pitch: float) -> tuple[np.ndarray, np.ndarray]:
        """Head target (pos, rot) that pitches the torso forward by ``pitch`` [rad] about the waist."""
        from chip_vla.rotations import axis_angle_to_matrix

        Ry = axis_angle_to_matrix(np.array([0.0, pitch, 0.0]))
        pivot = np.array([0.0, 0.0, 0.044])  # waist joints, root frame [m]
        return pivot + Ry @ (self.head0_pos_r - pivot), Ry @ self.head0_rot_r

    # ------------------------------------------------------------------ seeded variation
    def T(self, seconds: float) -> float:
        """A phase duration with the seeded timing variation."""
        j = self.timing_jitter
        return float(seconds * self.rng.uniform(1 - j, 1 + j))

    def jitter(self, n: int = 3) -> np.ndarray:
        return self.rng.uniform(-self.path_jitter, self.path_jitter, n)

    # ------------------------------------------------------------------ primitives
    def wait(self, seconds: float) -> Iterator[None]:
        for _ in range(max(1, int(round(seconds / DT)))):
            yield

    def move(self, seconds: float, wrists: dict[int, tuple[np.ndarray, str]] | None = None,
             height: float | None = None, head: tuple[np.ndarray, np.ndarray] | None = None,
             each: Callable[[float], None] | None = None) -> Iterator[None]:
        """Minimum-jerk move of wrist targets (goal, frame), the base height and the head pose (pos, rot)."""
        wrists = wrists or {}
        start = {k: self.wrist_in(k, fr) for k, (_, fr) in wrists.items()}
        h0 = self.base.height
        hp0 = self.head_pos_r.copy()
        hr0 = self.head_rot_r.copy()
        n = max(1, int(round(seconds / DT)))
        for i in range(1, n + 1):
            s = min_jerk(i / n)
            for k, (goal, fr) in wrists.items():
                self.set_wrist(k, (1 - s) * start[k] + s * np.asarray(goal, float), fr)
            if height is not None:
                self.base.height = (1 - s) * h0 + s * height
            if head is not None:
                self.head_pos_r = (1 - s) * hp0 + s * np.asarray(head[0], float)
                self.head_rot_r = _slerp(hr0, head[1], s)
            if each is not None:
                each(s)
            yield
