"""Ink on a board: cells in seeded random strokes, erased by a pressed wiper.

Convention: a board body's frame has the writable surface at local ``z = +surface_z`` with the
surface coordinates ``u`` = local x and ``v`` = local y (so the local z axis is the surface normal,
pointing out of the board). Ink cells are thin visual-only boxes (``contype = conaffinity = 0``)
0.5 mm above the surface; erasing one changes its ``geom_rgba`` to the board's colour with a faint
smudge, so the head cameras see the progress.

Erasing rule (robosuite ``Wipe``'s idea): when the summed normal contact force between the wiper's
pad and the board surface exceeds ``force_threshold_n``, every ink cell whose centre lies under the
pad's footprint (within its half sizes in the pad plane, and within 1 cm of the pad along its
normal) is erased. A hovering wiper (no contact, or less force) erases nothing.
"""

from __future__ import annotations

import mujoco
import numpy as np

from chip_vla.tasks.spec import InkSpec

INK_RGBA = (0.08, 0.10, 0.55, 1.0)  # dark blue marker
ERASED_RGBA = (0.90, 0.91, 0.93, 1.0)  # the board white, slightly grey (a wiped smudge)
BOARD_RGBA = (0.97, 0.97, 0.98, 1.0)
_CELL_LIFT = 0.0005  # cell centre above the surface [m]
_CELL_HALF_THICK = 0.0004


def sample_cells(ink: InkSpec, rng: np.random.Generator, board_uv_half: tuple[float, float],
                 keep_out_u: tuple[float, float] | None = None) -> np.ndarray:
    """Cell centres (n, 2) in surface coordinates: seeded strokes (random walks on the cell grid).

    The text region (``ink.region_m`` centred at ``ink.region_center_m`` + a seeded jitter) is
    clipped to the board; ``keep_out_u`` = (u0, u1) excludes a band (e.g. under a handle).
    """
    s = ink.cell_size_m
    cu = ink.region_center_m[0] + ink.region_jitter_m.sample(rng)
    cv = ink.region_center_m[1] + ink.region_jitter_m.sample(rng)
    hu = min(ink.region_m[0] / 2, board_uv_half[0] - s)
    hv = min(ink.region_m[1] / 2, board_uv_half[1] - s)
    nu = max(1, int(np.floor(2 * hu / s)))
    nv = max(1, int(np.floor(2 * hv / s)))
    u0 = cu - nu * s / 2 + s / 2
    v0 = cv - nv * s / 2 + s / 2
    moves = np.array([(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)])
    cells: set[tuple[int, int]] = set()
    for _ in range(ink.strokes.sample_int(rng)):
        i, j = int(rng.integers(0, nu)), int(rng.integers(0, nv))
        d = moves[int(rng.integers(0, len(moves)))]
        for _ in range(ink.stroke_cells.sample_int(rng)):
            cells.add((i, j))
            if rng.random() < 0.3:  # turn: strokes bend like handwriting
                d = moves[int(rng.integers(0, len(moves)))]
            i = int(np.clip(i + d[0], 0, nu - 1))
            j = int(np.clip(j + d[1], 0, nv - 1))
    uv = np.array([(u0 + i * s, v0 + j * s) for i, j in sorted(cells)], float)
    if keep_out_u is not None:
        uv = uv[(uv[:, 0] < keep_out_u[0]) | (uv[:, 0] > keep_out_u[1])]
    return uv


def add_ink_geoms(body: mujoco.MjsBody, prefix: str, cells_uv: np.ndarray, cell_size: float,
                  surface_z: float) -> list[str]:
    """Add one visual box per cell to ``body`` (surface at local z = ``surface_z``); returns the geom names."""
    names = []
    h = 0.5 * cell_size * 0.96
    for k, (u, v) in enumerate(cells_uv):
        name = f"{prefix}_ink{k:03d}"
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=[h, h, _CELL_HALF_THICK],
                      pos=[float(u), float(v), surface_z + _CELL_LIFT], rgba=list(INK_RGBA),
                      contype=0, conaffinity=0, mass=0.0, density=0.0, group=1)
        names.append(name)
    return names


class InkBoard:
    """Runtime state of the ink on one board: which cells are left, and the eraser."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, cell_geoms: list[int], surface_geom: int,
                 pad_geom: int, force_threshold_n: float):
        self.m, self.d = model, data
        self.cell_geoms = np.asarray(cell_geoms, int)
        self.surface_geom = int(surface_geom)
        self.pad_geom = int(pad_geom)
        self.threshold = float(force_threshold_n)
        self.left = np.ones(len(self.cell_geoms), bool)
        self.last_force_n = 0.0
        self._f6 = np.zeros(6)
        self._pad_half = model.geom_size[self.pad_geom].copy()

    @property
    def n_cells(self) -> int:
        return len(self.cell_geoms)

    @property
    def n_left(self) -> int:
        return int(self.left.sum())

    @property
    def fraction_erased(self) -> float:
        return 1.0 - self.n_left / max(1, self.n_cells)

    def pad_force(self) -> float:
        """Summed normal contact force [N] between the pad and the board surface."""
        m, d = self.m, self.d
        total = 0.0
        n = int(d.ncon)
        if n == 0:
            return total
        g1, g2 = d.contact.geom1[:n], d.contact.geom2[:n]
        pad, surf = self.pad_geom, self.surface_geom
        for i in np.flatnonzero(((g1 == pad) & (g2 == surf)) | ((g1 == surf) & (g2 == pad))).tolist():
            mujoco.mj_contactForce(m, d, i, self._f6)  # in contact order, as a running total
            total += abs(self._f6[0])
        return total

    def cells_under_pad(self) -> np.ndarray:
        """Indices of the remaining cells whose centres lie under the pad's footprint."""
        idx = np.flatnonzero(self.left)
        if len(idx) == 0:
            return idx
        d = self.d
        p = d.geom_xpos[self.pad_geom]
        R = d.geom_xmat[self.pad_geom].reshape(3, 3)
        local = (d.geom_xpos[self.cell_geoms[idx]] - p) @ R  # rows: R^T (x - p)
        h = self._pad_half
        inside = (np.abs(local[:, 0]) <= h[0]) & (np.abs(local[:, 1]) <= h[1]) & (np.abs(local[:, 2]) <= h[2] + 0.01)
        return idx[inside]

    def update(self) -> int:
        """Erase what a pressed pad covers (call every control step); returns the number erased now."""
        f = self.pad_force()
        self.last_force_n = f
        if f <= self.threshold:
            return 0
        hit = self.cells_under_pad()
        if len(hit):
            self.left[hit] = False
            self.m.geom_rgba[self.cell_geoms[hit]] = ERASED_RGBA
        return len(hit)

    def cell_positions_w(self, only_left: bool = True) -> np.ndarray:
        ids = self.cell_geoms[self.left] if only_left else self.cell_geoms
        return self.d.geom_xpos[ids].copy()
