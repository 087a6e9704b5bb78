"""Sequential video decoding (PyAV) of one episode's frames, and plain mp4 encoding.

Decoding maps each decoded frame to a table row by its presentation time:
``row = round((t_frame - from_ts) * fps)``. It insists on exactly one frame per row, so a
truncated file, a missing frame, or a video at another frame rate than the table raises a
:class:`~chip_vla.data.errors.DataError` naming the file instead of silently shifting frames.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from chip_vla.data.errors import EmptyEpisodeError, FpsMismatchError, MissingFileError, VideoError

_RATE_TOL = 0.01  # relative tolerance on the stream's average frame rate
RESAMPLING_VERSION = "cv2-area/1"  # what resize_rgb does; caches of resized frames are keyed by it


def resize_rgb(img: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    """(H, W, 3) uint8 -> (size[0], size[1], 3); area filter when shrinking."""
    if size is None or img.shape[:2] == tuple(size):
        return img
    import cv2

    h, w = size
    interp = cv2.INTER_AREA if h < img.shape[0] or w < img.shape[1] else cv2.INTER_LINEAR
    return cv2.resize(img, (w, h), interpolation=interp)


def decode_episode_frames(path: Path | str, from_ts: float, n: int, fps: float,
                          size: tuple[int, int] | None = None, field: str = "video") -> np.ndarray:
    """Decode the ``n`` frames of an episode starting at ``from_ts`` [s] -> (n, H, W, 3) uint8.

    size: (H, W) to resize to; None keeps the stored resolution.
    """
    import av

    path = Path(path)
    if n <= 0:
        raise EmptyEpisodeError(path, field, f"asked for {n} frames", "an episode of at least 1 frame")
    if not path.is_file():
        raise MissingFileError(path, field, "video file not found", f"an mp4 with {n} frames")
    out: np.ndarray | None = None
    filled = np.zeros(n, dtype=bool)
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise VideoError(path, field, "has no video stream", "an mp4 with one video stream")
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            rate = float(stream.average_rate) if stream.average_rate else None
            if rate is not None and abs(rate - fps) > _RATE_TOL * fps:
                raise FpsMismatchError(path, field, f"video runs at {rate:.3f} fps", f"{fps} fps like the table")
            if from_ts > 0:
                container.seek(max(int(from_ts / stream.time_base) - 1, 0), backward=True, any_frame=False,
                               stream=stream)
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                t = float(frame.pts * stream.time_base)
                k = round((t - from_ts) * fps)
                if k < 0:
                    continue
                if k >= n:
                    break
                if abs((t - from_ts) * fps - k) > 0.25:
                    raise FpsMismatchError(path, field, f"frame at {t:.4f} s is off the {fps} fps grid of the "
                                           f"table", f"frames every 1/{fps} s")
                if filled[k]:
                    raise FpsMismatchError(path, field, f"two frames fall on row {k}",
                                           f"one frame per 1/{fps} s like the table")
                img = resize_rgb(frame.to_ndarray(format="rgb24"), size)
                if out is None:
                    out = np.empty((n, *img.shape), dtype=np.uint8)
                out[k] = img
                filled[k] = True
    except av.error.FFmpegError as e:
        raise VideoError(path, field, f"cannot be decoded ({e})", "a complete, readable mp4") from None
    if not filled.all():
        got = int(filled.sum())
        raise VideoError(path, field, f"holds {got} of the episode's {n} frames from {from_ts:.3f} s "
                         f"(first missing row {int(np.argmin(filled))})",
                         f"{n} frames at {fps} fps (a truncated or shorter video?)")
    return out  # type: ignore[return-value]  # n > 0 and every row filled


def encode_mp4(frames: Iterable[np.ndarray], path: Path | str, fps: int, codec: str = "libx264",
               crf: int = 18, gop: int = 2, pix_fmt: str = "yuv420p") -> int:
    """Encode (H, W, 3) uint8 RGB frames to ``path``; returns the number of frames written."""
    from fractions import Fraction

    import av

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with av.open(str(path), mode="w") as container:
        stream = None
        for img in frames:
            if stream is None:
                stream = container.add_stream(codec, rate=Fraction(fps, 1))
                stream.height, stream.width = img.shape[:2]
                stream.pix_fmt = pix_fmt
                opts = {"g": str(gop)}
                if codec in ("libx264", "libx265", "libsvtav1"):
                    opts["crf"] = str(crf)
                if codec == "libx264":
                    opts["x264-params"] = "log-level=error"  # its per-file statistics otherwise go to stderr
                stream.options = opts
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            frame.pts = n
            frame.time_base = Fraction(1, fps)
            for pkt in stream.encode(frame):
                container.mux(pkt)
            n += 1
        if stream is not None:
            for pkt in stream.encode():
                container.mux(pkt)
    return n
