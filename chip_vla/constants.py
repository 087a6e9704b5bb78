"""Feature / batch keys and fixed rates shared by data, model and runtime (never spell them inline)."""

from __future__ import annotations

# LeRobot feature keys
OBS_IMAGE_LEFT = "observation.images.left"
OBS_IMAGE_RIGHT = "observation.images.right"
OBS_IMAGES = (OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT)
CAMERA_NAMES = ("left", "right")
OBS_STATE = "observation.state"
ACTION = "action"
TASK = "task"
# extra per-frame columns written by chip-vla collect
CONTACT_FORCE = "observation.contact_force"  # (2,) normal contact force per hand [N]
ASSISTS = "info.assists"  # (2,) base_assist, grasp_assist on/off at this frame
EPISODE_SUCCESS = "episode_success"

# training-batch keys (chip_vla.data.training -> chip_vla.model)
BATCH_IMAGES = "images"  # (B, n_cams, 3, H, W) uint8 or float
BATCH_STATE = "state"  # (B, 58)
BATCH_ACTION = "action"  # (B, H, 35)
BATCH_ACTION_PAD = "action_is_pad"  # (B, H) bool, True where padded past the episode end
BATCH_INSTRUCTION = "instruction"  # list[str] of length B
BATCH_TASK_INDEX = "task_index"  # (B,) int
BATCH_EMBODIMENT = "embodiment_id"  # (B,) int
BATCH_STATE_HISTORY = "state_history"  # (B, n_hist, 58) past measured states (ChipVLAConfig.state_history)
BATCH_IMAGE_FEATURES = "image_features"  # (B, n_cams, P, C) cached frozen-encoder tokens (train.feature_cache)

# rates
FPS = 20  # dataset / policy rate [Hz]
CHUNK = 16  # action horizon H
N_ACTION_STEPS = 8  # executed steps of each chunk before re-planning
EPISODE_TIME_LIMIT_S = 120.0
