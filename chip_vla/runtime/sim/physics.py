"""MuJoCo backend of the G1: applies motor commands, steps physics, exposes proprioception.

The sim is also where the **base assist** lives (a named sim shortcut, off unless asked for): an
"elastic band" spring-damper wrench on the pelvis toward the planner's root path, like common G1
sims. Modes: ``off``; ``walk`` (only while the planner translates/turns — never while standing or
squatting); ``hold`` (always, e.g. to pin the pelvis in a force test). Every output that depends
on it reports :attr:`G1Sim.assists`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from chip_vla.layout import POINTS
from chip_vla.rotations import matrix_to_rot6d
from chip_vla.runtime.control.types import MotorCommand, Proprio
from chip_vla.runtime.errors import ChipRuntimeError
from chip_vla.runtime.g1 import ASSIST_ANCHOR, ASSIST_WELD, G1Model
from chip_vla.runtime.sim.coupled_step import step_coupled

AssistMode = Literal["off", "walk", "hold"]


_BAD_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                 mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADCTRL)


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` as a slice when it is a contiguous ascending range (indexing by it then needs a copy)."""
    idx = np.asarray(idx)
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class SimulationError(ChipRuntimeError, RuntimeError):
    """The physics diverged (NaN/inf in the state) or the sim was misused."""


@dataclass(frozen=True)
class BaseAssistConfig:
    """The base assist: a soft weld (MuJoCo equality, solved implicitly) of the pelvis to a mocap anchor."""

    mode: AssistMode = "off"
    timeconst: float = 0.04  # weld softness: solref time constant [s] (larger = softer band)
    release_after_s: float = 1.5  # mode 'walk': keep the band this long after the motion ends [s]

    def __post_init__(self) -> None:
        if self.mode not in ("off", "walk", "hold"):
            raise ValueError(f"BaseAssistConfig.mode must be 'off', 'walk' or 'hold', got {self.mode!r}")
        if self.timeconst <= 0:
            raise ValueError(f"BaseAssistConfig.timeconst must be > 0 s, got {self.timeconst}")


class G1Sim:
    """One simulated G1 in a scene.

    ``coupling_impl``: ``"compiled"`` (default) runs the physics substeps with the arm coupling in a numba
    kernel (:mod:`chip_vla.runtime.sim.coupled_step`); ``"python"`` is the reference loop.
    """

    def __init__(self, g1: G1Model, assist: BaseAssistConfig | None = None, coupling_impl: str = "compiled"):
        if coupling_impl not in ("compiled", "python"):
            raise ValueError(f"G1Sim coupling_impl must be 'compiled' or 'python', got {coupling_impl!r}")
        self.coupling_impl = coupling_impl
        self.g1 = g1
        self.m = g1.model
        self.d = mujoco.MjData(self.m)
        self.assist_cfg = assist or BaseAssistConfig()
        self._act_ids = np.arange(self.m.nu)
        self.external_force = np.zeros((2, 3))  # world-frame force at each wrist site [N]
        self.assist_active = False
        self._assist_target: tuple[np.ndarray, float] | None = None
        self._wrist_bodies = [g1.body(f"{s}_wrist_yaw_link") for s in ("left", "right")]
        self._wrist_sites = [g1.site(n) for n in ("left_wrist", "right_wrist")]
        self._weld = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_EQUALITY, ASSIST_WELD)
        self._mocap = self.m.body_mocapid[g1.body(ASSIST_ANCHOR)]
        self._coupling: list = []
        self._coupling_layout: tuple | None = None  # (joint arrays, span, slots, qpos slice, dof slice)
        self._qpos, self._qvel = self.d.qpos, self.d.qvel  # views into d, read every step
        self._jq, self._jd = (_as_slice(a) for a in (g1.joint_qpos, g1.joint_dof))  # slices where contiguous
        self._biasprm, self._ctrl = self.m.actuator_biasprm, self.d.ctrl
        self._warn_ix = np.array([int(w) for w in _BAD_WARNINGS])
        self._last_motion_t = -1e9
        self._ctrl0 = np.zeros(self.m.nu)
        self.m.eq_solref[self._weld] = [self.assist_cfg.timeconst, 1.0]
        self.reset()

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        return float(self.d.time)

    @property
    def assists(self) -> dict[str, str | bool]:
        """Which sim shortcuts are configured / were active in the last step (reported in outputs)."""
        return {"base_assist": self.assist_cfg.mode, "base_assist_active": self.assist_active}

    def reset(self, qpos: np.ndarray | None = None) -> Proprio:
        mujoco.mj_resetData(self.m, self.d)
        self.d.qpos[:] = self.g1.home_qpos if qpos is None else qpos
        self.external_force[:] = 0
        self.assist_active = False
        self._assist_target = None
        self.d.eq_active[self._weld] = 0
        self._last_motion_t = -1e9
        self._bad_counts = self.d.warning.number[self._warn_ix].tolist()
        mujoco.mj_forward(self.m, self.d)
        return self.proprio()

    def proprio(self) -> Proprio:
        qpos, qvel = self._qpos, self._qvel
        return Proprio(q=qpos[self._jq].copy(), dq=qvel[self._jd].copy(), base_pos=qpos[0:3].copy(),
                       base_quat=qpos[3:7].copy(), base_linvel=qvel[0:3].copy(), base_angvel=qvel[3:6].copy(),
                       time=float(self.d.time))

    def three_point_r(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured 3-point poses in the root frame: pos (3, 3), rot (3, 3, 3)."""
        d = self.d
        Rr = d.xmat[self.g1.root_body].reshape(3, 3)
        pr = d.xpos[self.g1.root_body]
        pos = np.stack([Rr.T @ (d.site_xpos[self.g1.site(n)] - pr) for n in POINTS])
        rot = np.stack([Rr.T @ d.site_xmat[self.g1.site(n)].reshape(3, 3) for n in POINTS])
        return pos, rot

    def three_point_vector(self) -> np.ndarray:
        pos, rot = self.three_point_r()
        return np.concatenate([np.concatenate([pos[i], matrix_to_rot6d(rot[i])]) for i in range(3)])

    def pelvis_height(self) -> float:
        return float(self.d.xpos[self.g1.root_body][2])

    # ------------------------------------------------------------------ commands
    def apply(self, cmd: MotorCommand) -> None:
        """Set the 29 motor channels: tau = kp (q - q_m) + kd (dq - dq_m) + tau_ff, clipped by the motors."""
        self._biasprm[:, 1] = -cmd.kp
        self._biasprm[:, 2] = -cmd.kd
        self._ctrl0 = cmd.kp * cmd.q + cmd.kd * cmd.dq + cmd.tau
        self._ctrl[:] = self._ctrl0
        self._coupling = self._merge_coupling(cmd)

    def _merge_coupling(self, cmd: MotorCommand) -> list:
        """All coupling blocks as one dense block over the span of their joints (one matvec per step)."""
        if not cmd.coupling:
            return []
        joints = tuple(idx for idx, _, _ in cmd.coupling)
        cached = self._coupling_layout
        if cached is None or len(cached[0]) != len(joints) or any(
                a is not b for a, b in zip(cached[0], joints, strict=True)):
            # the controller sends the same joint-index arrays every step: the layout is worked out once
            cached = self._coupling_layout = (joints, *self._coupling_slots(joints))
        _, span, slots, qs, ds = cached
        n_span = span.stop - span.start
        C = np.zeros((n_span, n_span))
        E = np.zeros((n_span, n_span))
        for slot, (_, Ci, Ei) in zip(slots, cmd.coupling, strict=True):
            C[slot] = Ci
            E[slot] = Ei
        return [(span, C, E, cmd.q[span].copy(), cmd.dq[span].copy(), qs, ds)]

    def _coupling_slots(self, joints: tuple[np.ndarray, ...]) -> tuple[slice, list, slice, slice]:
        """Where each coupling block goes in the merged block: (joint span, per-block index, qpos, dof slices)."""
        lo = min(int(idx.min()) for idx in joints)
        hi = max(int(idx.max()) for idx in joints) + 1
        slots = []
        for idx in joints:
            i0, n = int(idx[0]) - lo, len(idx)
            if n and int(idx[-1]) - int(idx[0]) == n - 1 and bool(np.all(np.diff(idx) == 1)):  # contiguous: slices
                slots.append((slice(i0, i0 + n), slice(i0, i0 + n)))
            else:
                ii = np.asarray(idx) - lo
                slots.append(np.ix_(ii, ii))
        qa, da = self.g1.joint_qpos, self.g1.joint_dof
        qs = slice(int(qa[lo]), int(qa[hi - 1]) + 1)
        ds = slice(int(da[lo]), int(da[hi - 1]) + 1)
        if qs.stop - qs.start != hi - lo or ds.stop - ds.start != hi - lo:
            raise SimulationError("coupled joints must have contiguous qpos/dof addresses")
        return slice(lo, hi), slots, qs, ds

    def set_assist_target(self, root_pos_w: np.ndarray, root_yaw: float, active: bool) -> None:
        """Where the base assist pulls the pelvis (the planner's root path); ``active`` for mode 'walk'.

        In mode ``hold`` the anchor stays where the pelvis was when the hold began.
        """
        mode = self.assist_cfg.mode
        d = self.d
        if active:
            self._last_motion_t = float(d.time)
        recently = float(d.time) - self._last_motion_t <= self.assist_cfg.release_after_s
        on = mode == "hold" or (mode == "walk" and recently)
        if on and not self.assist_active:
            # engage without a jump: relative pose zero, anchor at the pelvis
            b = self.g1.root_body
            d.mocap_pos[self._mocap] = d.xpos[b]
            d.mocap_quat[self._mocap] = d.xquat[b]
            self.m.eq_data[self._weld, 0:10] = [0, 0, 0, 0, 0, 0, 1, 0, 0, 0]  # anchor, relpos, relquat
        if on and mode == "walk":
            d.mocap_pos[self._mocap] = root_pos_w
            d.mocap_quat[self._mocap] = [np.cos(root_yaw / 2), 0, 0, np.sin(root_yaw / 2)]
        d.eq_active[self._weld] = int(on)
        self.assist_active = on
        self._assist_target = (np.asarray(root_pos_w, float).copy(), float(root_yaw))

    def _apply_wrenches(self) -> None:
        d = self.d
        d.qfrc_applied[:] = 0.0
        for k in range(2):
            f = self.external_force[k]
            if f.any():
                mujoco.mj_applyFT(self.m, d, f, np.zeros(3), d.site_xpos[self._wrist_sites[k]],
                                  self._wrist_bodies[k], d.qfrc_applied)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps with the current motor command; raise on divergence."""
        self._apply_wrenches()
        if self._coupling and self.coupling_impl == "compiled":
            d = self.d
            for idx, C, E, q0, dq0, qadr, dadr in self._coupling:  # one merged block
                step_coupled(self.m._address, d._address, n, d.ctrl, self._ctrl0, idx.start, C, E, q0, dq0,
                             d.qpos, d.qvel, qadr.start, dadr.start)
        elif self._coupling:
            d = self.d
            for _ in range(n):
                for idx, C, E, q0, dq0, qadr, dadr in self._coupling:
                    d.ctrl[idx] = self._ctrl0[idx] + C @ (q0 - d.qpos[qadr]) + E @ (dq0 - d.qvel[dadr])
                mujoco.mj_step(self.m, d)
        else:
            mujoco.mj_step(self.m, self.d, nstep=n)
        # MuJoCo resets the data by itself when the state blows up; its warning counters tell
        counts = self.d.warning.number[self._warn_ix].tolist()
        if counts != self._bad_counts or not (np.isfinite(self._qpos).all() and np.isfinite(self._qvel).all()):
            what = [w.name for w, a, b in zip(_BAD_WARNINGS, counts, self._bad_counts, strict=True) if a != b]
            self._bad_counts = counts
            raise SimulationError(f"simulation diverged at t={self.d.time:.3f} s (NaN/inf/huge values: "
                                  f"{', '.join(what) or 'state'}); the trial cannot continue")
