"""This control step's contacts, read once from MuJoCo and shared by the env and the task kind's hooks."""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class Contacts:
    """Active contacts: geom and body ids of both sides and the normal force [N] of each."""

    geom1: np.ndarray  # (n,) int
    geom2: np.ndarray
    body1: np.ndarray
    body2: np.ndarray
    normal_force_n: np.ndarray  # (n,) >= 0

    @classmethod
    def read(cls, m: mujoco.MjModel, d: mujoco.MjData) -> Contacts:
        n = int(d.ncon)
        g1 = np.fromiter((d.contact[i].geom1 for i in range(n)), dtype=int, count=n)
        g2 = np.fromiter((d.contact[i].geom2 for i in range(n)), dtype=int, count=n)
        f = np.zeros(n)
        f6 = np.zeros(6)
        for i in range(n):
            mujoco.mj_contactForce(m, d, i, f6)
            f[i] = abs(f6[0])
        return cls(g1, g2, m.geom_bodyid[g1], m.geom_bodyid[g2], f)

    def __len__(self) -> int:
        return len(self.geom1)

    def geom_pair(self, a: int | Collection[int], b: int | Collection[int]) -> bool:
        """Some contact has a geom of ``a`` on one side and a geom of ``b`` on the other."""
        a_, b_ = _ids(a), _ids(b)
        m1, m2 = np.isin(self.geom1, a_), np.isin(self.geom2, a_)
        return bool(np.any((m1 & np.isin(self.geom2, b_)) | (m2 & np.isin(self.geom1, b_))))

    def body_geom_pair(self, bodies: Collection[int], geoms: Collection[int]) -> bool:
        """Some contact has a body of ``bodies`` on one side and a geom of ``geoms`` on the other."""
        bo, ge = _ids(bodies), _ids(geoms)
        return bool(np.any((np.isin(self.body1, bo) & np.isin(self.geom2, ge))
                           | (np.isin(self.body2, bo) & np.isin(self.geom1, ge))))

    def force_on_bodies(self, bodies: Collection[int]) -> float:
        """Sum of the normal forces of contacts that involve any of ``bodies`` [N]."""
        bo = _ids(bodies)
        total = 0.0  # a running total in contact order (not sum(): Python 3.12 compensates float sums)
        for f in self.normal_force_n[np.isin(self.body1, bo) | np.isin(self.body2, bo)].tolist():
            total += f
        return total


def _ids(x: int | Collection[int]) -> np.ndarray:
    return np.array([x] if isinstance(x, int | np.integer) else list(x), dtype=int)
