"""The preview written while recording (no display is assumed): one mp4 per episode, optionally a rerun ``.rrd``.

The mp4 frame is the scene camera with the two head-camera images beside it and the status line as
a caption (:func:`chip_vla.runtime.sim.render.compose_frame`). The ``.rrd`` logs, per 20 Hz step, the
head images, the commanded and measured wrist positions, 1/k per hand and the contact forces, on a
``sim_time`` timeline; open it with ``rerun FILE.rrd``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from chip_vla import layout

if TYPE_CHECKING:
    from chip_vla.tasks.env import TaskEnv


class EpisodePreview:
    """mp4 preview of one episode at ``path`` (frames every ``every`` steps)."""

    def __init__(self, path: Path, fps: float, every: int = 2, scene_size: tuple[int, int] = (240, 320)) -> None:
        import av.logging

        from chip_vla.runtime.sim.render import Mp4Writer

        av.logging.set_libav_level(av.logging.ERROR)  # libx264's banner would break the terminal's status line
        if every < 1:
            raise ValueError(f"preview every must be >= 1 step, got {every}")
        self.path = Path(path)
        self.every = int(every)
        self.scene_size = scene_size
        self._writer = Mp4Writer(self.path, fps=fps / self.every)
        self._n = 0

    def add(self, env: TaskEnv, images: dict[str, np.ndarray], caption: str) -> None:
        """Add the current sim view (every ``every``-th call)."""
        from chip_vla.runtime.sim.render import compose_frame, resize_nearest

        self._n += 1
        if (self._n - 1) % self.every or env.renderer is None:
            return
        scene = resize_nearest(env.renderer.scene(env.d), *self.scene_size)
        self._writer.write(compose_frame(scene, images.get("left"), images.get("right"), caption))

    @property
    def frames(self) -> int:
        return self._writer.n_frames

    def close(self) -> None:
        self._writer.close()


class RerunLog:
    """A rerun recording of the whole session, saved to ``path`` (``.rrd``)."""

    def __init__(self, path: Path) -> None:
        import rerun as rr

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rr = rr
        self.rec = rr.RecordingStream("chip_vla_teleop")
        self.rec.save(str(self.path))

    def log(self, t: float, images: dict[str, np.ndarray], action: np.ndarray, state: np.ndarray,
            contact: np.ndarray, episode: int | None) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("sim_time", duration=float(t))
        for cam, img in images.items():
            rec.log(f"camera/{cam}", rr.Image(img))
        for k, hand in enumerate(layout.HANDS):
            rec.log(f"compliance/{hand}", rr.Scalars(float(action[layout.ACTION_COMPLIANCE][k])))
            rec.log(f"contact_force/{hand}", rr.Scalars(float(contact[k])))
            rec.log(f"closure/{hand}", rr.Scalars(float(action[layout.ACTION_HANDS][k])))
        for point in ("left_wrist", "right_wrist"):
            tgt = action[layout.ACTION[f"{point}.pos"]]
            meas = state[layout.STATE[f"{point}.pos"]]
            for i, a in enumerate("xyz"):
                rec.log(f"{point}/target/{a}", rr.Scalars(float(tgt[i])))
                rec.log(f"{point}/measured/{a}", rr.Scalars(float(meas[i])))
        rec.log("episode", rr.Scalars(float(-1 if episode is None else episode)))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
