"""Numba kernel of the per-physics-step arm coupling (compiled path of :meth:`G1Sim.step`).

Between control steps the arms' joint-coupled stiffness and damping ``C (q0 - q) + E (dq0 - dq)``
(the off-diagonal part of the task-space impedance, :class:`~chip_vla.runtime.control.types.MotorCommand`)
is re-evaluated before every ``mj_step``; this kernel runs the ``n`` substeps with MuJoCo's ``mj_step``
called directly, instead of one Python iteration (a matvec and a binding call) per physics step.
Same operations as the Python loop in :meth:`G1Sim.step`, in the same order per entry.
"""

from __future__ import annotations

from chip_vla.runtime.control.kernels import _jit
from chip_vla.runtime.control.mjc import mj_step


@_jit
def step_coupled(m, d, nstep, ctrl, ctrl0, lo, C, E, q0, dq0, qpos, qvel, qs, ds):
    """``nstep`` physics steps; before each, ctrl[lo:lo+n] = ctrl0 + C (q0 - qpos[qs:]) + E (dq0 - qvel[ds:])."""
    n = C.shape[0]
    for _ in range(nstep):
        for a in range(n):
            s1 = 0.0
            s2 = 0.0
            for b in range(n):
                s1 += C[a, b] * (q0[b] - qpos[qs + b])
                s2 += E[a, b] * (dq0[b] - qvel[ds + b])
            ctrl[lo + a] = ctrl0[lo + a] + s1 + s2
        mj_step(m, d)
