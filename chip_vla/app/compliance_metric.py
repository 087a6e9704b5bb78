"""Did the policy learn *when* to be stiff? Its predicted 1/k per hand against the demonstrator's, per phase.

For held-out demonstration episodes (the fine-tune's validation split: same ``val_fraction`` and
``seed``), every ``stride``-th frame is fed to the policy (the recorded stereo pair and state,
batched) and the first action of the predicted chunk is compared with the action the
demonstrator took at that frame. Frames are grouped by the scripted teleoperator's phase
(``info.phases`` stored per episode by ``chip-vla collect``), so the table reads e.g.
"``reach`` (stiff): demo 1/k 0.000, policy 0.004; ``wipe`` (compliant): demo 0.050, policy 0.043".

The flow-matching noise is seeded (``seed``), so the metric is reproducible.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chip_vla import layout
from chip_vla.constants import BATCH_IMAGES, BATCH_INSTRUCTION, BATCH_STATE


@dataclass(frozen=True)
class PhaseCompliance:
    phase: str
    frames: int
    demo_mean: tuple[float, float]  # demonstrator's mean 1/k (left, right) [m/N]
    policy_mean: tuple[float, float]  # policy's mean predicted 1/k (left, right) [m/N]
    mae: tuple[float, float]  # mean |policy - demo| (left, right) [m/N]


def _phase_of(phases: list, t: int) -> str:
    name = "unlabelled"
    for start, p in phases or []:
        if t >= int(start):
            name = str(p)
    return name


def compliance_by_phase(policy: Any, roots: list[Path | str], *, val_fraction: float = 0.1, split_seed: int = 0,
                        stride: int = 4, batch: int = 32, seed: int = 0, cache_dir: Path | None = None
                        ) -> dict[str, Any]:
    """Per-phase predicted vs demonstrated compliance on the held-out episodes of ``roots``.

    policy: anything with ``config`` (ChipVLAConfig) and ``predict_action_chunk(obs, noise)``.
    Returns ``{"split", "episodes", "phases": [PhaseCompliance as dict], "overall_mae": (l, r)}``;
    the split is ``"val"`` or, when the datasets have no held-out episode, ``"all"`` (in-sample).
    """
    from chip_vla.data.meta import load_chip_meta
    from chip_vla.data.training import ChunkDataset

    cfg = policy.config
    split = "val"
    ds = ChunkDataset([Path(r) for r in roots], split="val", chunk=cfg.chunk_size, image_size=cfg.image_size,
                      val_fraction=val_fraction, seed=split_seed, cache_dir=cache_dir)
    if len(ds) == 0:
        split = "all"
        ds = ChunkDataset([Path(r) for r in roots], split="all", chunk=cfg.chunk_size, image_size=cfg.image_size,
                          val_fraction=val_fraction, seed=split_seed, cache_dir=cache_dir)
    metas = {}
    rows: list[tuple[int, str]] = []  # (sample index in ds, phase)
    i = 0
    for e in ds.episodes:
        if split != "all" and e.split != split:
            continue
        key = str(e.root)
        if key not in metas:
            metas[key] = {r.index: r for r in (load_chip_meta(e.root).episodes if load_chip_meta(e.root) else [])}
        rec = metas[key].get(e.episode_index)
        phases = rec.info.get("phases", []) if rec is not None else []
        for t in range(0, e.length, stride):
            rows.append((i + t, _phase_of(phases, t)))
        i += e.length
    rng = np.random.default_rng(seed)
    pred, demo, names = [], [], []
    for b in range(0, len(rows), batch):
        part = rows[b:b + batch]
        items = [ds[k] for k, _ in part]
        obs = {BATCH_IMAGES: np.stack([it[BATCH_IMAGES].numpy() for it in items]),
               BATCH_STATE: np.stack([it[BATCH_STATE].numpy() for it in items]),
               BATCH_INSTRUCTION: [it[BATCH_INSTRUCTION] for it in items]}
        noise = rng.standard_normal((len(items), cfg.chunk_size, layout.ACTION_DIM)).astype(np.float32)
        out = policy.predict_action_chunk(obs, noise=noise)
        out = np.asarray(out.detach().cpu().numpy() if hasattr(out, "detach") else out)
        pred.append(out[:, 0, layout.ACTION_COMPLIANCE])
        demo.append(np.stack([it["action"].numpy()[0, layout.ACTION_COMPLIANCE] for it in items]))
        names += [p for _, p in part]
    if not names:
        return {"split": split, "episodes": 0, "phases": [], "overall_mae": None}
    P, D = np.concatenate(pred), np.concatenate(demo)
    groups: dict[str, list[int]] = defaultdict(list)
    for k, p in enumerate(names):
        groups[p].append(k)
    table = []
    for p, ks in groups.items():  # in order of first appearance (the task's phase order)
        ix = np.asarray(ks)
        table.append(asdict(PhaseCompliance(
            p, len(ks), tuple(float(v) for v in D[ix].mean(0)), tuple(float(v) for v in P[ix].mean(0)),
            tuple(float(v) for v in np.abs(P[ix] - D[ix]).mean(0)))))
    n_eps = sum(1 for e in ds.episodes if split == "all" or e.split == split)
    return {"split": split, "episodes": n_eps, "frames": len(names), "phases": table,
            "overall_mae": tuple(float(v) for v in np.abs(P - D).mean(0))}


def format_table(result: dict[str, Any]) -> str:
    """The per-phase table as markdown."""
    lines = [f"compliance 1/k [m/N] per phase, {result['split']} split ({result['episodes']} episodes, "
             f"{result.get('frames', 0)} frames)", "",
             "| phase | frames | demo L | policy L | MAE L | demo R | policy R | MAE R |", "|---|---|---|---|---|---|---|---|"]
    for r in result["phases"]:
        lines.append(f"| {r['phase']} | {r['frames']} | {r['demo_mean'][0]:.4f} | {r['policy_mean'][0]:.4f} | "
                     f"{r['mae'][0]:.4f} | {r['demo_mean'][1]:.4f} | {r['policy_mean'][1]:.4f} | {r['mae'][1]:.4f} |")
    if result.get("overall_mae"):
        m = result["overall_mae"]
        lines.append(f"| **all** | {result['frames']} | | | {m[0]:.4f} | | | {m[1]:.4f} |")
    return "\n".join(lines)
