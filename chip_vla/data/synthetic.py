"""A synthetic episode source whose action is a known function of image, state and instruction.

For tests, benchmarks and the model's learning checks — no simulator needed.

Each episode (seeded) shows a ball moving smoothly over a drifting striped background in both
head cameras (the right image sees it ``disparity`` pixels further left). Task 0 ("track the
red ball with the right hand") shows a red ball, task 1 ("track the blue ball with the left
hand") a blue one. With ``(u, v)`` the ball centre in the left image, normalised to [0, 1]
(u right, v down), :func:`synthetic_action` gives the action, so a policy that sees the image,
the state and the instruction can predict it exactly:

* active wrist (right for task 0, left for task 1): position ``(0.35, 0.4 (0.5 - u), 0.1 +
  0.4 (0.5 - v))`` m, rotation ``Rz(u - 0.5)``; compliance ``0.05 · clip((v - 0.2) / 0.6, 0, 1)``
  m/N (changes within the episode); closure ``sigmoid(20 (v - 0.5))``;
* the other wrist and the head: fixed poses, compliance 0, closure 0;
* base: ``vx = 0.5 · state[0]`` (a function of the state), ``vy = yaw_rate = 0``, height 0.75 m.

The state's joints are smooth sinusoids; its measured 3-point poses are the previous step's
targets (as a tracking controller would give); grasp state = closure > 0.5.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chip_vla import layout
from chip_vla.data.features import stereo_pair
from chip_vla.data.recorder import EpisodeResult, EpisodeSpec, Frame, RecorderConfig, record_episodes

INSTRUCTIONS: tuple[str, ...] = ("track the red ball with the right hand", "track the blue ball with the left hand")
BALL_COLOURS = ((220, 40, 40), (40, 60, 220))
BASE_HEIGHT = 0.75
_REST = {"head": np.array([0.0, 0.0, 0.45]), "left_wrist": np.array([0.25, 0.2, 0.05]),
         "right_wrist": np.array([0.25, -0.2, 0.05])}


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot6d(R: np.ndarray) -> np.ndarray:
    return R[:2, :].reshape(6)  # first two rows (layout convention)


def synthetic_action(u: float, v: float, state: np.ndarray, task: int) -> np.ndarray:
    """The action (35,) for ball position (u, v) in [0, 1]², state (58,) and task 0/1 (module doc)."""
    a = np.zeros(layout.ACTION_DIM)
    active, idle = ("right_wrist", "left_wrist") if task == 0 else ("left_wrist", "right_wrist")
    hand_active, hand_idle = ("right", "left") if task == 0 else ("left", "right")
    a[layout.pose_slice("head")] = np.concatenate([_REST["head"], _rot6d(np.eye(3))])
    a[layout.pose_slice(idle)] = np.concatenate([_REST[idle], _rot6d(np.eye(3))])
    pos = np.array([0.35, 0.4 * (0.5 - u), 0.1 + 0.4 * (0.5 - v)])
    a[layout.pose_slice(active)] = np.concatenate([pos, _rot6d(_rz(u - 0.5))])
    a[layout.ACTION[f"{hand_active}.compliance"]] = 0.05 * np.clip((v - 0.2) / 0.6, 0.0, 1.0)
    a[layout.ACTION[f"{hand_active}.hand"]] = 1.0 / (1.0 + np.exp(-20.0 * (v - 0.5)))
    a[layout.ACTION[f"{hand_idle}.compliance"]] = 0.0
    a[layout.ACTION["base.vx"]] = 0.5 * state[0]
    a[layout.ACTION["base.height"]] = BASE_HEIGHT
    return a


@dataclass(frozen=True)
class EpisodePlan:
    """The seeded parameters of one synthetic episode."""

    task: int
    omega: tuple[float, float]  # [rad/s] of u and v
    phase: tuple[float, float, float]  # u, v, joints
    length: int
    success: bool

    def ball(self, t: float) -> tuple[float, float]:
        """Ball centre (u, v) in [0.2, 0.8]² at time t [s]."""
        return (0.5 + 0.3 * np.sin(self.omega[0] * t + self.phase[0]),
                0.5 + 0.3 * np.sin(self.omega[1] * t + self.phase[1]))

    def joints(self, t: float) -> np.ndarray:
        j = np.arange(layout.NUM_JOINTS)
        return 0.3 * np.sin(0.7 * t + 0.2 * j + self.phase[2])


@dataclass(frozen=True)
class SyntheticSource:
    """An :data:`~chip_vla.data.recorder.EpisodeSource` (picklable, so it works with workers > 1)."""

    frames_per_episode: int = 40
    image_size: int = 64
    fps: int = 20
    length_jitter: float = 0.0  # episode length varies uniformly by ±this fraction
    success_prob: float = 1.0
    disparity: float = 0.06  # ball shift left->right image, fraction of the width

    def plan(self, seed: int) -> EpisodePlan:
        rng = np.random.default_rng(seed)
        jitter = rng.uniform(-self.length_jitter, self.length_jitter) if self.length_jitter > 0 else 0.0
        return EpisodePlan(task=int(rng.integers(2)), omega=tuple(rng.uniform(0.5, 1.5, 2)),
                           phase=tuple(rng.uniform(0, 2 * np.pi, 3)),
                           length=max(1, round(self.frames_per_episode * (1 + jitter))),
                           success=bool(rng.random() < self.success_prob))

    def render(self, u: float, v: float, t: float, task: int) -> tuple[np.ndarray, np.ndarray]:
        """Left and right (S, S, 3) uint8 images with the ball at (u, v) in the left one."""
        s = self.image_size
        y, x = np.mgrid[0:s, 0:s].astype(np.float32) / s
        bg = np.stack([80 + 40 * np.sin(2 * np.pi * (2 * x + 0.15 * t)),
                       90 + 30 * np.sin(2 * np.pi * (2 * y - 0.1 * t)),
                       np.full_like(x, 110.0)], axis=-1)
        out = []
        r2 = 0.12 ** 2
        for du in (0.0, -self.disparity):
            img = bg.copy()
            mask = (x - (u + du)) ** 2 + (y - v) ** 2 < r2
            img[mask] = BALL_COLOURS[task]
            out.append(np.clip(img, 0, 255).astype(np.uint8))
        return out[0], out[1]

    def __call__(self, spec: EpisodeSpec) -> Iterator[Frame]:
        p = self.plan(spec.seed)
        prev = synthetic_action(*p.ball(0.0), np.zeros(layout.STATE_DIM), p.task)
        for k in range(p.length):
            t = k / self.fps
            u, v = p.ball(t)
            state = np.zeros(layout.STATE_DIM)
            state[layout.STATE_JOINTS] = p.joints(t)
            state[layout.STATE_POSES] = prev[layout.ACTION_POSES]
            state[layout.STATE_GRASP] = prev[layout.ACTION_HANDS] > 0.5
            action = synthetic_action(u, v, state, p.task)
            left, right = self.render(u, v, t, p.task)
            closure = action[layout.ACTION_HANDS]
            yield Frame(left=left, right=right, state=state, action=action,
                        contact_force=10.0 * closure, assists=np.array([0.0, float(closure.max() > 0.5)]))
            prev = action
        return EpisodeResult(success=p.success, instruction=INSTRUCTIONS[p.task], info={"task": p.task})


def make_synthetic_dataset(out_dir: Path | str, n_episodes: int = 8, frames_per_episode: int = 40,
                           image_size: int = 64, seed: int = 0, *, length_jitter: float = 0.0,
                           success_prob: float = 1.0, workers: int = 1) -> Path:
    """Write a chip_vla dataset of synthetic episodes (see the module doc) and return its path."""
    src = SyntheticSource(frames_per_episode=frames_per_episode, image_size=image_size,
                          length_jitter=length_jitter, success_prob=success_prob)
    cfg = RecorderConfig(task_id="synthetic", instruction=INSTRUCTIONS[0], image_size=(image_size, image_size),
                         cameras=stereo_pair(image_size, image_size), seed=seed)
    return record_episodes(src, out_dir, n_episodes, cfg, workers=workers).root
