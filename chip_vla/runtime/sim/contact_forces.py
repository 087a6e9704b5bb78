"""Numba kernel: the normal force of every active contact, through MuJoCo's own ``mj_contactForce``.

The task layer reads all contacts every control step (:class:`chip_vla.tasks.contacts.Contacts`); one
binding call per contact from Python cost more than the call itself. Same function, same order, same
values (``abs`` of the normal component, as the Python loop took it).
"""

from __future__ import annotations

import mujoco
import numpy as np

from chip_vla.runtime.control.kernels import _jit
from chip_vla.runtime.control.mjc import mj_contactForce


@_jit
def _normal_forces(m, d, n, f6, out):
    for i in range(n):
        mj_contactForce(m, d, i, f6.ctypes.data)
        out[i] = abs(f6[0])


def normal_forces(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """(ncon,) normal contact force [N] (>= 0) of each active contact, in contact order."""
    n = int(d.ncon)
    out = np.empty(n)
    if n:
        _normal_forces(m._address, d._address, n, np.zeros(6), out)
    return out
