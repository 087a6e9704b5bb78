"""Action sources for evaluation: the scripted teleoperator now, a learned checkpoint later.

A policy has ``needs_images`` (render the stereo pair into observations), ``reset(env, seed)`` and
``select_action(obs) -> (35,)``. :class:`PolicySpec` is the picklable description a worker process
turns into a policy with :func:`make_policy` (one policy and one sim per process).

``import``: any factory ``module:attr`` called with the task spec (custom action sources, tests).

``checkpoint``: :class:`CheckpointPolicy` adapts a :class:`chip_vla.model.modeling_chip_vla.ChipVLAPolicy`
(``chip_vla.model.checkpoint.load_policy``) to the env's observations — images resized to the
model's ``image_size``, (n_cam, 3, h, w) uint8 in the model's camera order, the 58-float state and
the task's instruction; it queues chunks as the model's ``select_action`` does (``n_action_steps``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chip_vla.tasks.errors import TaskError
from chip_vla.tasks.spec import TaskSpec

POLICY_KINDS = ("expert", "checkpoint", "import")


@dataclass(frozen=True)
class PolicySpec:
    kind: str = "expert"  # 'expert' | 'checkpoint' | 'import'
    checkpoint: str | None = None  # checkpoint / run directory for kind 'checkpoint'
    target: str | None = None  # kind 'import': "package.module:Factory", called with the task spec
    compliance: tuple[float, float] | None = None  # expert only: fixed 1/k per hand (ablations)
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.kind not in POLICY_KINDS:
            raise ValueError(f"PolicySpec.kind must be one of {', '.join(POLICY_KINDS)}, got {self.kind!r}")
        if self.kind == "checkpoint" and not self.checkpoint:
            raise ValueError("PolicySpec.checkpoint is required for kind 'checkpoint' (--checkpoint PATH)")
        if self.kind == "import" and (not self.target or ":" not in self.target):
            raise ValueError(f"PolicySpec.target must be 'module:Factory' for kind 'import', got {self.target!r}")

    @property
    def name(self) -> str:
        if self.kind == "checkpoint":
            return f"checkpoint:{self.checkpoint}"
        if self.kind == "import":
            return f"import:{self.target}"
        return "expert" if self.compliance is None else f"expert(1/k={self.compliance[0]:g},{self.compliance[1]:g})"


def make_expert(spec: TaskSpec, compliance: tuple[float, float] | None = None):
    """The scripted teleoperator of ``spec.kind``."""
    if spec.kind == "box_lift":
        from chip_vla.tasks.expert_box import BoxLiftExpert

        return BoxLiftExpert(spec, compliance)
    from chip_vla.tasks.expert_wipe import HoldAndWipeExpert, WipeWhiteboardExpert

    cls = {"hold_and_wipe": HoldAndWipeExpert, "wipe_whiteboard": WipeWhiteboardExpert}[spec.kind]
    return cls(spec, compliance)


class CheckpointPolicy:
    """A learned chip_vla policy behind the evaluation interface (see module doc)."""

    needs_images = True

    def __init__(self, path: str, device: str = "cpu"):
        from chip_vla.model.checkpoint import load_policy

        self.model = load_policy(path, device)
        self.cfg = self.model.config
        self.name = f"checkpoint:{path}"

    def reset(self, env, seed: int) -> None:
        import torch

        torch.manual_seed(int(seed))
        self.model.reset()

    def select_action(self, obs) -> np.ndarray:
        import cv2

        from chip_vla.constants import BATCH_IMAGES, BATCH_INSTRUCTION, BATCH_STATE

        s = self.cfg.image_size
        missing = [c for c in self.cfg.cameras if c not in obs.images]
        if missing:
            raise TaskError(f"observation has no image for camera(s) {missing}; it has {sorted(obs.images)}")
        imgs = np.stack([cv2.resize(obs.images[c], (s, s), interpolation=cv2.INTER_AREA).transpose(2, 0, 1)
                         for c in self.cfg.cameras])  # (n_cam, 3, s, s) uint8
        a = self.model.select_action({BATCH_IMAGES: imgs, BATCH_STATE: obs.state.astype(np.float32),
                                      BATCH_INSTRUCTION: obs.instruction})
        return np.asarray(a.detach().cpu().numpy() if hasattr(a, "detach") else a, dtype=np.float64).reshape(-1)


def make_policy(p: PolicySpec, task: TaskSpec):
    if p.kind == "expert":
        return make_expert(task, p.compliance)
    if p.kind == "import":
        import importlib

        mod, attr = p.target.split(":", 1)  # type: ignore[union-attr]
        return getattr(importlib.import_module(mod), attr)(task)
    return CheckpointPolicy(p.checkpoint, p.device)  # type: ignore[arg-type]
