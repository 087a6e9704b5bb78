"""The collaborative-grasp objects (boxes and spheres of two sizes, after the paper's Tab. II) and their scene.

The paper names its objects by one size ("Box - 18 cm", "Sphere - 12 cm") and gives nothing else; here the
box size is its **height** (footprint 0.50 m between the robots x 0.40 m across) and the sphere size its
**radius**. Each object rests on a narrow pedestal (so the robots can stand up to grasp it and the knees are
below its bottom) with its grasp height near the standing robots' wrists. Masses are fixed per object and
chosen below the planner's friction budget at 1/k = 0.04 m/N (:mod:`chip_vla.tasks.collab.planner`
prints it); the grasp is friction only (no weld).

Surfaces are given as a signed distance, an outward normal and a 2-parameter surface map, which is what
the grasp planner optimises over.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import mujoco
import numpy as np

from chip_vla.rotations import yaw_matrix
from chip_vla.runtime.g1 import WORLD_CONAFFINITY, WORLD_CONTYPE, Scene, add_static_box
from chip_vla.tasks.errors import TaskError

OBJECT_BODY = "collab_object"
PEDESTAL_BODY = "collab_pedestal"
CRADLE_FRACTION = 0.5  # a sphere rests on a square cradle of inner half width this x its radius


class UnknownObjectError(TaskError, KeyError):
    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


@dataclass(frozen=True)
class CollabObject:
    """One graspable object. Frame: centre at ``pos``, yaw ``yaw`` about world z."""

    name: str
    shape: Literal["box", "sphere"]
    half: tuple[float, float, float]  # box half sizes (x between the robots, y across, z) [m]; sphere: (r, r, r)
    mass: float  # [kg]
    friction: float = 1.0  # sliding friction of its surface (MuJoCo takes the larger of the two geoms')
    centre_height: float = 0.88  # height of its centre above the floor when resting [m]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)  # world position of the centre [m] (set by with_pose)
    yaw: float = 0.0  # [rad]

    @property
    def bottom_z(self) -> float:
        return self.centre_height - self.half[2]

    def with_pose(self, xy: tuple[float, float], yaw: float) -> CollabObject:
        return replace(self, pos=(float(xy[0]), float(xy[1]), self.centre_height), yaw=float(yaw))

    # ---------------------------------------------------------------- geometry (world frame)
    def _R(self) -> np.ndarray:
        return yaw_matrix(self.yaw)

    def to_local(self, p_w: np.ndarray) -> np.ndarray:
        return (np.asarray(p_w, float) - np.asarray(self.pos)) @ self._R()

    def signed_distance(self, p_w: np.ndarray) -> float:
        """Distance of a world point to the surface [m] (negative inside)."""
        q = self.to_local(p_w)
        if self.shape == "sphere":
            return float(np.linalg.norm(q) - self.half[0])
        d = np.abs(q) - np.asarray(self.half)
        return float(np.linalg.norm(np.maximum(d, 0.0)) + min(float(np.max(d)), 0.0))

    def surface(self, side: int, u: float, v: float) -> tuple[np.ndarray, np.ndarray]:
        """Point and outward unit normal (world) of the surface facing robot ``side`` (0: the -x side, 1: +x).

        Box: the x face, ``u`` across (y) and ``v`` up (z), both in [-1, 1] of the face's half sizes.
        Sphere: ``u`` azimuth and ``v`` elevation [rad] about the direction toward the robot.
        """
        sgn = -1.0 if side == 0 else 1.0
        if self.shape == "box":
            hx, hy, hz = self.half
            p = np.array([sgn * hx, u * hy, v * hz])
            n = np.array([sgn, 0.0, 0.0])
        else:
            r = self.half[0]
            n = np.array([sgn * np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)])
            p = r * n
        R = self._R()
        return np.asarray(self.pos) + R @ p, R @ n

    def volume(self) -> float:
        return float(8 * np.prod(self.half)) if self.shape == "box" else float(4 / 3 * np.pi * self.half[0] ** 3)


def _box(name: str, height: float, mass: float) -> CollabObject:
    return CollabObject(name, "box", (0.25, 0.20, height / 2), mass, centre_height=0.86 + (height - 0.18) / 4)


def _sphere(name: str, radius: float, mass: float, centre: float) -> CollabObject:
    return CollabObject(name, "sphere", (radius, radius, radius), mass, centre_height=centre)


OBJECTS: dict[str, CollabObject] = {
    "box18": _box("box18", 0.18, 0.5),
    "box35": _box("box35", 0.35, 0.6),
    "sphere12": _sphere("sphere12", 0.12, 0.3, 0.86),
    "sphere35": _sphere("sphere35", 0.35, 0.5, 0.90),
}


def get_object(name: str) -> CollabObject:
    if name not in OBJECTS:
        raise UnknownObjectError(f"unknown collaborative object {name!r}; objects are: {', '.join(OBJECTS)}")
    return OBJECTS[name]


class CollabScene(Scene):
    """Adds the object (free body) on its pedestal (static, narrower than the object) to the world."""

    def __init__(self, obj: CollabObject, pedestal_half: float = 0.08, transport_m: float = 0.0):
        self.obj = obj
        self.pedestal_half = pedestal_half
        self.transport_m = transport_m  # > 0: a destination pedestal this far along world +y [m]

    def support_top(self) -> float:
        """Height of the pedestal's top [m]: the object's bottom (box), or where a sphere's cradle begins."""
        o = self.obj
        if o.shape == "box":
            return o.bottom_z
        r = o.half[0]
        return o.centre_height - float(np.sqrt(r * r - (CRADLE_FRACTION * r) ** 2))

    def _support(self, spec: mujoco.MjSpec, name: str, x: float, y: float) -> None:
        o = self.obj
        top = self.support_top()
        add_static_box(spec, name, (self.pedestal_half, self.pedestal_half, top / 2), (x, y, top / 2),
                       rgba=(0.45, 0.45, 0.5, 1))
        if o.shape == "sphere":  # a square cradle: the sphere rests on four inner edges (it would roll off a flat top)
            a, t = CRADLE_FRACTION * o.half[0], 0.01
            for k, (dx, dy) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1))):
                size = (t, a + 2 * t, t) if dx else (a + 2 * t, t, t)
                add_static_box(spec, f"{name}_cradle{k}", size, (x + dx * (a + t), y + dy * (a + t), top - t),
                               rgba=(0.45, 0.45, 0.5, 1))

    def populate(self, spec: mujoco.MjSpec) -> None:
        o = self.obj
        self._support(spec, PEDESTAL_BODY, o.pos[0], o.pos[1])
        if self.transport_m > 0:
            self._support(spec, f"{PEDESTAL_BODY}_dest", o.pos[0], o.pos[1] + self.transport_m)
        body = spec.worldbody.add_body(name=OBJECT_BODY, pos=list(o.pos),
                                       quat=[np.cos(o.yaw / 2), 0.0, 0.0, np.sin(o.yaw / 2)])
        body.add_freejoint(name=f"{OBJECT_BODY}_free")
        kind = mujoco.mjtGeom.mjGEOM_BOX if o.shape == "box" else mujoco.mjtGeom.mjGEOM_SPHERE
        size = list(o.half) if o.shape == "box" else [o.half[0], 0.0, 0.0]
        body.add_geom(name=f"{OBJECT_BODY}_geom", type=kind, size=size, mass=o.mass, rgba=[0.85, 0.55, 0.25, 1],
                      friction=[o.friction, 0.005, 0.0001], condim=4, contype=WORLD_CONTYPE,
                      conaffinity=WORLD_CONAFFINITY)
