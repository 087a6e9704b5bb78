"""How the recorder writes a dataset: :class:`RecorderConfig` (what, which episodes, video encoding) and
:class:`RecordSummary` (what a :func:`~chip_vla.data.recorder.record_episodes` call did).

Video default: **lossless** HEVC in planar RGB (``hevc`` / ``gbrp`` / ``x265-params lossless=1``,
preset ``ultrafast``): the decoded training frame is the recorded frame, bit for bit (measured:
mean abs diff 0; ~3 ms per 96 px frame to encode, ~1.5 ms to decode, ~6 kB per frame). LeRobot's
former default (AV1 crf 30, yuv420p) moved the policy's pixels by ~3/255 on smooth images and
blurred thin strokes (ink, the wiper handle); pass ``vcodec="libsvtav1", pix_fmt="yuv420p",
crf=30, preset=None, extra_options={}`` for small files instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from chip_vla import constants as C
from chip_vla.data import features as F

MIN_SVTAV1_SIZE = 32  # libsvtav1 kills the process with SIGFPE below this (measured: 16, 24 px crash)
# bframes=0: with B-frames libx265 hands FFmpeg a garbage DTS for 1- and 2-frame streams and the mp4 muxer
# fails ~20 % of the time ("pts/dts pair unsupported"; measured 7/40 one-frame, 6/30 two-frame; 0/100 with it)
LOSSLESS_X265 = {"x265-params": "lossless=1:log-level=error:bframes=0"}


def check_encodable(height: int, width: int, vcodec: str, pix_fmt: str = "yuv420p") -> None:
    """Refuse image sizes the video encoder cannot take (odd sizes with 4:2:0 chroma, tiny AV1 frames)."""
    if pix_fmt.endswith("420p") and (height % 2 or width % 2):
        raise ValueError(f"image size {height}x{width} must be even ({pix_fmt} video)")
    if vcodec == "libsvtav1" and min(height, width) < MIN_SVTAV1_SIZE:
        raise ValueError(f"image size {height}x{width} is below {MIN_SVTAV1_SIZE} px, which crashes libsvtav1; "
                         "use a larger image or RecorderConfig(vcodec='hevc') (the lossless default)")


@dataclass(frozen=True)
class RecorderConfig:
    """How episodes are written."""

    # --- what is recorded
    task_id: str = ""  # task id (e.g. "wipe_whiteboard"), stored per episode
    instruction: str = ""  # language instruction; a source may override it per episode
    fps: int = C.FPS  # dataset rate [Hz]
    image_size: tuple[int, int] | None = None  # stored (H, W) [px]; None: taken from the first frame
    cameras: tuple[F.CameraInfo, ...] = ()  # intrinsics/extrinsics for meta/chip_vla.json
    robot_type: str = F.ROBOT_TYPE
    # --- which episodes are kept
    keep_failures: bool = True  # False: failed episodes are dropped and another attempt is made
    max_attempts: int | None = None  # attempts before giving up; None: 3 * n (only without keep_failures)
    seed: int = 0  # episode seed = seed + attempt
    max_episode_frames: int = int(C.EPISODE_TIME_LIMIT_S * C.FPS) + 1  # guard against a runaway source
    # --- video encoding (LeRobot's encoder); the default is lossless (module doc)
    vcodec: str = "hevc"  # LeRobot codec name: hevc, h264, libsvtav1, ...
    pix_fmt: str = "gbrp"  # planar RGB: no colour-space conversion, no chroma subsampling
    crf: int | None = None  # quality (lossy codecs); None with the lossless x265 options
    preset: str | int | None = "ultrafast"  # encoder speed preset (codec-specific)
    gop: int = 2
    extra_options: dict[str, Any] = field(default_factory=lambda: dict(LOSSLESS_X265))
    encoder_threads: int | None = None
    streaming_encoding: bool = True  # encode while frames arrive (no PNG round trip)

    def __post_init__(self) -> None:
        if self.fps <= 0:
            raise ValueError(f"fps must be > 0, got {self.fps}")
        if self.image_size is not None and (len(self.image_size) != 2 or min(self.image_size) <= 0):
            raise ValueError(f"image_size must be (H, W) > 0, got {self.image_size}")
        if self.max_episode_frames <= 0:
            raise ValueError(f"max_episode_frames must be > 0, got {self.max_episode_frames}")
        if self.image_size is not None:
            check_encodable(*self.image_size, self.vcodec, self.pix_fmt)

    @classmethod
    def lossy_av1(cls, **kw: Any) -> RecorderConfig:
        """LeRobot's default encoding (AV1 crf 30, yuv420p): ~15x smaller files, lossy."""
        return cls(vcodec="libsvtav1", pix_fmt="yuv420p", crf=30, preset=None, extra_options={}, **kw)

    def encoder(self) -> Any:
        """LeRobot's ``RGBEncoderConfig`` for these settings (validated by LeRobot)."""
        from lerobot.configs import RGBEncoderConfig

        return RGBEncoderConfig(vcodec=self.vcodec, pix_fmt=self.pix_fmt, crf=self.crf, g=self.gop,
                                preset=self.preset, extra_options=dict(self.extra_options))


@dataclass(frozen=True)
class RecordSummary:
    """What :func:`~chip_vla.data.recorder.record_episodes` did."""

    root: Path
    episodes: int  # episodes in the dataset now
    written: int  # episodes written by this call
    attempts: int  # attempts made by this call
    failures_dropped: int  # failed attempts not kept (keep_failures=False)
    frames_written: int
    elapsed_s: float
    repaired: tuple[str, ...] = ()  # files removed by the resume repair

    @property
    def record_fps(self) -> float:
        """Frames written per second of wall time (source + encoding + writing)."""
        return self.frames_written / self.elapsed_s if self.elapsed_s > 0 else 0.0


__all__ = ["LOSSLESS_X265", "MIN_SVTAV1_SIZE", "RecordSummary", "RecorderConfig", "check_encodable"]
