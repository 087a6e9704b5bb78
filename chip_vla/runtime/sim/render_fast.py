"""The fast path of :class:`~chip_vla.runtime.sim.render.StereoRenderer` (software GL, llvmpipe).

Measured on the ``hold_and_wipe`` scene (128 px pair, EGL/llvmpipe, CPU time per pair, which the
machine's load does not inflate): 30 ms -> 20 ms from the floor's render grid, a little more from
culling; the pixels are unchanged (tests/test_render.py compares against the reference path).

* **Coarse plane grid** — MuJoCo tessellates every plane into squares of ``geom_size[2]`` (the floor:
  20 x 20 m in 5 cm squares, 0.6 M triangles per eye, a third of the pair's cost). The lighting is
  per pixel, so a coarser grid draws the same pixels; the render context is built with a spacing of at
  least :data:`PLANE_GRID_M` (the model's value is restored at once: it has no physical meaning).
* **Frustum culling** — geoms whose world bounding box lies outside both eyes' view frusta are dropped
  from the scene before the pair is drawn (their type set to ``mjGEOM_NONE`` for this frame). Skipped
  when a light casts shadows or a material reflects (an unseen geom could then put pixels in view).
* :func:`set_render_threads` — llvmpipe's rasteriser threads for the number of worker processes.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import mujoco
import numpy as np

PLANE_GRID_M = 2.0  # render grid spacing of planes in the fast path [m] (the floor's own is 0.05)
_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)  # (8, 3)


def set_render_threads(workers: int) -> str:
    """``LP_NUM_THREADS`` (llvmpipe's rasteriser threads) = CPUs // workers, unless the user set it.

    Call it before the first GL context of a process is made (e.g. in the parent before starting
    ``workers`` render processes): each worker then rasterises on its share of the cores instead of
    every worker starting one thread per CPU. Returns the value in effect.
    """
    n = max(1, (os.cpu_count() or 1) // max(1, int(workers)))
    return os.environ.setdefault("LP_NUM_THREADS", str(n))


def make_context(model: mujoco.MjModel, font_scale: int) -> mujoco.MjrContext:
    """An ``MjrContext`` whose plane geoms are tessellated at least :data:`PLANE_GRID_M` coarse."""
    planes = np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
    saved = model.geom_size[planes, 2].copy()
    try:
        model.geom_size[planes, 2] = np.maximum(saved, PLANE_GRID_M)
        return mujoco.MjrContext(model, font_scale)
    finally:
        model.geom_size[planes, 2] = saved


class FrustumCuller:
    """Drops the scene geoms that no eye of the stereo pair can see."""

    def __init__(self, model: mujoco.MjModel, cam_ids: Sequence[int], hw: tuple[int, int], margin: float = 1.05):
        self.model = model
        self.cam_ids = list(cam_ids)
        h, w = hw
        self.tan = [(np.tan(np.deg2rad(model.cam_fovy[c]) / 2) * margin * w / h,
                     np.tan(np.deg2rad(model.cam_fovy[c]) / 2) * margin) for c in self.cam_ids]
        reflective = model.nmat > 0 and bool(np.any(model.mat_reflectance > 0))
        self.enabled = not (bool(np.any(model.light_castshadow)) or reflective)
        self.culled = 0  # geoms dropped in the last call

    def cull(self, scn: mujoco.MjvScene, data: mujoco.MjData) -> int:
        """Set ``mjGEOM_NONE`` on the model geoms of ``scn`` outside every eye's frustum; returns how many."""
        self.culled = 0
        if not self.enabled or scn.ngeom == 0:
            return 0
        m = self.model
        idx, gid = [], []
        for i in range(scn.ngeom):
            g = scn.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.category != mujoco.mjtCatBit.mjCAT_DECOR:
                idx.append(i)
                gid.append(g.objid)
        if not idx:
            return 0
        gid_a = np.asarray(gid)
        aabb = m.geom_aabb[gid_a]  # (n, 6): centre, half-sizes in the geom frame
        R = data.geom_xmat[gid_a].reshape(-1, 3, 3)
        local = aabb[:, None, :3] + _SIGNS[None] * aabb[:, None, 3:]  # (n, 8, 3)
        world = data.geom_xpos[gid_a][:, None, :] + np.einsum("nij,nkj->nki", R, local)
        visible = np.zeros(len(idx), bool)
        for cid, (tx, ty) in zip(self.cam_ids, self.tan, strict=True):
            p = (world - data.cam_xpos[cid]) @ data.cam_xmat[cid].reshape(3, 3)  # camera frame, looking along -z
            z = -p[..., 2]
            out = (np.all(z <= 0.0, axis=1) | np.all(p[..., 0] > tx * z, axis=1) | np.all(p[..., 0] < -tx * z, axis=1)
                   | np.all(p[..., 1] > ty * z, axis=1) | np.all(p[..., 1] < -ty * z, axis=1))
            visible |= ~out
        for i in np.asarray(idx)[~visible]:
            scn.geoms[int(i)].type = mujoco.mjtGeom.mjGEOM_NONE
        self.culled = int((~visible).sum())
        return self.culled
