"""Why ink is left at the timeout: visible, occluded by the robot (hand/arm/wiper), or out of view.

For each remaining cell and each head camera (``left``, ``right``): *in view* when the cell centre
projects inside the camera's image (pinhole, ``fovy`` of the model, aspect width/height);
*occluded* when a ray from the camera to the cell (``mj_ray`` over the visible geom groups 0–2)
first hits a robot or held-tool geom more than 5 mm before the cell. A cell is visible when at
least one eye sees it unoccluded. The paper's two failure modes are "occluded by the hand" and
"left the field of view".
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

VISIBLE_GROUPS = np.array([1, 1, 1, 0, 0, 0], np.uint8)


@dataclass(frozen=True)
class InkVisibility:
    visible: int
    occluded: int
    out_of_view: int

    def failure_mode(self) -> str:
        """``timeout_ink_left_visible`` if any cell is seen; else occluded if any is hidden by the robot."""
        if self.visible > 0:
            return "timeout_ink_left_visible"
        if self.occluded > 0:
            return "timeout_ink_left_occluded"
        return "timeout_ink_left_out_of_view"


def classify_cells(m: mujoco.MjModel, d: mujoco.MjData, points_w: np.ndarray, cameras: tuple[str, ...],
                   aspect: float, occluder_bodies: set[int]) -> InkVisibility:
    """Count the cells ``points_w`` (n, 3) by visibility from ``cameras`` (see module doc)."""
    vis = occ = out = 0
    geomid = np.zeros(1, np.int32)
    cams = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in cameras]
    for p in np.asarray(points_w, float).reshape(-1, 3):
        seen = hidden = False
        for c in cams:
            cp = d.cam_xpos[c]
            R = d.cam_xmat[c].reshape(3, 3)
            loc = R.T @ (p - cp)
            ty = np.tan(np.deg2rad(m.cam_fovy[c]) / 2)
            if loc[2] >= -1e-6 or abs(loc[1] / -loc[2]) > ty or abs(loc[0] / -loc[2]) > ty * aspect:
                continue
            vec = p - cp
            dist = float(np.linalg.norm(vec))
            hit = mujoco.mj_ray(m, d, cp, vec / dist, VISIBLE_GROUPS, 1, -1, geomid)
            if hit >= 0 and hit < dist - 0.005 and int(m.geom_bodyid[geomid[0]]) in occluder_bodies:
                hidden = True
            else:
                seen = True
        if seen:
            vis += 1
        elif hidden:
            occ += 1
        else:
            out += 1
    return InkVisibility(vis, occ, out)
