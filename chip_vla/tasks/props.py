"""Props shared by the task scenes: a wiper, a writable board with ink, the hand links, frames.

Every prop collides with the robot and the world (``contype=1, conaffinity=3``, see
:mod:`chip_vla.runtime.g1`). A graspable prop gets a weld equality to its hand's ``*_wrist_yaw_link``
(inactive until the grasp model makes it) and contact exclusions with that hand's links.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from chip_vla.runtime.g1 import WORLD_CONAFFINITY, WORLD_CONTYPE
from chip_vla.tasks.ink import BOARD_RGBA, add_ink_geoms
from chip_vla.tasks.spec import WiperSpec

HAND_LINKS = ("wrist_roll_link", "wrist_pitch_link", "wrist_yaw_link")
WIPER_RGBA = (0.15, 0.35, 0.75, 1.0)
PAD_RGBA = (0.25, 0.25, 0.28, 1.0)


def hand_body(side: str) -> str:
    return f"{side}_wrist_yaw_link"


def hand_geoms(side: str) -> tuple[str, ...]:
    """The collision geoms of a hand (the rubber hand capsule and the wrist capsule)."""
    return (f"{side}_hand_collision", f"{side}_wrist_collision")


def palm_flat_rotation(model: mujoco.MjModel, side: str) -> np.ndarray:
    """World orientation (3, 3) of a wrist site that lays the hand's collision capsule along world +x.

    The G1's rubber-hand capsule is tilted ~14 deg from the hand's x axis (in the hand's x-y plane);
    with this rotation the capsule lies flat against a face normal to y (a box side), so the palm
    touches along a line instead of at its tip. z stays up.
    """
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{side}_hand_collision")
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, model.geom_quat[i])
    a = -R.reshape(3, 3)[:, 2]  # capsule axis toward the fingertips, hand frame
    th = -float(np.arctan2(a[1], a[0]))
    c, s = np.cos(th), np.sin(th)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_from_axes(x: Sequence[float], y: Sequence[float]) -> np.ndarray:
    """Quaternion wxyz of the frame whose x and y axes (world) are given (y is orthogonalised)."""
    x = np.asarray(x, float) / np.linalg.norm(x)
    y = np.asarray(y, float) - x * float(np.dot(x, y))
    y /= np.linalg.norm(y)
    R = np.column_stack([x, y, np.cross(x, y)])
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, R.reshape(9))
    return q


def weld_name(obj: str) -> str:
    return f"grasp_{obj}"


def make_graspable(spec: mujoco.MjSpec, obj: str, side: str) -> None:
    """Add the (inactive) weld of body ``obj`` to ``side``'s hand and exclude their contacts."""
    eq = spec.add_equality(name=weld_name(obj), type=mujoco.mjtEq.mjEQ_WELD, name1=hand_body(side), name2=obj,
                           objtype=mujoco.mjtObj.mjOBJ_BODY)
    eq.active = False
    for link in HAND_LINKS:
        spec.add_exclude(bodyname1=f"{side}_{link}", bodyname2=obj)


def add_wiper(spec: mujoco.MjSpec, name: str, w: WiperSpec, mass: float, pos: Sequence[float],
              quat: Sequence[float]) -> None:
    """A free wiper: the pad (erasing face at local -z) and a handle sticking out along local +z.

    Pad: local x = its length, y = its width, z = its thickness. The handle's bottom is flush with the
    pad's lower (-y) edge so the wiper rests stably on a ledge on both.
    """
    pl, pw, pt = w.pad_size_m
    hl, hw, hh = w.handle_size_m
    body = spec.worldbody.add_body(name=name, pos=list(pos), quat=list(quat))
    body.add_freejoint(name=f"{name}_free")
    pad_mass = 0.6 * mass
    body.add_geom(name=f"{name}_pad", type=mujoco.mjtGeom.mjGEOM_BOX, size=[pl / 2, pw / 2, pt / 2],
                  rgba=list(PAD_RGBA), mass=pad_mass, friction=[w.friction, 0.005, 0.0001], condim=3,
                  contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY)
    body.add_geom(name=f"{name}_handle", type=mujoco.mjtGeom.mjGEOM_BOX, size=[hl / 2, hw / 2, hh / 2],
                  pos=[0.0, -(pw / 2 - hw / 2), pt / 2 + hh / 2], rgba=list(WIPER_RGBA), mass=mass - pad_mass,
                  friction=[1.0, 0.005, 0.0001], condim=3, contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY)


def handle_center_local(w: WiperSpec) -> np.ndarray:
    """Centre of the wiper handle in the wiper body frame [m]."""
    _, pw, pt = w.pad_size_m
    _, hw, hh = w.handle_size_m
    return np.array([0.0, -(pw / 2 - hw / 2), pt / 2 + hh / 2])


def add_board(spec: mujoco.MjSpec, name: str, size: Sequence[float], pos: Sequence[float], quat: Sequence[float],
              cells_uv: np.ndarray, cell_size: float, mass: float | None = None,
              friction: float = 0.4) -> mujoco.MjsBody:
    """A board (box of full ``size``: u, v, thickness) whose surface is at local z = +thickness/2, with ink.

    ``mass=None``: fixed to the world; else a free body of that mass.
    """
    body = spec.worldbody.add_body(name=name, pos=list(pos), quat=list(quat))
    kw = {}
    if mass is not None:
        body.add_freejoint(name=f"{name}_free")
        kw["mass"] = mass
    body.add_geom(name=f"{name}_surface", type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in size],
                  rgba=list(BOARD_RGBA), friction=[friction, 0.005, 0.0001], condim=3,
                  contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY, **kw)
    add_ink_geoms(body, name, cells_uv, cell_size, size[2] / 2)
    return body


def geom_id(model: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
    if i < 0:
        raise KeyError(f"model has no geom {name!r}")
    return int(i)


def ink_geom_ids(model: mujoco.MjModel, board: str) -> list[int]:
    pre = f"{board}_ink"
    return [g for g in range(model.ngeom) if model.geom(g).name.startswith(pre)]
