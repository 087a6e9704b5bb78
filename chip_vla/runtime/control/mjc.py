"""MuJoCo's C functions, callable from numba-compiled kernels.

The kernels of :mod:`chip_vla.runtime.control.kernels` call MuJoCo directly (no Python in between):
the shared library shipped in the ``mujoco`` wheel is loaded into LLVM's symbol table once, and each
function is declared by **name** (``numba.types.ExternalFunction``), so the compiled kernels carry no
process-specific addresses and can be cached to disk. Pointers (``mjModel*``, ``mjData*``, ``mjtNum*``)
are passed as 64-bit addresses: ``MjModel._address`` / ``MjData._address`` and ``array.ctypes.data``.

Only functions with no error paths in normal use are declared (kinematics, com frames, Jacobians,
mass-matrix products, quaternion helpers, ``mj_step``); MuJoCo's *warnings* (a diverged state) are
counters in ``mjData``, read by the caller as before.
"""

from __future__ import annotations

import glob
import os
import sys

import llvmlite.binding as llvm
import mujoco
from numba import types

from chip_vla.runtime.errors import ChipRuntimeError


class MujocoLibraryError(ChipRuntimeError, ImportError):
    """The MuJoCo shared library of the installed ``mujoco`` wheel cannot be found or loaded."""


def library_path() -> str:
    """The MuJoCo shared library inside the installed ``mujoco`` package."""
    pkg = os.path.dirname(mujoco.__file__)
    pattern = {"darwin": "libmujoco*.dylib", "win32": "mujoco*.dll"}.get(sys.platform, "libmujoco.so*")
    hits = sorted(glob.glob(os.path.join(pkg, pattern)))
    if not hits:
        raise MujocoLibraryError(f"no {pattern} in {pkg}: reinstall the mujoco wheel (pip install --force-reinstall "
                                 f"mujoco=={mujoco.__version__}) or use ControllerConfig(impl='python')")
    return hits[-1]


try:
    llvm.load_library_permanently(library_path())
except RuntimeError as e:  # llvmlite reports a failed dlopen as RuntimeError
    raise MujocoLibraryError(f"cannot load {library_path()} for the compiled controller ({e}); "
                             f"use ControllerConfig(impl='python')") from e

_P = types.uint64  # an address (mjModel*, mjData*, mjtNum*)
_V2 = types.void(_P, _P)

mj_kinematics = types.ExternalFunction("mj_kinematics", _V2)
mj_comPos = types.ExternalFunction("mj_comPos", _V2)
mj_crb = types.ExternalFunction("mj_crb", _V2)
mj_comVel = types.ExternalFunction("mj_comVel", _V2)
mj_subtreeVel = types.ExternalFunction("mj_subtreeVel", _V2)
mj_step = types.ExternalFunction("mj_step", _V2)
mj_rne = types.ExternalFunction("mj_rne", types.void(_P, _P, types.int32, _P))  # (m, d, flg_acc, result)
mj_jacSite = types.ExternalFunction("mj_jacSite", types.void(_P, _P, _P, _P, types.int32))  # jacp, jacr, site
mj_mulM = types.ExternalFunction("mj_mulM", types.void(_P, _P, _P, _P))  # (m, d, res, vec)
mj_contactForce = types.ExternalFunction("mj_contactForce", types.void(_P, _P, types.int32, _P))  # (m, d, id, f6)
mju_mat2Quat = types.ExternalFunction("mju_mat2Quat", _V2)  # (quat, mat)
mju_subQuat = types.ExternalFunction("mju_subQuat", types.void(_P, _P, _P))  # (res, qa, qb)
