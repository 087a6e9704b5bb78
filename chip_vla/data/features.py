"""The LeRobot feature spec of a chip_vla dataset and the camera description stored beside it.

A chip_vla dataset is a LeRobot v3.0 dataset with these features (names verbatim from
:mod:`chip_vla.layout` and :mod:`chip_vla.constants`):

| key | dtype | shape | meaning |
|---|---|---|---|
| ``observation.images.left/right`` | video | (H, W, 3) | binocular head cameras, uint8 RGB |
| ``observation.state`` | float32 | (58,) | joints (29), measured 3-point poses (27), grasp (2) |
| ``action`` | float32 | (35,) | 3-point targets (27), compliance (2), closure (2), base (4) |
| ``observation.contact_force`` | float32 | (2,) | normal contact force per hand [N] |
| ``info.assists`` | float32 | (2,) | base_assist, grasp_assist on (1) / off (0) at this frame |
| ``episode_success`` | bool | (1,) | the episode's success, repeated on every frame |
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from chip_vla import constants as C
from chip_vla import layout

REPO_ID = "chip_vla/local"
"""LeRobot repo id used for local datasets (LeRobot needs one; nothing is pushed)."""
ROBOT_TYPE = "unitree_g1"
ASSIST_NAMES: tuple[str, ...] = ("base_assist", "grasp_assist")
CONTACT_FORCE_NAMES: tuple[str, ...] = ("left", "right")
IMAGE_NAMES = ["height", "width", "channels"]

# numeric per-frame features and their widths (everything but images)
NUMERIC_FEATURES: dict[str, int] = {
    C.OBS_STATE: layout.STATE_DIM,
    C.ACTION: layout.ACTION_DIM,
    C.CONTACT_FORCE: len(CONTACT_FORCE_NAMES),
    C.ASSISTS: len(ASSIST_NAMES),
}


def chip_features(height: int, width: int) -> dict[str, dict[str, Any]]:
    """LeRobot ``features`` dict for ``LeRobotDataset.create`` (images are ``height`` x ``width``)."""
    image = {"dtype": "video", "shape": (height, width, 3), "names": list(IMAGE_NAMES)}
    return {
        C.OBS_IMAGE_LEFT: dict(image),
        C.OBS_IMAGE_RIGHT: dict(image),
        C.OBS_STATE: {"dtype": "float32", "shape": (layout.STATE_DIM,), "names": list(layout.STATE_NAMES)},
        C.ACTION: {"dtype": "float32", "shape": (layout.ACTION_DIM,), "names": list(layout.ACTION_NAMES)},
        C.CONTACT_FORCE: {"dtype": "float32", "shape": (2,), "names": list(CONTACT_FORCE_NAMES)},
        C.ASSISTS: {"dtype": "float32", "shape": (2,), "names": list(ASSIST_NAMES)},
        C.EPISODE_SUCCESS: {"dtype": "bool", "shape": (1,), "names": None},
    }


@dataclass(frozen=True)
class CameraInfo:
    """Pinhole intrinsics and the pose of one camera in the head frame.

    Image axes: u right, v down; camera frame: x right, y down, z forward (OpenCV).
    ``T_head_camera`` maps camera-frame points into the head frame (row-major 4x4).
    """

    name: str
    width: int
    height: int
    fx: float  # [px]
    fy: float  # [px]
    cx: float  # [px]
    cy: float  # [px]
    T_head_camera: tuple[tuple[float, ...], ...] = field(
        default=((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0)))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["T_head_camera"] = [list(r) for r in self.T_head_camera]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CameraInfo:
        d = dict(d)
        d["T_head_camera"] = tuple(tuple(float(x) for x in r) for r in d.get("T_head_camera", np.eye(4)))
        return cls(**d)


def stereo_pair(width: int, height: int, vfov_deg: float = 90.0, baseline_m: float = 0.075,
                pitch_down_deg: float = 0.0) -> tuple[CameraInfo, CameraInfo]:
    """A left/right pinhole pair ``baseline_m`` apart along the head's camera x axis.

    vfov_deg: vertical field of view [deg]; pitch_down_deg: rotation about the camera x axis [deg].
    The pose is expressed in a head frame whose axes coincide with the unpitched camera frame;
    the simulator writes its own extrinsics when it knows the head body's axes.
    """
    fy = 0.5 * height / math.tan(math.radians(vfov_deg) / 2)
    p = math.radians(pitch_down_deg)
    c, s = math.cos(p), math.sin(p)
    cams = []
    for name, x in (("left", -baseline_m / 2), ("right", baseline_m / 2)):
        T = ((1.0, 0.0, 0.0, x), (0.0, c, -s, 0.0), (0.0, s, c, 0.0), (0.0, 0.0, 0.0, 1.0))
        cams.append(CameraInfo(name, width, height, fy, fy, (width - 1) / 2, (height - 1) / 2, T))
    return cams[0], cams[1]
