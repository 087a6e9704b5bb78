"""The one image path: how a rendered head-camera image becomes the pixels a policy sees.

Recording (``chip_vla.tasks.sim_source.TaskEpisodeSource``) and evaluation
(``chip_vla.runtime.rollout.PolicyRunner``) both render the pair at :data:`RENDER_SIZE` (the
:class:`~chip_vla.runtime.g1.StereoCameraConfig` default) and call :func:`policy_pixels`:

* recording: render (128 px) → :func:`policy_pixels` to the dataset's stored size → lossless video;
  training then resizes stored → the policy's ``image_size`` in the frame cache
  (:func:`chip_vla.data.video.resize_rgb`, the same function);
* evaluation: render (128 px) → :func:`policy_pixels` to the stored size (the checkpoint's
  ``stored_image_size``) → the policy's ``image_size``.

So the policy sees the same pixels in training and evaluation up to the video codec (lossless by
default, ``chip_vla.data.recorder_config``); ``tests/test_image_path.py`` measures it. Before this
module, demos were rendered directly at 96 px (a different rasterisation: thin ink strokes came out
solid rather than dotted) and stored as lossy AV1, while evaluation area-resized a 128 px render:
~5/255 mean difference on the same scene.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from chip_vla.data.video import resize_rgb
from chip_vla.runtime.g1 import StereoCameraConfig

RENDER_SIZE: tuple[int, int] = (StereoCameraConfig().height, StereoCameraConfig().width)  # (H, W) [px]
RESAMPLING = "area"  # cv2.INTER_AREA when shrinking (linear when enlarging), chip_vla.data.video.resize_rgb


def render_camera_config() -> StereoCameraConfig:
    """The camera config every policy image is rendered with (recording and evaluation)."""
    h, w = RENDER_SIZE
    return StereoCameraConfig(width=w, height=h)


def policy_pixels(img: np.ndarray, size: tuple[int, int] | int) -> np.ndarray:
    """One rendered (H, W, 3) uint8 image -> ``size`` (H, W) by area resampling (a copy-free no-op at equal size)."""
    hw = (int(size), int(size)) if isinstance(size, int | np.integer) else (int(size[0]), int(size[1]))
    a = np.asarray(img)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"policy_pixels: expected a (H, W, 3) uint8 RGB image, got {a.shape} {a.dtype}")
    return resize_rgb(a, hw)


def policy_view(pair: Mapping[str, np.ndarray], cameras: Sequence[str], image_size: int,
                stored_size: int | None = None) -> np.ndarray:
    """The policy's (n_cams, 3, S, S) uint8 input from a rendered pair, through the dataset's stored size.

    stored_size: the training dataset's stored resolution (None: the same as ``image_size``), so the
    chain render → stored → policy size is the one training frames went through.
    """
    out = []
    for c in cameras:
        x = policy_pixels(pair[c], stored_size or image_size)
        out.append(policy_pixels(x, image_size).transpose(2, 0, 1))
    return np.ascontiguousarray(np.stack(out))


__all__ = ["RENDER_SIZE", "RESAMPLING", "policy_pixels", "policy_view", "render_camera_config"]
