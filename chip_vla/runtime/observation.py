"""What an action source sees at each 20 Hz step, from the sim task env or the robot session alike."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Observation:
    state: np.ndarray  # (58,) observation.state (DESIGN.md): joints, measured 3-point poses (root frame), grasp
    time_s: float  # episode time [s]
    instruction: str  # the task's language instruction
    images: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (H, W, 3) uint8 (empty: not rendered)
