"""Export a trained upper-body policy to ONNX in the runtime's learned-controller layout.

The graph takes the full SONIC 3-point observation ``obs`` (batch, 957) of
:mod:`chip_vla.runtime.control.sonic_layout` — the layout :class:`~chip_vla.runtime.control.learned_controller.LearnedController`
builds — and returns ``actions`` (batch, 29) in IsaacLab order: the 17 waist/arm actions of the
policy's mean, zeros for the 12 leg joints (``q* = default`` there). No upper-body variant of the
layout is needed: the fixed-base policy reads a subset of the standard observation (its base
angular velocity is 0 and gravity constant, which a floating-base policy would also see when
standing still), so the same ONNX file runs through the runtime unchanged. Observation
normalisation is inside the graph.

    python -m chip_vla.chip.export runs/chip/chip/ckpt.pt bench/chip_policies/chip.onnx
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from torch import nn

from chip_vla.chip.ppo import ActorCritic
from chip_vla.runtime.control.sonic_layout import ObsLayout, order_maps


class DeployPolicy(nn.Module):
    """obs (B, 957) -> deterministic actions (B, 29) in IsaacLab order."""

    def __init__(self, ac: ActorCritic) -> None:
        super().__init__()
        self.ac = ac
        _, m2i = order_maps()
        # IsaacLab slot p takes upper-body action m2i[p] - 12, or the appended zero (index 17) for a leg
        gather = np.where(m2i >= 12, m2i - 12, 17)
        self.register_buffer("gather", torch.as_tensor(gather, dtype=torch.long))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        mean = self.ac.act_mean(obs)  # (B, 17) upper joints, MuJoCo order
        ext = torch.cat([mean, torch.zeros_like(mean[:, :1])], 1)  # (B, 18)
        return ext[:, self.gather]  # (B, 29); a gather keeps the batch dynamic in the ONNX graph


def export_onnx(ac: ActorCritic, path: str | Path) -> Path:
    """Write the deterministic policy to ``path`` (input ``obs``, output ``actions``, dynamic batch)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = DeployPolicy(ac.eval()).eval()
    dummy = torch.zeros(1, ObsLayout().size)
    torch.onnx.export(model, (dummy,), str(path), input_names=["obs"], output_names=["actions"],
                      dynamic_axes={"obs": {0: "batch"}, "actions": {0: "batch"}}, opset_version=17, dynamo=False)
    return path


def main(argv: list[str] | None = None) -> int:
    from chip_vla.chip.train import policy_from_checkpoint

    ap = argparse.ArgumentParser(description="export a CHIP checkpoint to ONNX")
    ap.add_argument("checkpoint")
    ap.add_argument("onnx")
    a = ap.parse_args(argv)
    ac, _ = policy_from_checkpoint(a.checkpoint)
    print(export_onnx(ac, a.onnx))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
