"""The episodes of a teleop session: which seed comes next, the recording, the per-episode preview, the counts.

:class:`EpisodeBook` wraps the optional :class:`~chip_vla.data.recorder.DatasetRecorder` (practice
sessions have none: episodes are then counted but not written) and the mp4 preview of the episode
in progress (kept for saved episodes, deleted for discarded ones). Seeds: the recorder's next
attempt (``seed + attempt``), so a discarded attempt moves on to the next seed; without a recorder
every episode uses the session's seed.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from chip_vla.constants import FPS
from chip_vla.data.source import EpisodeResult, EpisodeSpec, Frame

if TYPE_CHECKING:
    from chip_vla.data.recorder import DatasetRecorder
    from chip_vla.tasks.env import TaskEnv


class EpisodeBook:
    """See module doc. ``preview_root``: folder of the mp4 previews (None: no preview)."""

    def __init__(self, recorder: DatasetRecorder | None = None, preview_root: Path | None = None, preview_every: int = 2,
                 seed: int = 0) -> None:
        self.recorder = recorder
        self.preview_root = preview_root if recorder is not None else None
        self.preview_every = preview_every
        self.seed = seed
        self.current: EpisodeSpec | None = None
        self.saved = self.successes = self.discarded = 0
        self.previews: list[str] = []
        self._preview = None

    @property
    def recording(self) -> bool:
        return self.current is not None and self.recorder is not None

    def next_spec(self) -> EpisodeSpec:
        """The episode :meth:`begin` would start (its seed is the scene to reset to)."""
        if self.recorder is not None:
            return self.recorder.next_spec
        return EpisodeSpec(index=self.saved, attempt=self.saved + self.discarded, seed=self.seed)

    def begin(self, spec: EpisodeSpec) -> None:
        if self.current is not None:
            raise RuntimeError("an episode is already in progress; end or discard it first")
        if self.recorder is not None:
            self.recorder.begin_episode(spec)
            if self.preview_root is not None:
                from chip_vla.teleop.preview import EpisodePreview

                path = self.preview_root / f"episode_{spec.index:06d}_attempt_{spec.attempt:04d}.mp4"
                self._preview = EpisodePreview(path, FPS, self.preview_every)
        self.current = spec

    def add_frame(self, frame: Frame) -> None:
        if self.recording:
            self.recorder.add_frame(frame)

    def add_preview(self, env: TaskEnv, images: dict[str, np.ndarray], caption: str) -> None:
        if self._preview is not None:
            self._preview.add(env, images, caption)

    def end(self, result: EpisodeResult) -> str:
        """Save the episode in progress (when recording); returns the message to show."""
        spec = self.current
        ok = bool(result.success)
        verdict = "success" if ok else "failure: " + str(result.info.get("failure_mode"))
        if self.recorder is not None:
            rec = self.recorder.end_episode(result)
            msg = f"episode {rec.index} saved ({verdict}, {rec.length} frames, seed {rec.seed})"
        else:
            msg = f"episode {spec.index} ended ({verdict}; not recorded)"
        self.saved += 1
        self.successes += ok
        self._close_preview(keep=True)
        self.current = None
        return msg

    def discard(self, why: str) -> str:
        """Drop the episode in progress (nothing of it stays on disk; the attempt counts)."""
        spec = self.current
        if self.recorder is not None:
            self.recorder.discard_episode(count_attempt=True)
        self.discarded += 1
        self._close_preview(keep=False)
        self.current = None
        return f"episode {spec.index} {why}: nothing of it was kept"

    def _close_preview(self, keep: bool) -> None:
        if self._preview is None:
            return
        self._preview.close()
        if keep and self._preview.frames:
            self.previews.append(str(self._preview.path))
        else:
            self._preview.path.unlink(missing_ok=True)
        self._preview = None

    def close(self) -> str | None:
        """Discard an episode in progress, write the dataset's stats; returns a message if one was discarded."""
        msg = self.discard("discarded (session ended)") if self.current is not None else None
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        return msg
