"""DART-style corrective data: ``--action-noise`` executes a perturbed action but records the clean one."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from chip_vla import layout
from chip_vla.tasks import sim_source
from chip_vla.tasks.sim_source import TaskEpisodeSource, perturb_action

TASK = "hold_and_wipe"


def test_perturbation_moves_only_the_wrists_and_keeps_rotations_valid() -> None:
    from chip_vla.rotations import rot6d_to_matrix

    a = np.zeros(layout.ACTION_DIM)
    for f in layout.ACTION_FIELDS:
        if f.name.endswith(".rot6d"):
            a[f.slice] = [1, 0, 0, 0, 1, 0]
    a[layout.ACTION_COMPLIANCE] = 0.02
    b = perturb_action(a, 0.02, np.random.default_rng(0))
    moved = {f.name for f in layout.ACTION_FIELDS if not np.allclose(a[f.slice], b[f.slice])}
    assert moved == {"left_wrist.pos", "left_wrist.rot6d", "right_wrist.pos", "right_wrist.rot6d"}
    for side in ("left_wrist", "right_wrist"):
        R = rot6d_to_matrix(b[layout.ACTION[f"{side}.rot6d"]])
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert perturb_action(a, 0.0, np.random.default_rng(0)) is a


def test_recorded_labels_are_the_clean_expert_actions(tmp_path: Path, monkeypatch) -> None:
    from chip_vla.data.meta import load_chip_meta
    from chip_vla.data.reader import open_dataset
    from chip_vla.data.recorder import RecorderConfig, record_episodes
    from chip_vla.tasks import load_task

    calls: list[tuple[np.ndarray, np.ndarray]] = []

    def spy(action, sigma, rng):
        out = perturb_action(action, sigma, rng)
        calls.append((np.array(action, copy=True), np.array(out, copy=True)))
        return out

    monkeypatch.setattr(sim_source, "perturb_action", spy)
    task = load_task(TASK)
    src = TaskEpisodeSource(task_id=TASK, image_size=(32, 32), time_limit_s=0.5, action_noise=0.02)
    cfg = RecorderConfig(task_id=TASK, instruction=task.instruction, image_size=(32, 32), keep_failures=True, seed=3)
    record_episodes(src, tmp_path / "ds", 1, cfg)
    reader = open_dataset(tmp_path / "ds")
    ep = reader.episodes[0]
    labels = reader.read_columns(ep, ["action"])["action"]
    clean = np.stack([c for c, _ in calls])[: ep.length]
    executed = np.stack([e for _, e in calls])[: ep.length]
    np.testing.assert_allclose(labels, clean.astype(np.float32), atol=1e-6)  # the label is the expert's action
    assert np.abs(executed - clean)[:, layout.ACTION["right_wrist.pos"]].mean() > 0.005  # the env got noise
    assert load_chip_meta(tmp_path / "ds").episodes[0].info["action_noise"] == 0.02  # flagged in the metadata
