"""The episode-source protocol of the recorder: what a simulator, teleoperator or file reader yields.

A source is a callable ``source(spec: EpisodeSpec) -> generator`` that yields :class:`Frame` s
(or dicts with the same field names, or the LeRobot feature keys) and *returns* an
:class:`EpisodeResult` (or a bool success) at its end; see :mod:`chip_vla.data.recorder`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chip_vla import constants as C


@dataclass(frozen=True)
class Frame:
    """One 20 Hz step as the recorder stores it.

    left, right: (H, W, 3) uint8 RGB images of the head cameras.
    state: (58,) observation.state (layout.STATE_NAMES). action: (35,) (layout.ACTION_NAMES).
    contact_force: (2,) normal contact force per hand [N]; None = zeros.
    assists: (2,) base_assist, grasp_assist on (1) / off (0); None = zeros.
    """

    left: np.ndarray
    right: np.ndarray
    state: np.ndarray
    action: np.ndarray
    contact_force: np.ndarray | None = None
    assists: np.ndarray | None = None


_FRAME_KEYS = {
    "left": "left", C.OBS_IMAGE_LEFT: "left", "right": "right", C.OBS_IMAGE_RIGHT: "right",
    "state": "state", C.OBS_STATE: "state", "action": "action", C.ACTION: "action",
    "contact_force": "contact_force", C.CONTACT_FORCE: "contact_force",
    "assists": "assists", C.ASSISTS: "assists",
}


def as_frame(obj: Frame | Mapping[str, Any]) -> Frame:
    """A :class:`Frame` from a Frame or a dict keyed by its field names (or the LeRobot feature keys)."""
    if isinstance(obj, Frame):
        return obj
    if not isinstance(obj, Mapping):
        raise TypeError(f"an episode source must yield Frame or dict, got {type(obj).__name__}")
    kw: dict[str, Any] = {}
    for k, v in obj.items():
        if k not in _FRAME_KEYS:
            raise TypeError(f"unknown frame key {k!r}; keys are: {', '.join(sorted(set(_FRAME_KEYS)))}")
        kw[_FRAME_KEYS[k]] = v
    missing = {"left", "right", "state", "action"} - set(kw)
    if missing:
        raise TypeError(f"frame is missing {sorted(missing)}")
    return Frame(**kw)


@dataclass(frozen=True)
class EpisodeSpec:
    """What the recorder asks a source for.

    index: the episode index the episode gets if it is kept.
    attempt: running attempt number (kept or not, across resumes); seed = config.seed + attempt
        (None for episodes that have no seed, e.g. ingested ones).
    """

    index: int
    attempt: int
    seed: int | None


@dataclass(frozen=True)
class EpisodeResult:
    """What a source returns at the end of an episode.

    instruction: overrides RecorderConfig.instruction for this episode.
    info: JSON-serialisable extras stored per episode in meta/chip_vla.json (failure_mode, time_s, ...).
    """

    success: bool
    instruction: str | None = None
    info: dict[str, Any] = field(default_factory=dict)


EpisodeSource = Callable[[EpisodeSpec], Iterator[Frame | Mapping[str, Any]]]
