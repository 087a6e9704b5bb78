"""The training view: samples of (stereo images, state, instruction, action chunk) for the policy.

This is the contract ``chip_vla.model`` trains on. A sample is one frame ``t`` of one episode:

| key (chip_vla.constants) | value |
|---|---|
| ``BATCH_IMAGES`` | uint8 tensor (2, 3, H, W), [left, right], H = W = ``image_size`` |
| ``BATCH_STATE`` | float32 tensor (58,), raw SI values at t |
| ``BATCH_ACTION`` | float32 tensor (chunk, 35), raw actions t … t+chunk−1, past the episode end padded by repeating its last action |
| ``BATCH_ACTION_PAD`` | bool tensor (chunk,), True where padded |
| ``BATCH_INSTRUCTION`` | str |
| ``BATCH_TASK_INDEX`` | int, index into ``ChunkDataset.instructions`` |
| ``BATCH_EMBODIMENT`` | int, ``embodiment_id`` (0 for the G1) |
| ``BATCH_STATE_HISTORY`` | float32 tensor (n_hist, 58), the states ``state_history`` frames back, clamped to the episode's first frame (only with ``state_history``) |

Values are **not** normalised; ``ChunkDataset.stats`` (:class:`~chip_vla.data.stats.DatasetStats`)
holds the ranges, computed over all episodes of all roots (train and val alike, so both splits
normalise the same way). The train/val split is by episode, seeded, per root (so every root
is represented in both). Images come from the decoded-frame cache
(:mod:`chip_vla.data.frame_cache`), built on first use; no video is decoded per batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from chip_vla import constants as C
from chip_vla.data.errors import FpsMismatchError
from chip_vla.data.frame_cache import FrameCache
from chip_vla.data.reader import open_dataset
from chip_vla.data.stats import DatasetStats, Mode, compute_stats
from chip_vla.data.validate import check_action_ranges

Split = Literal["train", "val", "all"]


@dataclass(frozen=True)
class EpisodeEntry:
    """One episode of the view: its root, index in that dataset, split, and rows in the view's arrays."""

    root: Path
    episode_index: int
    split: str
    start: int  # first row in the concatenated arrays
    length: int
    instruction: str


PAUSE_ACTION_TOL = 1e-4  # a pause: no target / closure / height command changes more than this [m | 1] ...
PAUSE_STATE_TOL = 2e-3  # ... and no measured 3-point pose coordinate more than this [m | 1], frame to frame


def pause_mask(state: np.ndarray, action: np.ndarray, ep_end: np.ndarray) -> np.ndarray:
    """(N,) True for the frames a pause-free view leaves out: every frame of a pause but its first.

    Frame t is *still* when from t to t+1 (same episode) no pose target, closure or height command moves
    more than :data:`PAUSE_ACTION_TOL` and no measured 3-point pose coordinate more than
    :data:`PAUSE_STATE_TOL`; a pause is a run of still frames, and frame t is left out when t−1 is still
    too. (Compliance and base velocities are not compared: they are constant through a pause anyway.)
    """
    from chip_vla import layout

    n = len(action)
    cols = np.r_[np.arange(layout.ACTION_POSES.start, layout.ACTION_POSES.stop),
                 np.arange(layout.ACTION_HANDS.start, layout.ACTION_HANDS.stop), layout.ACTION_BASE.stop - 1]
    still = np.zeros(n, dtype=bool)
    if n > 1:
        da = np.abs(np.diff(action[:, cols], axis=0)).max(axis=1)
        ds = np.abs(np.diff(state[:, layout.STATE_POSES], axis=0)).max(axis=1)
        still[:-1] = (da < PAUSE_ACTION_TOL) & (ds < PAUSE_STATE_TOL) & (np.arange(1, n) < ep_end[:-1])
    dropped = np.zeros(n, dtype=bool)
    dropped[1:] = still[1:] & still[:-1] & (np.arange(1, n) < ep_end[:-1])  # t-1 in the same episode
    return dropped


def split_episodes(n: int, val_fraction: float, seed: int) -> np.ndarray:
    """Boolean mask (n,) of validation episodes: a seeded permutation's first round(f·n) (>= 1 when f > 0, n >= 2)."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    n_val = int(round(val_fraction * n))
    if val_fraction > 0 and n >= 2:
        n_val = min(max(n_val, 1), n - 1)
    mask = np.zeros(n, dtype=bool)
    mask[np.random.default_rng(seed).permutation(n)[:n_val]] = True
    return mask


class ChunkDataset(torch.utils.data.Dataset):
    """Action-chunk samples over one or more chip_vla datasets (see the module doc).

    roots: dataset folder(s); their episodes are concatenated in the given order.
    split: "train", "val" or "all" episodes. chunk: action horizon H.
    image_size: training resolution (square) [px]. val_fraction / seed: the episode split.
    cache_dir: where decoded frames are cached (default ``$CHIP_VLA_CACHE`` or ~/.cache/chip_vla).
    stats_mode: "quantile" (q01/q99) or "minmax" ranges for normalisation.
    fps: the policy's control rate [Hz]; a dataset recorded at another rate is refused (a chunk of H
        actions would span another time). None accepts any rate (all roots must still agree).
    drop_pauses: leave out the demonstrator's pauses (:func:`pause_mask`): of each run of frames where
        neither the action nor the measured poses change, only the first is a sample, and chunks skip
        the rest (the robot stands still there, so the trajectory stays continuous). A demonstrator
        that holds still for a scripted second before the next phase teaches a policy to stall, since
        no input says when the hold ends. Statistics still cover every frame.
    """

    def __init__(self, roots: Path | str | Sequence[Path | str], split: Split = "train", chunk: int = C.CHUNK,
                 image_size: int = 96, val_fraction: float = 0.1, seed: int = 0, cache_dir: Path | None = None,
                 stats_mode: Mode = "quantile", embodiment_id: int = 0, fps: int | None = C.FPS,
                 state_history: Sequence[int] = (), drop_pauses: bool = False) -> None:
        if split not in ("train", "val", "all"):
            raise ValueError(f"split must be 'train', 'val' or 'all', got {split!r}")
        if chunk < 1 or image_size < 1:
            raise ValueError(f"chunk and image_size must be >= 1, got {chunk}, {image_size}")
        root_list = [roots] if isinstance(roots, str | Path) else list(roots)
        if not root_list:
            raise ValueError("roots is empty")
        self.chunk = chunk
        self.image_size = image_size
        self.state_history = tuple(int(k) for k in state_history)
        if any(k <= 0 for k in self.state_history):
            raise ValueError(f"state_history={self.state_history} must be positive frame offsets")
        self.with_images = True  # a feature-cache view turns the image read off
        self.stored_size: tuple[int, int] | None = None  # (H, W) of the first root's stored frames
        self.embodiment_id = embodiment_id
        self.split = split
        self.fps: int | None = None
        states, actions, ep_entries, instr_rows = [], [], [], []
        self.instructions: list[str] = []
        self.caches: list[FrameCache] = []
        cache_offsets = [0]
        row = 0
        for root in root_list:
            reader = open_dataset(root)
            reader.check_chip_schema()
            if fps is not None and reader.fps != fps:
                raise FpsMismatchError(reader.info_path, "fps", f"is {reader.fps} but the policy runs at {fps} Hz",
                                       f"a dataset at {fps} fps (chip-vla ingest resamples to {C.FPS} Hz unless "
                                       "--keep-fps)")
            if self.fps is None:
                self.fps = reader.fps
                self.stored_size = reader.image_size(C.OBS_IMAGE_LEFT)
            elif reader.fps != self.fps:
                raise FpsMismatchError(reader.info_path, "fps", f"is {reader.fps}",
                                       f"{self.fps} like the first root ({root_list[0]})")
            is_val = split_episodes(len(reader.episodes), val_fraction, seed)
            for ep, val in zip(reader.episodes, is_val, strict=True):
                cols = reader.read_columns(ep, [C.OBS_STATE, C.ACTION, "task_index"])
                check_action_ranges(cols[C.ACTION], ep.data_path)
                task_idx = cols["task_index"].astype(np.int64).reshape(-1)
                ep_instr = [reader.task_of(int(t), ep.data_path) for t in task_idx]
                for s in dict.fromkeys(ep_instr):
                    if s not in self.instructions:
                        self.instructions.append(s)
                instr_rows.append(np.array([self.instructions.index(s) for s in ep_instr], dtype=np.int64))
                states.append(cols[C.OBS_STATE].astype(np.float32))
                actions.append(cols[C.ACTION].astype(np.float32))
                ep_entries.append(EpisodeEntry(reader.root, ep.index, "val" if val else "train", row, ep.length,
                                               ep_instr[0]))
                row += ep.length
            self.caches.append(FrameCache.build_or_open(reader, image_size, cache_dir))
            cache_offsets.append(row)
        self.episodes: list[EpisodeEntry] = ep_entries
        self._state = np.concatenate(states)  # (N, 58)
        self._action = np.concatenate(actions)  # (N, 35)
        self._task = np.concatenate(instr_rows)  # (N,)
        self._cache_offsets = np.asarray(cache_offsets)
        self.stats: DatasetStats = compute_stats(self._state, self._action, stats_mode, num_episodes=len(ep_entries))
        # per-row episode start / end (exclusive), the kept frames and the rows of this split
        self._ep_end = np.empty(row, dtype=np.int64)
        self._ep_start = np.empty(row, dtype=np.int64)
        for e in ep_entries:
            self._ep_end[e.start:e.start + e.length] = e.start + e.length
            self._ep_start[e.start:e.start + e.length] = e.start
        # the kept frames in order (all unless drop_pauses); the chunk of frame g is the actions of the
        # next `chunk` kept frames, _kept[_kept_pos[g] + h], clamped to its episode's _kept_end[g]
        dropped = pause_mask(self._state, self._action, self._ep_end) if drop_pauses else np.zeros(row, dtype=bool)
        self.num_dropped_pauses = int(dropped.sum())
        self._kept = np.flatnonzero(~dropped)
        self._kept_pos = np.cumsum(~dropped) - 1
        self._kept_end = self._kept_pos[self._ep_end - 1] + 1
        rows = [np.arange(e.start, e.start + e.length) for e in ep_entries if split == "all" or e.split == split]
        self._rows = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
        self._rows = self._rows[~dropped[self._rows]]

    # ------------------------------------------------------------------ info
    @property
    def num_episodes(self) -> int:
        return sum(1 for e in self.episodes if self.split == "all" or e.split == self.split)

    @property
    def cache_bytes(self) -> int:
        return sum(c.nbytes for c in self.caches)

    def __len__(self) -> int:
        return len(self._rows)

    # ------------------------------------------------------------------ samples
    def _images(self, g: int) -> np.ndarray:
        c = int(np.searchsorted(self._cache_offsets, g, side="right") - 1)
        return self.caches[c][g - self._cache_offsets[c]]  # (2, 3, H, W)

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range for {len(self)} samples")
        g = int(self._rows[i])
        idx, pad = self._chunk_rows(np.asarray(g))
        out = {
            C.BATCH_STATE: torch.from_numpy(self._state[g].copy()),  # (58,)
            C.BATCH_ACTION: torch.from_numpy(self._action[idx]),  # (H, 35)
            C.BATCH_ACTION_PAD: torch.from_numpy(pad),  # (H,)
            C.BATCH_INSTRUCTION: self.instructions[int(self._task[g])],
            C.BATCH_TASK_INDEX: int(self._task[g]),
            C.BATCH_EMBODIMENT: self.embodiment_id,
        }
        if self.with_images:
            out[C.BATCH_IMAGES] = torch.from_numpy(np.array(self._images(g)))  # (2, 3, H, W) uint8
        if self.state_history:
            past = np.maximum(g - np.asarray(self.state_history), self._ep_start[g])
            out[C.BATCH_STATE_HISTORY] = torch.from_numpy(self._state[past])  # (n_hist, 58)
        return out

    def _chunk_rows(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows (..., chunk) of the actions in the chunks of frames ``g`` (...,) and their padding mask:
        the next ``chunk`` kept frames of each one's episode, the last repeated past its end."""
        pos = self._kept_pos[g][..., None] + np.arange(self.chunk)
        end = self._kept_end[g][..., None]
        return self._kept[np.minimum(pos, end - 1)], pos >= end

    def chunk_deltas(self, action_cols: Sequence[int], state_cols: Sequence[int]) -> np.ndarray:
        """``action[c, a] - state[t, s]`` for every sample frame t of every episode (both splits, like
        :attr:`stats`) and every row c of its chunk (the chunks the samples hold): (n_frames * chunk, k)."""
        a_cols, s_cols = np.asarray(action_cols, dtype=np.int64), np.asarray(state_cols, dtype=np.int64)
        if a_cols.shape != s_cols.shape:
            raise ValueError(f"action_cols {a_cols.tolist()} and state_cols {s_cols.tolist()} differ in length")
        idx, _ = self._chunk_rows(self._kept)  # (N, H)
        d = self._action[:, a_cols][idx] - self._state[self._kept][:, s_cols][:, None, :]  # (N, H, k)
        return d.reshape(-1, len(a_cols))

    def row(self, i: int) -> int:
        """The global row (index into every cache of this view) of sample ``i``."""
        return int(self._rows[i])

    @property
    def num_rows(self) -> int:
        """Rows of all episodes of all roots (both splits)."""
        return len(self._ep_end)

    def images_at(self, g: int) -> np.ndarray:
        """(n_cams, 3, H, W) uint8 frames of global row ``g`` (from the decoded-frame cache)."""
        return np.asarray(self._images(g))

