"""A minimal reader of LeRobot v2.1 datasets (Isaac-GR00T's layout), optionally with ``meta/modality.json``.

Layout: ``meta/info.json`` (``data_path`` / ``video_path`` templates with ``episode_chunk``,
``episode_index``, ``video_key``; ``chunks_size``), ``meta/episodes.jsonl`` (one
``{"episode_index", "tasks", "length"}`` per line), ``meta/tasks.jsonl`` (``{"task_index",
"task"}``), one parquet and one mp4 per camera per episode. Parquet is read with pyarrow,
video with PyAV; nothing is written.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from chip_vla.data.errors import FormatError, MissingFileError
from chip_vla.data.modality import Modality, parse_modality
from chip_vla.data.reader import DatasetReader, EpisodeMeta, VideoRef, check_episode_entry


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        raise MissingFileError(path, "", "not found", "a LeRobot v2.1 jsonl file")
    rows = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            raise FormatError(path, f"line {n}", f"is not JSON ({e.msg})", "one JSON object per line") from None
        if not isinstance(row, dict):
            raise FormatError(path, f"line {n}", f"is {type(row).__name__}", "one JSON object per line")
        rows.append(row)
    return rows


def load_modality_file(root: Path, features: dict[str, dict[str, Any]]) -> tuple[dict[str, Any] | None,
                                                                                Modality | None]:
    """``meta/modality.json`` of ``root`` as (raw dict, parsed), or (None, None) when there is none."""
    modality_path = Path(root) / "meta/modality.json"
    if not modality_path.exists():
        return None, None
    try:
        d = json.loads(modality_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise FormatError(modality_path, "", f"cannot parse JSON ({e})", "Isaac-GR00T's modality.json") from None
    return d, parse_modality(d, modality_path, features)


class V21Reader(DatasetReader):
    """A LeRobot v2.0/v2.1 dataset folder (one parquet + one mp4 per camera per episode)."""

    format = "lerobot_v2.1"

    def __init__(self, root: Path | str) -> None:
        super().__init__(root)
        for key in ("data_path",):
            if not self.info.get(key):
                raise FormatError(self.info_path, key, "missing", "LeRobot v2.1's file path template")
        if self.video_keys and not self.info.get("video_path"):
            raise FormatError(self.info_path, "video_path", "missing", "a video path template (video features exist)")
        chunks = int(self.info.get("chunks_size", 1000))
        tasks_path = self.root / "meta/tasks.jsonl"
        tasks: dict[int, str] = {}
        for row in read_jsonl(tasks_path):
            try:
                tasks[int(row["task_index"])] = str(row["task"])
            except (KeyError, TypeError, ValueError):
                raise FormatError(tasks_path, "task_index", f"bad row {row!r}", '{"task_index": int, "task": str}') from None
        if sorted(tasks) != list(range(len(tasks))):
            raise FormatError(tasks_path, "task_index", f"indices are {sorted(tasks)[:10]}", "0, 1, ..., n-1")
        self.tasks = [tasks[i] for i in range(len(tasks))]
        self.modality, self.modality_info = load_modality_file(self.root, self.features)
        eps_path = self.root / "meta/episodes.jsonl"
        seen: set[int] = set()
        for n, row in enumerate(read_jsonl(eps_path), 1):
            try:
                idx, length = int(row["episode_index"]), int(row["length"])
            except (KeyError, TypeError, ValueError):
                raise FormatError(eps_path, f"line {n}", f"bad row {row!r}",
                                  '{"episode_index": int, "tasks": [str], "length": int}') from None
            check_episode_entry(seen, idx, length, eps_path, f" (line {n})")
            chunk = idx // chunks
            data = self.root / self.info["data_path"].format(episode_chunk=chunk, episode_index=idx)
            videos = {k: VideoRef(self.root / self.info["video_path"].format(episode_chunk=chunk, video_key=k,
                                                                             episode_index=idx), 0.0)
                      for k in self.video_keys}
            self.episodes.append(EpisodeMeta(idx, length, tuple(str(t) for t in row.get("tasks", [])), data, videos))

    def _episode_table(self, ep: EpisodeMeta) -> Any:
        return self._read_parquet(ep.data_path)
