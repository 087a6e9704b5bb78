"""Kind ``wipe_whiteboard``: walk to a large whiteboard, grasp the wiper from its tray, erase every ink cell."""

from __future__ import annotations

from chip_vla.tasks.contacts import Contacts
from chip_vla.tasks.expert_whiteboard import WipeWhiteboardExpert
from chip_vla.tasks.kind import KindMonitor, TaskKind, register_kind
from chip_vla.tasks.props import geom_id
from chip_vla.tasks.scenes import WipeWhiteboardScene
from chip_vla.tasks.spec import WipeWhiteboardSpec
from chip_vla.tasks.success import InkEvaluator


class _WiperMonitor(KindMonitor):
    def __init__(self, env) -> None:
        self.floor = geom_id(env.m, "floor")
        self.wiper = [geom_id(env.m, n) for n in ("wiper_pad", "wiper_handle")]

    def observe(self, contacts: Contacts) -> dict:
        return {"wiper_on_floor": contacts.geom_pair(self.floor, self.wiper)}


class WipeWhiteboard(TaskKind):
    id = "wipe_whiteboard"
    spec_type = WipeWhiteboardSpec
    failure_modes = ("grasp_failed", "timeout_ink_left_visible", "timeout_ink_left_occluded",
                     "timeout_ink_left_out_of_view")

    def make_scene(self, spec, seed):
        return WipeWhiteboardScene(spec, seed)

    def make_expert(self, spec, compliance=None):
        return WipeWhiteboardExpert(spec, compliance)

    def make_evaluator(self, spec):
        return InkEvaluator(spec.time_limit_s, wiper_can_fall=True)

    def monitor(self, env):
        return _WiperMonitor(env)


register_kind(WipeWhiteboard())
