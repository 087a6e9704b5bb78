"""The fixed-base G1 upper body (waist + both arms) for CHIP's small-scale training.

Built from :func:`chip_vla.runtime.g1.build_spec` (mjlab's MJCF, armature, 3-point sites, motor
channels ``tau = ctrl - kp q - kd qdot`` with ``kd`` integrated implicitly) with the floating base
and the 12 leg joints removed: the pelvis is welded to the world at ``PELVIS_POS`` and the legs
are rigid (straight). 17 actuated joints remain, in chip_vla's MuJoCo order (waist yaw/roll/pitch,
left arm 7, right arm 7). Gains are SONIC's (``kp = armature w^2``, ``kd = 2 zeta armature w``) and the
action map is the learned controller's ``q* = default + 0.25 effort / kp * a``, so a policy trained
here runs unchanged through :class:`chip_vla.runtime.control.learned_controller.LearnedController`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from chip_vla.layout import JOINT_NAMES, POINTS
from chip_vla.runtime.control.sonic_layout import SONIC_DEFAULT_JOINT_POS, sonic_gains

UPPER = np.arange(12, 29)  # MuJoCo-order indices of the waist + arm joints (17)
UPPER_NAMES: tuple[str, ...] = tuple(JOINT_NAMES[i] for i in UPPER)
LEG_NAMES: tuple[str, ...] = JOINT_NAMES[:12]
PELVIS_POS = (0.0, 0.0, 1.0)  # world position of the welded pelvis [m] (legs clear of the floor)
WRIST_BODIES = ("left_wrist_yaw_link", "right_wrist_yaw_link")
PHYSICS_DT = 0.005  # [s]; SONIC's sim dt, 4 substeps per 50 Hz policy step


@dataclass(frozen=True)
class UpperBody:
    """Compiled model and the indices/constants the env needs (all arrays over the 17 joints)."""

    model: mujoco.MjModel
    qpos_adr: np.ndarray  # (17,)
    dof_adr: np.ndarray  # (17,)
    site_ids: np.ndarray  # (3,) in POINTS order (head, left_wrist, right_wrist)
    wrist_body_ids: np.ndarray  # (2,) left, right
    root_body: int
    default_q: np.ndarray  # (17,) SONIC default pose [rad]
    kp: np.ndarray  # (17,) [N m/rad]
    kd: np.ndarray  # (17,) [N m s/rad]
    action_scale: np.ndarray  # (17,) [rad per unit action]
    q_lower: np.ndarray  # (17,) joint limits [rad]
    q_upper: np.ndarray


@functools.cache
def build_upper_body(physics_dt: float = PHYSICS_DT) -> UpperBody:
    """Compile the fixed-base upper body once per process (~5 s: mjlab import + mesh load)."""
    from chip_vla.runtime.g1 import G1ModelConfig, build_spec

    spec = build_spec(G1ModelConfig(timestep=physics_dt))
    spec.delete(spec.joint("floating_base_joint"))
    spec.delete(spec.equality("base_assist"))
    for j in LEG_NAMES:
        spec.delete(spec.actuator(j.removesuffix("_joint")))
        spec.delete(spec.joint(j))
    spec.body("pelvis").pos = list(PELVIS_POS)
    m = spec.compile()
    gains = sonic_gains()
    act = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, j.removesuffix("_joint")) for j in UPPER_NAMES])
    m.actuator_biasprm[act, 1] = -gains.kp[UPPER]
    m.actuator_biasprm[act, 2] = -gains.kd[UPPER]
    if not np.array_equal(act, np.arange(17)):
        raise RuntimeError(f"upper-body actuators are not in joint order: {act}")
    jid = [m.joint(j).id for j in UPPER_NAMES]
    return UpperBody(
        model=m,
        qpos_adr=np.array([m.jnt_qposadr[i] for i in jid]),
        dof_adr=np.array([m.jnt_dofadr[i] for i in jid]),
        site_ids=np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, p) for p in POINTS]),
        wrist_body_ids=np.array([m.body(b).id for b in WRIST_BODIES]),
        root_body=m.body("pelvis").id,
        default_q=np.array(SONIC_DEFAULT_JOINT_POS)[UPPER],
        kp=gains.kp[UPPER].copy(), kd=gains.kd[UPPER].copy(), action_scale=gains.action_scale[UPPER].copy(),
        q_lower=np.array([m.jnt_range[i, 0] for i in jid]), q_upper=np.array([m.jnt_range[i, 1] for i in jid]))


def three_point_root(ub: UpperBody, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    """Measured 3-point positions (3, 3) and rotations (3, 3, 3) in the root frame, POINTS order."""
    R = d.xmat[ub.root_body].reshape(3, 3)
    p0 = d.xpos[ub.root_body]
    pos = (d.site_xpos[ub.site_ids] - p0) @ R  # rows: R^T (p - p0)
    rot = np.einsum("ji,njk->nik", R, d.site_xmat[ub.site_ids].reshape(3, 3, 3))
    return pos, rot


def apply_wrist_forces(ub: UpperBody, d: mujoco.MjData, forces: np.ndarray) -> None:
    """World forces (2, 3) [N] at the left/right wrist 3-point sites (body wrench incl. lever-arm torque)."""
    d.xfrc_applied[:] = 0.0
    for h, b in enumerate(ub.wrist_body_ids):
        f = forces[h]
        if f.any():
            d.xfrc_applied[b, :3] = f
            d.xfrc_applied[b, 3:] = np.cross(d.site_xpos[ub.site_ids[1 + h]] - d.xipos[b], f)
