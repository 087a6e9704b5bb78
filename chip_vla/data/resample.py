"""Resample one episode, already in CHIP layout, from its source rate to chip_vla's 20 Hz.

Convention: frame ``i`` of the source is at ``t_i = i / fps_src`` (the readers check the
timestamps are on that grid); the output frames are at ``tau_j = j / fps_out`` for every
``tau_j <= t_last`` (the episode keeps its start and never runs past its last source frame).

* continuous fields (joints, positions, compliance, base commands, contact force): linear
  interpolation between the two neighbouring source frames;
* rotations (every ``*.rot6d`` field): spherical linear interpolation on SO(3)
  (scipy ``Rotation``: ``Ra · exp(w · log(Ra⁻¹ Rb))``, what ``Slerp`` computes), not component-wise;
* discrete fields (hand closure, grasp state) and the video frames: the nearest source frame
  (ties go to the earlier one).

A 1-frame episode stays one frame. Up-sampling (``fps_out > fps_src``) is not done: it would
invent frames between samples more than 1/fps_out apart (see :func:`plan_resample`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chip_vla import constants as C
from chip_vla import layout, rotations

_EPS = 1e-9


def _rot6d_slices(fields: tuple[layout.Field, ...]) -> tuple[slice, ...]:
    return tuple(f.slice for f in fields if f.name.endswith(".rot6d"))


#: Per CHIP array: (rotation slices, nearest-neighbour slices); everything else is interpolated.
RESAMPLE_KINDS: dict[str, tuple[tuple[slice, ...], tuple[slice, ...]]] = {
    C.OBS_STATE: (_rot6d_slices(layout.STATE_FIELDS), (layout.STATE_GRASP,)),
    C.ACTION: (_rot6d_slices(layout.ACTION_FIELDS), (layout.ACTION_HANDS,)),
    C.CONTACT_FORCE: ((), ()),
}


@dataclass(frozen=True)
class ResamplePlan:
    """Where the output frames of one episode fall in the source.

    times_s: (M,) output timestamps [s] from the episode start.
    lower: (M,) index of the source frame at or before each output time.
    weight: (M,) interpolation weight of frame ``lower + 1`` (0 = exactly on ``lower``).
    nearest: (M,) nearest source frame (video, discrete fields).
    """

    times_s: np.ndarray
    lower: np.ndarray
    weight: np.ndarray
    nearest: np.ndarray

    @property
    def length(self) -> int:
        return len(self.times_s)


def plan_resample(n_src: int, fps_src: float, fps_out: float = C.FPS) -> ResamplePlan:
    """The output grid of an ``n_src``-frame episode recorded at ``fps_src``, resampled to ``fps_out``."""
    if n_src < 1:
        raise ValueError(f"an episode needs at least 1 frame, got {n_src}")
    if fps_out > fps_src:
        raise ValueError(f"up-sampling {fps_src} fps to {fps_out} fps is not done (it would invent frames)")
    t_last = (n_src - 1) / fps_src
    m = int(np.floor(t_last * fps_out + _EPS)) + 1
    times = np.arange(m) / fps_out
    pos = times * fps_src  # fractional source index
    lower = np.minimum(np.floor(pos + _EPS).astype(np.int64), n_src - 1)
    weight = np.clip(pos - lower, 0.0, 1.0)
    weight[weight < _EPS] = 0.0
    nearest = np.minimum(np.floor(pos + 0.5 - _EPS).astype(np.int64), n_src - 1)
    return ResamplePlan(times, lower, weight, np.maximum(nearest, 0))


def _lerp(x: np.ndarray, plan: ResamplePlan) -> np.ndarray:
    upper = np.minimum(plan.lower + 1, len(x) - 1)
    w = plan.weight[:, None]
    return (1.0 - w) * x[plan.lower] + w * x[upper]


def _slerp_rot6d(x: np.ndarray, plan: ResamplePlan) -> np.ndarray:
    """(T, 6) rot6d -> (M, 6) rot6d, slerped between the neighbouring source rotations."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_matrix(rotations.rot6d_to_matrix(x, strict=False))
    upper = np.minimum(plan.lower + 1, len(x) - 1)
    Ra, Rb = R[plan.lower], R[upper]
    # slerp(Ra, Rb; w) = Ra · exp(w · log(Ra⁻¹ Rb)): the geodesic, exact on the source frames (w = 0)
    step = Rotation.from_rotvec((Ra.inv() * Rb).as_rotvec() * plan.weight[:, None])
    return rotations.matrix_to_rot6d((Ra * step).as_matrix())


def resample_array(x: np.ndarray, key: str, plan: ResamplePlan) -> np.ndarray:
    """Resample one (T, D) CHIP array (``key`` in :data:`RESAMPLE_KINDS`) onto ``plan``'s grid."""
    x = np.asarray(x, dtype=np.float64)
    rot, nearest = RESAMPLE_KINDS[key]
    out = _lerp(x, plan)
    for sl in nearest:
        out[:, sl] = x[plan.nearest][:, sl]
    for sl in rot:
        out[:, sl] = _slerp_rot6d(x[:, sl], plan)
    return out


def resample_episode(arrays: dict[str, np.ndarray], plan: ResamplePlan) -> dict[str, np.ndarray]:
    """State, action and contact force of one episode onto ``plan``'s grid (other keys are copied)."""
    return {k: resample_array(v, k, plan) if k in RESAMPLE_KINDS else v for k, v in arrays.items()}


__all__ = ["RESAMPLE_KINDS", "ResamplePlan", "plan_resample", "resample_array", "resample_episode"]
