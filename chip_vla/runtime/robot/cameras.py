"""Stereo camera frames for the robot backend: one interface, three sources (fake, OpenCV device, ZMQ stream).

A :class:`FrameSource` returns :class:`StereoFrame` (``left``, ``right``: (H, W, 3) uint8 RGB) or
None when no new frame came within the timeout; :func:`policy_images` turns a frame into the
``(2, 3, S, S)`` uint8 array of the policy's ``images`` input (DESIGN.md "Images").

* :class:`FakeFrameSource`: deterministic patterns (tests, dry runs).
* :class:`OpenCVFrameSource`: a V4L2/UVC device read with OpenCV; ``layout="side_by_side"`` splits
  one frame into left/right halves (stereo cameras that expose one wide image), ``"mono"``
  duplicates a single camera into both eyes (a degraded mode: the policy sees no disparity).
* :class:`ZmqFrameSource`: a ZMQ SUB stream of msgpack frames (the camera process on the robot's
  Jetson publishes with :class:`ZmqFramePublisher`); ``CONFLATE`` keeps only the newest frame.
  Message: ``{"seq": int, "stamp": float, "left": ndarray | {"jpeg": bytes}, "right": ...}``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from chip_vla.runtime.errors import ChipRuntimeError
from chip_vla.runtime.serving import msgpack_codec
from chip_vla.runtime.serving.auth import AuthConfig, SocketGuard


class CameraError(ChipRuntimeError, RuntimeError):
    """A camera source cannot deliver (device missing, malformed stream message, ...)."""


@dataclass
class StereoFrame:
    left: np.ndarray  # (H, W, 3) uint8 RGB
    right: np.ndarray  # (H, W, 3) uint8 RGB
    stamp: float  # capture time [s] (source clock)
    seq: int


class FrameSource(Protocol):
    def read(self, timeout_s: float = 0.1) -> StereoFrame | None: ...

    def close(self) -> None: ...


def _resize(img: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    if size is None or img.shape[:2] == size:
        return img
    import cv2

    return cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA)


def policy_images(frame: StereoFrame, size: int) -> np.ndarray:
    """(2, 3, size, size) uint8: [left, right], channels first, as ``predict_action_chunk`` takes them."""
    out = np.stack([_resize(np.asarray(im, np.uint8), (size, size)) for im in (frame.left, frame.right)])
    if out.shape != (2, size, size, 3):
        raise CameraError(f"stereo images have shape {out.shape[1:]}, expected (H, W, 3) RGB")
    return np.ascontiguousarray(out.transpose(0, 3, 1, 2))


class FakeFrameSource:
    """Deterministic frames: a per-eye gradient, with the frame number written into pixel (0, 0)."""

    def __init__(self, height: int = 96, width: int = 96, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        base = rng.integers(0, 200, (height, width, 3), dtype=np.uint8)
        self._eyes = (base, np.roll(base, 3, axis=1))  # a 3 px disparity
        self.seq = 0

    def read(self, timeout_s: float = 0.1) -> StereoFrame:
        left, right = self._eyes[0].copy(), self._eyes[1].copy()
        left[0, 0] = right[0, 0] = (self.seq % 256, (self.seq // 256) % 256, 255)
        frame = StereoFrame(left, right, time.monotonic(), self.seq)
        self.seq += 1
        return frame

    def close(self) -> None:
        pass


class OpenCVFrameSource:
    """A camera device through OpenCV (``cv2.VideoCapture``)."""

    def __init__(self, device: int | str = 0, layout: str = "side_by_side", size: tuple[int, int] | None = None,
                 capture_size: tuple[int, int] | None = None) -> None:
        import cv2

        if layout not in ("side_by_side", "mono"):
            raise CameraError(f"unknown camera layout {layout!r}; layouts are: side_by_side, mono")
        self.layout, self.size = layout, size
        self.cap = cv2.VideoCapture(device)
        if not self.cap.isOpened():
            raise CameraError(f"cannot open camera device {device!r} with OpenCV")
        if capture_size is not None:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, capture_size[1])
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, capture_size[0])
        self.seq = 0

    def read(self, timeout_s: float = 0.1) -> StereoFrame | None:
        import cv2

        ok, bgr = self.cap.read()
        if not ok:
            return None
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if self.layout == "side_by_side":
            w = rgb.shape[1] // 2
            left, right = rgb[:, :w], rgb[:, w:2 * w]
        else:
            left = right = rgb
        frame = StereoFrame(_resize(left, self.size), _resize(right, self.size), time.monotonic(), self.seq)
        self.seq += 1
        return frame

    def close(self) -> None:
        self.cap.release()


def _encode_image(img: np.ndarray, jpeg_quality: int | None):
    if jpeg_quality is None:
        return np.ascontiguousarray(img, np.uint8)
    import cv2

    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    if not ok:
        raise CameraError("JPEG encoding failed")
    return {"jpeg": buf.tobytes()}


def _decode_image(v) -> np.ndarray:
    if isinstance(v, np.ndarray):
        if v.dtype != np.uint8 or v.ndim != 3 or v.shape[2] != 3:
            raise CameraError(f"stream image has dtype {v.dtype} shape {v.shape}, expected (H, W, 3) uint8")
        return v
    if isinstance(v, dict) and isinstance(v.get("jpeg"), bytes):
        import cv2

        bgr = cv2.imdecode(np.frombuffer(v["jpeg"], np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise CameraError("stream JPEG cannot be decoded")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    raise CameraError(f"stream image is a {type(v).__name__}, expected an array or {{'jpeg': bytes}}")


class ZmqFramePublisher:
    """Publishes stereo frames on a ZMQ PUB socket (``bind``: e.g. ``tcp://127.0.0.1:5556``).

    auth: on a non-loopback ``bind`` the publisher is the CURVE server (``secret_key`` +
        ``authorized_keys`` of the subscribers; :mod:`chip_vla.runtime.serving.auth`): a subscriber
        with another key completes no handshake and receives nothing (logged). Or ``insecure``.
    """

    def __init__(self, bind: str, jpeg_quality: int | None = None, auth: AuthConfig | None = None) -> None:
        import zmq

        auth = auth or AuthConfig()
        self._own_ctx = auth.curve  # the ZAP handler needs a context of its own
        self.ctx = zmq.Context() if self._own_ctx else zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.PUB)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.SNDHWM, 2)
        try:
            self.guard = SocketGuard(self.sock, bind, auth, curve_server=True, what="camera stream")
        except BaseException:
            self.sock.close(0)
            raise
        self.sock.bind(bind)
        self.endpoint = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.jpeg_quality = jpeg_quality

    def publish(self, frame: StereoFrame) -> None:
        self.guard.check()
        self.sock.send(msgpack_codec.pack({"seq": frame.seq, "stamp": frame.stamp,
                                           "left": _encode_image(frame.left, self.jpeg_quality),
                                           "right": _encode_image(frame.right, self.jpeg_quality)}))

    def close(self) -> None:
        self.guard.close()
        self.sock.close(0)
        if self._own_ctx:
            self.ctx.term()


class ZmqFrameSource:
    """Subscribes to a :class:`ZmqFramePublisher` stream; keeps only the newest frame.

    auth: CURVE client keys (``secret_key``, ``server_key`` = the publisher's public key); needed
        for a non-loopback endpoint unless ``insecure``.
    """

    def __init__(self, endpoint: str, size: tuple[int, int] | None = None, auth: AuthConfig | None = None) -> None:
        import zmq

        self.ctx = zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.CONFLATE, 1)
        self.sock.setsockopt(zmq.SUBSCRIBE, b"")
        try:
            self.guard = SocketGuard(self.sock, endpoint, auth, curve_server=False, what="camera client")
        except BaseException:
            self.sock.close(0)
            raise
        self.sock.connect(endpoint)
        self.endpoint, self.size = endpoint, size
        self.dropped_malformed = 0

    def read(self, timeout_s: float = 0.1) -> StereoFrame | None:
        ready = self.sock.poll(int(timeout_s * 1000))
        self.guard.check()
        if not ready:
            return None
        try:
            msg = msgpack_codec.unpack(self.sock.recv())
            left, right = _decode_image(msg["left"]), _decode_image(msg["right"])
            return StereoFrame(_resize(left, self.size), _resize(right, self.size), float(msg["stamp"]),
                               int(msg["seq"]))
        except (msgpack_codec.CodecError, CameraError, KeyError, TypeError, ValueError) as e:
            self.dropped_malformed += 1
            raise CameraError(f"malformed frame on {self.endpoint}: {e}") from None

    def close(self) -> None:
        self.guard.close()
        self.sock.close(0)
