"""The hindsight goal and the deployment target damper (CHIP §Method).

Convention: forces ``f`` are world-frame [N]; goals are positions in the **root (pelvis) frame** [m];
``R_root_world`` is the pelvis orientation (columns = pelvis axes in world coordinates), so a world
vector ``v`` is ``R_root_world.T @ v`` in the root frame.

Training: the policy observes ``g_hind = g - (1/k) R_root_world^T f`` while the reward is computed on
the unmodified reference ``g``: the reference is re-read, in hindsight, as the compliant response to
``f`` of a spring of stiffness ``k`` anchored at ``g_hind``. At deployment the commanded goal ``g`` is
the anchor, so a force ``f`` displaces the hand by ``(1/k) f`` (Hooke's law).
"""

from __future__ import annotations

import numpy as np


def hindsight_goal(goal_root: np.ndarray, force_world: np.ndarray, compliance: np.ndarray,
                   R_root_world: np.ndarray) -> np.ndarray:
    """``g - c R^T f``: goals (..., 3) [m], forces (..., 3) [N], compliance (...) [m/N], R (..., 3, 3)."""
    f_root = np.einsum("...ji,...j->...i", R_root_world, force_world)  # R^T f  (..., 3)
    return goal_root - np.asarray(compliance)[..., None] * f_root


def target_damper(goal_prev: np.ndarray, x_eef: np.ndarray, alpha: float) -> np.ndarray:
    """Compliant following: ``g_t = alpha x_eef + (1 - alpha) g_{t-1}`` (alpha in [0, 1]; 0 = off)."""
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"target_damper alpha must be in [0, 1], got {alpha}")
    return alpha * np.asarray(x_eef) + (1.0 - alpha) * np.asarray(goal_prev)
