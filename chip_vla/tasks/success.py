"""Success predicates and failure modes, checked every control step on a snapshot of the task state.

Predicates are small pure functions of a :class:`TaskState` (hand-made states in the tests); the
:class:`Evaluator` keeps what an episode must remember (ever lifted, how long the hands have been
off the box, the board ever dropped) and decides when an episode ends:

* success — ``wipe_whiteboard`` / ``hold_and_wipe``: every ink cell erased (``hold_and_wipe`` also
  needs the board never dropped); ``box_lift``: the box resting on the table top and released;
* immediate failures — ``nan`` (the physics diverged or the policy returned NaN), ``bad_action``
  (wrong action length, undecodable rotation), ``fell`` (pelvis below 0.35 m or tilted > 50°, the
  torso tilted > 60°, or the torso/head/pelvis resting on a fixed prop: the board, its tray, the table),
  ``board_dropped`` (the small board's weld broken/released), ``box_dropped`` (the box touches the
  floor), ``grasp_failed`` (the wiper of ``wipe_whiteboard`` fell to the floor or was lost);
* at the time limit — ``grasp_failed`` (wiper never held / box never lifted off the stand),
  ``timeout_ink_left_{visible,occluded,out_of_view}`` (see :mod:`chip_vla.tasks.visibility`),
  ``timeout_not_placed`` (box lifted but not resting on the table).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

FALL_HEIGHT_M = 0.35
FALL_TILT_COS = float(np.cos(np.deg2rad(50.0)))
# the torso: the box squat tilts it ~40 deg (pelvis pitched forward + a 0.3 rad lean), so 60 deg is a fall
FALL_TORSO_TILT_COS = float(np.cos(np.deg2rad(60.0)))


@dataclass(frozen=True)
class TaskState:
    """What the predicates look at, at one control step (world frame, SI units)."""

    time_s: float
    pelvis_height_m: float
    pelvis_up_z: float  # z component of the pelvis z axis (1 upright)
    held: tuple[str | None, str | None] = (None, None)  # welded object per hand
    ink_total: int = 0
    ink_left: int = 0
    # box_lift
    box_pos: tuple[float, float, float] | None = None
    box_speed_mps: float = 0.0
    box_bottom_z: float = 0.0  # lowest corner of the box
    box_on_table: bool = False  # box in contact with the table top
    box_on_floor: bool = False
    box_hand_contact: bool = False  # any hand link touches the box
    table_top_z: float = 0.0
    table_center: tuple[float, float] = (0.0, 0.0)
    table_half: tuple[float, float] = (0.0, 0.0)
    stand_top_z: float = 0.0
    # wipe_whiteboard: the tool
    wiper_on_floor: bool = False
    # the torso: a robot fallen forward onto the board can rest there with its pelvis fairly upright
    torso_up_z: float = 1.0  # z component of the torso link's z axis (1 upright)
    trunk_on_fixture: bool = False  # torso/head, waist or pelvis in contact with a fixed prop (not the floor)
    extra: Mapping[str, Any] = field(default_factory=dict)  # a plug-in kind's own signals (its TaskKind.observe)


# ----------------------------------------------------------------------------- predicates
def robot_fallen(s: TaskState) -> bool:
    """Pelvis low or tilted, torso tilted, or the trunk (torso, head, pelvis) leaning on a fixed prop."""
    return (s.pelvis_height_m < FALL_HEIGHT_M or s.pelvis_up_z < FALL_TILT_COS or s.torso_up_z < FALL_TORSO_TILT_COS
            or s.trunk_on_fixture)


def ink_all_erased(s: TaskState) -> bool:
    return s.ink_total > 0 and s.ink_left == 0


def ink_progress(s: TaskState) -> float:
    return 1.0 - s.ink_left / s.ink_total if s.ink_total else 0.0


def board_held(s: TaskState) -> bool:
    return s.held[0] == "board"


def box_lifted(s: TaskState, lift_m: float) -> bool:
    return s.box_bottom_z > s.stand_top_z + lift_m and not s.box_on_floor


def box_over_table(s: TaskState, margin_m: float = 0.0) -> bool:
    if s.box_pos is None:
        return False
    dx = abs(s.box_pos[0] - s.table_center[0])
    dy = abs(s.box_pos[1] - s.table_center[1])
    return dx <= s.table_half[0] - margin_m and dy <= s.table_half[1] - margin_m


def box_resting_on_table(s: TaskState, height_tol_m: float, max_speed_mps: float, margin_m: float = 0.0) -> bool:
    """Box bottom at the table top (within tol), centre over the top, in contact with it, still."""
    return (s.box_pos is not None and s.box_on_table and box_over_table(s, margin_m)
            and abs(s.box_bottom_z - s.table_top_z) <= height_tol_m and s.box_speed_mps <= max_speed_mps)


# ----------------------------------------------------------------------------- evaluator
@dataclass
class Verdict:
    done: bool
    success: bool
    failure_mode: str | None
    progress: float  # reward: task progress in [0, 1]


class Evaluator:
    """Per-episode success/failure bookkeeping (call :meth:`update` every control step).

    The shared part: a fallen robot ends the episode (``fell``) and the time limit ends it unsuccessfully.
    A task kind subclasses it with :meth:`check` (its success predicate and immediate failures),
    :meth:`progress` (the reward) and :meth:`timeout_mode` (why an episode that ran out of time failed).
    """

    def __init__(self, time_limit_s: float):
        self.time_limit_s = float(time_limit_s)
        self.success_time_s: float | None = None

    def progress(self, s: TaskState) -> float:
        return 0.0

    def check(self, s: TaskState) -> Verdict | None:
        """A verdict that ends the episode now, or None to go on (the time limit is applied after)."""
        return None

    def update(self, s: TaskState) -> Verdict:
        if robot_fallen(s):
            return Verdict(True, False, "fell", self.progress(s))
        v = self.check(s)
        if v is not None:
            if v.success:
                self.success_time_s = s.time_s
            return v
        return Verdict(s.time_s >= self.time_limit_s, False, None, self.progress(s))

    def timeout_mode(self, s: TaskState, ink_visibility=None) -> str:
        """The failure mode of an episode that reached the time limit."""
        return "timeout"


class InkEvaluator(Evaluator):
    """Wiping: success when every ink cell is erased; the board or the wiper can be lost on the way.

    ``board_in_left_hand``: the held board must stay welded (``board_dropped`` otherwise);
    ``wiper_can_fall``: the wiper on the floor ends the episode (``grasp_failed``).
    """

    def __init__(self, time_limit_s: float, board_in_left_hand: bool = False, wiper_can_fall: bool = False):
        super().__init__(time_limit_s)
        self.board_in_left_hand = board_in_left_hand
        self.wiper_can_fall = wiper_can_fall
        self.ever_held_wiper = False

    def progress(self, s: TaskState) -> float:
        return ink_progress(s)

    def check(self, s: TaskState) -> Verdict | None:
        if "wiper" in s.held:
            self.ever_held_wiper = True
        if self.board_in_left_hand and not board_held(s):
            return Verdict(True, False, "board_dropped", ink_progress(s))
        if self.wiper_can_fall and s.wiper_on_floor:
            return Verdict(True, False, "grasp_failed", ink_progress(s))
        if ink_all_erased(s):
            return Verdict(True, True, None, 1.0)
        return None

    def timeout_mode(self, s: TaskState, ink_visibility=None) -> str:
        if self.wiper_can_fall and not self.ever_held_wiper:
            return "grasp_failed"
        if ink_visibility is not None:
            return ink_visibility.failure_mode()
        return "timeout_ink_left_visible"


class BoxEvaluator(Evaluator):
    """``box_lift``: the box resting on the table top and released (``box`` is a ``BoxLiftSuccess``)."""

    def __init__(self, time_limit_s: float, box_success):
        super().__init__(time_limit_s)
        self.box = box_success
        self.ever_lifted = False
        self.released_since: float | None = None

    def progress(self, s: TaskState) -> float:
        b = self.box
        if box_resting_on_table(s, b.height_tol_m, b.max_speed_mps, b.edge_margin_m):
            return 1.0 if not s.box_hand_contact else 0.9
        if self.ever_lifted:
            return 0.75 if box_over_table(s) else 0.5
        return 0.0

    def check(self, s: TaskState) -> Verdict | None:
        b = self.box
        if s.box_on_floor:
            return Verdict(True, False, "box_dropped", self.progress(s))
        self.ever_lifted = self.ever_lifted or box_lifted(s, b.lift_m)
        resting = box_resting_on_table(s, b.height_tol_m, b.max_speed_mps, b.edge_margin_m)
        if resting and self.ever_lifted and not s.box_hand_contact:
            if self.released_since is None:
                self.released_since = s.time_s
            if s.time_s - self.released_since >= b.release_s:
                return Verdict(True, True, None, 1.0)
        else:
            self.released_since = None
        return None

    def timeout_mode(self, s: TaskState, ink_visibility=None) -> str:
        return "timeout_not_placed" if self.ever_lifted else "grasp_failed"
