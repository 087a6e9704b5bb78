"""Smooth random upper-body reference motions: chip_vla's stand-in for a motion dataset.

A clip is a sequence of random joint-space keyframes around SONIC's default pose (per-joint spans
``JOINT_SPAN``, clipped inside the joint limits), joined by minimum-jerk segments of random length,
sometimes held still. Its 3-point reference (head, wrists in the root frame) is the forward
kinematics of the clip, so every reference is reachable and consistent with a whole-body pose —
the property CHIP needs: the reward may use the dense reference (joints + 3 points) untouched.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from chip_vla.chip.upper_body import UpperBody, three_point_root

# half-range of the keyframe sampling about the default pose [rad], MuJoCo order of the 17 joints
JOINT_SPAN = np.array([0.4, 0.15, 0.25] + [0.9, 0.5, 0.6, 0.6, 0.6, 0.4, 0.4] * 2)


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference clip library."""

    num_clips: int = 256  # clips in the library
    clip_s: float = 10.0  # clip length [s]
    dt: float = 0.02  # frame period [s] (= policy period)
    segment_s: tuple[float, float] = (1.0, 2.5)  # keyframe-to-keyframe time ~ U(lo, hi) [s]
    hold_prob: float = 0.2  # probability that a segment holds the previous keyframe
    span_scale: float = 0.6  # multiplier of JOINT_SPAN
    limit_margin: float = 0.1  # keyframes stay this far inside the joint limits [rad]
    seed: int = 0

    def __post_init__(self) -> None:
        if self.num_clips < 1 or self.clip_s <= 0 or self.dt <= 0:
            raise ValueError(f"ReferenceConfig: num_clips >= 1, clip_s > 0, dt > 0 required, got "
                             f"({self.num_clips}, {self.clip_s}, {self.dt})")


@dataclass(frozen=True)
class ReferenceLibrary:
    """Clips (C clips, T frames): joints, joint velocities and the 3-point reference (root frame)."""

    q: np.ndarray  # (C, T, 17) [rad]
    dq: np.ndarray  # (C, T, 17) [rad/s]
    pos: np.ndarray  # (C, T, 3, 3) POINTS order [m]
    rot: np.ndarray  # (C, T, 3, 3, 3)
    dt: float

    @property
    def num_frames(self) -> int:
        return self.q.shape[1]


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend 10 s^3 - 15 s^4 + 6 s^5 of s in [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def sample_joint_clip(rng: np.random.Generator, ub: UpperBody, cfg: ReferenceConfig) -> np.ndarray:
    """One clip of joint positions (T, 17) starting at a random keyframe."""
    lo, hi = ub.q_lower + cfg.limit_margin, ub.q_upper - cfg.limit_margin
    span = JOINT_SPAN * cfg.span_scale

    def key() -> np.ndarray:
        return np.clip(ub.default_q + rng.uniform(-1, 1, 17) * span, lo, hi)

    n = int(round(cfg.clip_s / cfg.dt)) + 1
    t = np.arange(n) * cfg.dt
    out = np.empty((n, 17))
    t0, q0 = 0.0, key()
    while t0 < t[-1] + 1e-9:
        seg = rng.uniform(*cfg.segment_s)
        q1 = q0 if rng.random() < cfg.hold_prob else key()
        m = (t >= t0) & (t < t0 + seg)
        out[m] = q0 + min_jerk((t[m] - t0) / seg)[:, None] * (q1 - q0)
        t0, q0 = t0 + seg, q1
    out[-1] = out[-2] if n > 1 else out[-1]
    return out


def build_library(ub: UpperBody, cfg: ReferenceConfig) -> ReferenceLibrary:
    """Sample ``cfg.num_clips`` clips and their forward kinematics."""
    rng = np.random.default_rng(cfg.seed)
    q = np.stack([sample_joint_clip(rng, ub, cfg) for _ in range(cfg.num_clips)])  # (C, T, 17)
    dq = np.gradient(q, cfg.dt, axis=1)
    C, T = q.shape[:2]
    pos = np.empty((C, T, 3, 3))
    rot = np.empty((C, T, 3, 3, 3))
    d = mujoco.MjData(ub.model)
    for c in range(C):
        for k in range(T):
            d.qpos[ub.qpos_adr] = q[c, k]
            mujoco.mj_kinematics(ub.model, d)
            pos[c, k], rot[c, k] = three_point_root(ub, d)
    return ReferenceLibrary(q, dq, pos, rot, cfg.dt)
