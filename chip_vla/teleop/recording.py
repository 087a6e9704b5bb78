"""Open the folder a teleop session records into — never over another dataset.

:func:`open_recorder` accepts a folder that does not exist or is empty (a new dataset), or — only with
``append=True`` — a chip_vla dataset recorded for the **same task** with the **same image size**
(episodes are added to it). Anything else raises :class:`~chip_vla.teleop.errors.RecordTargetError`
before a single file is touched: a folder with other files, a LeRobot dataset not written by
chip_vla, a chip_vla dataset of another task or image size, or an existing dataset without
``append``.
"""

from __future__ import annotations

import json
from pathlib import Path

from chip_vla import constants as C
from chip_vla.data.features import CameraInfo
from chip_vla.data.recorder import DatasetRecorder, RecorderConfig
from chip_vla.teleop.errors import RecordTargetError


def camera_infos(image_size: tuple[int, int]) -> tuple[CameraInfo, CameraInfo]:
    """The head pair's intrinsics/extrinsics at ``image_size`` (H, W), as ``chip-vla collect`` writes them."""
    from chip_vla.data.features import stereo_pair
    from chip_vla.runtime.g1 import StereoCameraConfig

    c = StereoCameraConfig()
    h, w = image_size
    return stereo_pair(w, h, vfov_deg=c.fovy_deg, baseline_m=c.baseline_m, pitch_down_deg=c.pitch_down_deg)


def check_record_target(root: Path, task_id: str, image_size: tuple[int, int], append: bool) -> bool:
    """Whether ``root`` holds a dataset to append to (True) or is new/empty (False); raises if unusable."""
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise RecordTargetError(f"{root} is a file; record into a new or empty folder (nothing was written)")
    if not root.exists() or not any(root.iterdir()):
        return False
    sidecar = root / "meta" / "chip_vla.json"
    info_path = root / "meta" / "info.json"
    if not sidecar.is_file():
        what = "a LeRobot dataset not written by chip_vla" if info_path.is_file() else \
            "other files (" + ", ".join(sorted(p.name for p in root.iterdir())[:4]) + ")"
        raise RecordTargetError(f"{root} holds {what}; record into a new or empty folder (nothing was written)")
    try:
        meta = json.loads(sidecar.read_text(encoding="utf-8"))
        info = json.loads(info_path.read_text(encoding="utf-8"))
        shape = info["features"][C.OBS_IMAGE_LEFT]["shape"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise RecordTargetError(f"{root} holds a chip_vla dataset whose metadata cannot be read ({e}); "
                                "record into a new folder (nothing was written)") from None
    episodes = meta.get("episodes", [])
    tasks = sorted({str(e.get("task_id", "")) for e in episodes if e.get("task_id")})
    if tasks and tasks != [task_id]:
        raise RecordTargetError(f"{root} holds a dataset of task {', '.join(map(repr, tasks))} ({len(episodes)} "
                                f"episodes); record task {task_id!r} into another folder (nothing was written)")
    if (int(shape[0]), int(shape[1])) != tuple(image_size):
        raise RecordTargetError(f"{root} holds {shape[0]}x{shape[1]} px images but this session records "
                                f"{image_size[0]}x{image_size[1]}; pass --image-size {shape[0]} to append, or record "
                                "into another folder (nothing was written)")
    if not append:
        raise RecordTargetError(f"{root} already holds a chip_vla dataset of task {task_id!r} with {len(episodes)} "
                                "episodes; pass --append to add episodes to it, or record into a new folder "
                                "(nothing was written)")
    return True


def open_recorder(root: Path | str, task_id: str, instruction: str, image_size: tuple[int, int], *,
                  append: bool = False, seed: int = 0) -> DatasetRecorder:
    """A :class:`DatasetRecorder` for the session (see module doc); episode seeds are ``seed + attempt``."""
    root = Path(root)
    resume = check_record_target(root, task_id, image_size, append)
    cfg = RecorderConfig(task_id=task_id, instruction=instruction, image_size=tuple(image_size),
                         cameras=camera_infos(image_size), keep_failures=True, seed=seed)
    return DatasetRecorder(root, cfg, resume=resume)
