"""Which controller drives the robot: the choice (``--controller model|learned``) and the one place that builds it.

* ``model`` (default): :class:`~chip_vla.runtime.control.controller.ModelBasedController`, the compliant
  model-based controller (task-space impedance arms, IK waist, planner legs).
* ``learned``: a learned CHIP controller from an ONNX file (``onnx``) for the waist and arms, with the
  model-based legs / planner (:class:`~chip_vla.runtime.control.hybrid.HybridController`), behind the same
  :class:`~chip_vla.runtime.control.controller.LocalController` Protocol. The runner, the experts and
  the evaluator see only the Protocol, so either runs every task.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from chip_vla.runtime.control.config import IMPLS, ControllerConfig
from chip_vla.runtime.control.controller import LocalController, ModelBasedController
from chip_vla.runtime.control.hybrid import make_learned_controller
from chip_vla.runtime.errors import ChipRuntimeError
from chip_vla.runtime.g1 import G1Model

CONTROLLERS = ("model", "learned")


class ControllerChoiceError(ChipRuntimeError, ValueError):
    """An unknown controller kind, or a learned controller without its policy file."""


@dataclass(frozen=True)
class ControllerChoice:
    """The controller backend of a sim episode (picklable: it travels to eval workers)."""

    kind: str = "model"  # 'model' | 'learned'
    onnx: str | None = None  # 'learned': the controller policy file (e.g. bench/chip_policies/chip.onnx)
    # 'model': "compiled" (numba kernels, default) or "python" (the numpy reference oracle, with the sim's
    # reference coupling loop too) — ControllerConfig.impl / G1Sim(coupling_impl=...)
    impl: str = "compiled"

    def __post_init__(self) -> None:
        if self.kind not in CONTROLLERS:
            raise ControllerChoiceError(f"controller must be one of {', '.join(CONTROLLERS)}, got {self.kind!r}")
        if self.impl not in IMPLS:
            raise ControllerChoiceError(f"--controller-impl must be one of {', '.join(IMPLS)}, got {self.impl!r}")
        if self.kind == "learned" and not self.onnx:
            raise ControllerChoiceError("--controller learned needs the policy file: --controller-onnx PATH "
                                        "(e.g. bench/chip_policies/chip.onnx)")

    @property
    def name(self) -> str:
        if self.kind == "model":
            return "model" if self.impl == "compiled" else f"model:{self.impl}"
        return f"learned:{self.onnx}"


def make_controller(choice: ControllerChoice, g1: G1Model, config: ControllerConfig | None = None) -> LocalController:
    """The controller ``choice`` names, for the G1 model ``g1`` (``config``: the model-based one's options)."""
    if choice.kind == "model":
        return ModelBasedController(g1, dataclasses.replace(config or ControllerConfig(), impl=choice.impl))
    return make_learned_controller(g1, choice.onnx, config)
