"""Kind ``hold_and_wipe``: hold a small board rigidly in the left hand, wipe it with the right."""

from __future__ import annotations

from chip_vla.tasks.expert_wipe import HoldAndWipeExpert
from chip_vla.tasks.kind import TaskKind, register_kind
from chip_vla.tasks.scenes import HoldAndWipeScene
from chip_vla.tasks.spec import HoldAndWipeSpec
from chip_vla.tasks.success import InkEvaluator


class HoldAndWipe(TaskKind):
    id = "hold_and_wipe"
    spec_type = HoldAndWipeSpec
    failure_modes = ("board_dropped", "timeout_ink_left_visible", "timeout_ink_left_occluded",
                     "timeout_ink_left_out_of_view")
    objects_in_hand_at_reset = True

    def make_scene(self, spec, seed):
        return HoldAndWipeScene(spec, seed)

    def make_expert(self, spec, compliance=None):
        return HoldAndWipeExpert(spec, compliance)

    def make_evaluator(self, spec):
        return InkEvaluator(spec.time_limit_s, board_in_left_hand=True)


register_kind(HoldAndWipe())
