"""This control step's contacts, read once from MuJoCo and shared by the env and the task kind's hooks.

Contacts are few (tens) and read every control step, so they are plain Python lists and the queries
take sets: ``np.isin`` on such tiny arrays cost more than the physics (measured: 24 % of an env step).
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

import mujoco
import numpy as np

from chip_vla.runtime.sim.contact_forces import normal_forces


@dataclass(frozen=True)
class Contacts:
    """Active contacts: geom and body ids of both sides and the normal force [N] of each."""

    geom1: list[int]
    geom2: list[int]
    body1: list[int]
    body2: list[int]
    normal_force_n: list[float]  # >= 0

    @classmethod
    def read(cls, m: mujoco.MjModel, d: mujoco.MjData) -> Contacts:
        n = int(d.ncon)
        con = d.contact
        g1a, g2a = con.geom1[:n], con.geom2[:n]
        bid = m.geom_bodyid
        f = normal_forces(m, d).tolist()
        return cls(g1a.tolist(), g2a.tolist(), bid[g1a].tolist(), bid[g2a].tolist(), f)

    def __len__(self) -> int:
        return len(self.geom1)

    def geom_pair(self, a: int | Collection[int], b: int | Collection[int]) -> bool:
        """Some contact has a geom of ``a`` on one side and a geom of ``b`` on the other."""
        a_, b_ = _ids(a), _ids(b)
        return any((x in a_ and y in b_) or (y in a_ and x in b_) for x, y in zip(self.geom1, self.geom2, strict=True))

    def body_geom_pair(self, bodies: Collection[int], geoms: Collection[int]) -> bool:
        """Some contact has a body of ``bodies`` on one side and a geom of ``geoms`` on the other."""
        bo, ge = _ids(bodies), _ids(geoms)
        return any((b1 in bo and g2 in ge) or (b2 in bo and g1 in ge)
                   for b1, b2, g1, g2 in zip(self.body1, self.body2, self.geom1, self.geom2, strict=True))

    def force_on_bodies(self, bodies: Collection[int]) -> float:
        """Sum of the normal forces of contacts that involve any of ``bodies`` [N]."""
        bo = _ids(bodies)
        total = 0.0  # a running total in contact order (not sum(): Python 3.12 compensates float sums)
        for b1, b2, f in zip(self.body1, self.body2, self.normal_force_n, strict=True):
            if b1 in bo or b2 in bo:
                total += f
        return total


    def force_between(self, a: Collection[int], b: Collection[int]) -> float:
        """Sum of the normal forces of contacts between a body of ``a`` and a body of ``b`` [N]."""
        a_, b_ = _ids(a), _ids(b)
        total = 0.0
        for b1, b2, f in zip(self.body1, self.body2, self.normal_force_n, strict=True):
            if (b1 in a_ and b2 in b_) or (b2 in a_ and b1 in b_):
                total += f
        return total


def _ids(x: int | Collection[int]) -> Collection[int]:
    if isinstance(x, int | np.integer):
        return (int(x),)
    return x if isinstance(x, set | frozenset) else set(x)
