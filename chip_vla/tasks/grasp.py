"""The grasp assist of the tools and the small board: a weld made when a closing hand touches a handle.

The G1 model has no finger actuators (rubber hands), so hand closure drives this model
(DESIGN.md, "Compliant local controller"), checked every control step:

* **grasp** — hand closure > ``close_threshold`` and one of the hand's collision geoms within
  ``touch_distance_m`` of the object's handle (``mj_geomDistance``) → the object's weld equality
  (hand body ↔ object body) is activated at runtime (``d.eq_active``) with the current relative
  pose as its reference, so nothing jumps;
* **release** — closure ≤ the threshold → the weld is deactivated;
* **break** — the translational force through the weld (its first three constraint rows of
  ``efc_force``, world frame [N]) above ``break_force_n`` for ``break_hold_s`` (a sustained overload,
  not a 10 ms impact spike; 0 breaks on the first sample) → the weld is deactivated and the hand
  must open (closure ≤ threshold) before it can grasp again. A board can be dropped and a grasp can
  fail.

Contacts between an object and the links of the hand that holds it are excluded in the model (the
weld carries that interaction; penetrating rubber-hand contacts would fight it). ``assist=False``
switches the model off (nothing is ever welded); outputs report the switch and every event.
The box of ``box_lift`` is not graspable here: it is held by friction alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from chip_vla.tasks.spec import GraspSpec

HAND_INDEX = {"left": 0, "right": 1}


@dataclass
class Graspable:
    """An object with a handle that one hand may weld to."""

    name: str
    hand: str  # 'left' or 'right'
    body: int
    handle_geoms: list[int]
    eq: int  # weld equality id (body1 = hand body, body2 = object body)


@dataclass
class GraspEvent:
    time: float
    hand: str
    obj: str
    what: str  # 'grasp', 'release', 'break'
    force_n: float = 0.0


@dataclass
class GraspState:
    held: list[str | None] = field(default_factory=lambda: [None, None])  # object per hand
    must_open: list[bool] = field(default_factory=lambda: [False, False])
    events: list[GraspEvent] = field(default_factory=list)
    peak_weld_force_n: float = 0.0
    over_since: list[float | None] = field(default_factory=lambda: [None, None])  # overload start per hand


class GraspModel:
    """Runtime grasp assist over a model's graspables (see module doc)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, spec: GraspSpec, graspables: list[Graspable],
                 hand_bodies: tuple[int, int], hand_geoms: tuple[list[int], list[int]]):
        self.m, self.d = model, data
        self.spec = spec
        self.objects = {g.name: g for g in graspables}
        self.hand_bodies = hand_bodies
        self.hand_geoms = hand_geoms
        self.state = GraspState()
        self._fromto = np.zeros(6)
        for g in graspables:
            model.eq_solref[g.eq] = [spec.timeconst_s, 1.0]
            data.eq_active[g.eq] = 0

    # ------------------------------------------------------------------ queries
    def holding(self, hand: int) -> str | None:
        return self.state.held[hand]

    def grasp_vector(self) -> np.ndarray:
        """(2,) 1.0 where a hand holds an object by the weld (the state's grasp entries)."""
        return np.array([float(h is not None) for h in self.state.held])

    def handle_distance(self, hand: int, obj: Graspable) -> float:
        """Smallest distance [m] between the hand's collision geoms and the object's handle (<0: overlap)."""
        best = np.inf
        for hg in self.hand_geoms[hand]:
            for og in obj.handle_geoms:
                dist = mujoco.mj_geomDistance(self.m, self.d, hg, og, self.spec.touch_distance_m + 0.05, self._fromto)
                best = min(best, dist)
        return float(best)

    def weld_force(self, obj: Graspable) -> float:
        """Norm of the translational constraint force through the object's weld [N] (0 if inactive)."""
        d = self.d
        if not d.eq_active[obj.eq]:
            return 0.0
        # the equality rows come first in the constraint arrays, each constraint's rows consecutive
        ids = d.efc_id[: int(d.ne)].tolist()
        if obj.eq not in ids:
            return 0.0
        r0 = ids.index(obj.eq)
        if ids[r0:r0 + 3] != [obj.eq] * 3 or d.efc_type[r0] != mujoco.mjtConstraint.mjCNSTR_EQUALITY:
            return 0.0
        return float(np.linalg.norm(d.efc_force[r0:r0 + 3]))

    # ------------------------------------------------------------------ actions
    def attach(self, hand: int, name: str) -> None:
        """Weld ``name`` to ``hand`` now with the current relative pose (an object placed in hand at reset).

        Does nothing when the assist is off (the object then simply falls)."""
        if not self.spec.assist:
            return
        obj = self.objects[name]
        self._activate(obj)
        self.state.held[hand] = name
        self.state.events.append(GraspEvent(float(self.d.time), obj.hand, name, "grasp"))

    def _activate(self, obj: Graspable) -> None:
        m, d = self.m, self.d
        b1, b2 = self.hand_bodies[HAND_INDEX[obj.hand]], obj.body
        # relpose = pose of body2 in body1's frame; anchor at body2's origin
        R1 = d.xmat[b1].reshape(3, 3)
        rel_pos = R1.T @ (d.xpos[b2] - d.xpos[b1])
        q1inv = np.empty(4)
        mujoco.mju_negQuat(q1inv, d.xquat[b1])
        rel_q = np.empty(4)
        mujoco.mju_mulQuat(rel_q, q1inv, d.xquat[b2])
        m.eq_data[obj.eq, 0:3] = 0.0
        m.eq_data[obj.eq, 3:6] = rel_pos
        m.eq_data[obj.eq, 6:10] = rel_q
        m.eq_data[obj.eq, 10] = 1.0  # torquescale
        d.eq_active[obj.eq] = 1

    def _deactivate(self, hand: int, obj: Graspable, what: str, force: float = 0.0) -> None:
        self.d.eq_active[obj.eq] = 0
        self.state.held[hand] = None
        self.state.events.append(GraspEvent(float(self.d.time), obj.hand, obj.name, what, force))

    def update(self, closure: np.ndarray) -> None:
        """Apply the grasp rules for the commanded closure (2,) (call after each control step)."""
        st = self.state
        thr = self.spec.close_threshold
        for hand in (0, 1):
            closed = float(closure[hand]) > thr
            name = st.held[hand]
            if name is not None:
                obj = self.objects[name]
                f = self.weld_force(obj)
                st.peak_weld_force_n = max(st.peak_weld_force_n, f)
                now = float(self.d.time)
                if f > self.spec.break_force_n:
                    if st.over_since[hand] is None:
                        st.over_since[hand] = now
                else:
                    st.over_since[hand] = None
                if st.over_since[hand] is not None and now - st.over_since[hand] >= self.spec.break_hold_s - 1e-9:
                    self._deactivate(hand, obj, "break", f)
                    st.must_open[hand] = True
                    st.over_since[hand] = None
                elif not closed:
                    self._deactivate(hand, obj, "release")
                continue
            if not closed:
                st.must_open[hand] = False
                continue
            if st.must_open[hand] or not self.spec.assist:
                continue
            for obj in self.objects.values():
                if HAND_INDEX[obj.hand] != hand or any(obj.name == h for h in st.held):
                    continue
                if self.handle_distance(hand, obj) <= self.spec.touch_distance_m:
                    self._activate(obj)
                    st.held[hand] = obj.name
                    st.events.append(GraspEvent(float(self.d.time), obj.hand, obj.name, "grasp"))
                    break
