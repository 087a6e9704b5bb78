"""chip_vla: VLA fine-tuning and rollout on a compliant (CHIP-style) Unitree G1."""

import os as _os

# Headless rendering: MuJoCo reads MUJOCO_GL once, at import. EGL works without a display.
_os.environ.setdefault("MUJOCO_GL", "egl")
_os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])

__version__ = "0.1.0"

from chip_vla import _legacy as _legacy  # noqa: E402  (old module paths, one release)

_legacy.install()
