"""Camera sources of the robot backend: fake, OpenCV (on a generated video file), ZMQ stream."""

from __future__ import annotations

import time

import numpy as np
import pytest

from chip_vla.runtime.robot.cameras import (
    CameraError,
    FakeFrameSource,
    OpenCVFrameSource,
    StereoFrame,
    ZmqFramePublisher,
    ZmqFrameSource,
    policy_images,
)


def test_fake_source_and_policy_layout():
    src = FakeFrameSource(32, 48, seed=1)
    f0, f1 = src.read(), src.read()
    assert (f0.seq, f1.seq) == (0, 1) and f0.left.shape == (32, 48, 3) and f0.left.dtype == np.uint8
    assert tuple(f1.left[0, 0]) == (1, 0, 255)
    np.testing.assert_array_equal(f0.right[5, 10], f0.left[5, 7])  # 3 px disparity
    img = policy_images(StereoFrame(f0.left[:, :32], f0.right[:, :32], 0.0, 0), 32)
    assert img.shape == (2, 3, 32, 32) and img.dtype == np.uint8
    np.testing.assert_array_equal(img[0, :, 4, 9], f0.left[4, 9])  # channels first, [left, right]
    np.testing.assert_array_equal(img[1, :, 4, 9], f0.right[4, 9])
    assert policy_images(f0, 16).shape == (2, 3, 16, 16)


@pytest.mark.parametrize("jpeg", [None, 95])
def test_zmq_stream_round_trip(jpeg):
    pub = ZmqFramePublisher("tcp://127.0.0.1:*", jpeg_quality=jpeg)
    sub = ZmqFrameSource(pub.endpoint)
    try:
        y, x = np.mgrid[0:24, 0:24]
        smooth = np.stack([10 * x, 10 * y, 128 + 0 * x], -1).astype(np.uint8)  # JPEG-friendly
        frame = StereoFrame(smooth, smooth[:, ::-1].copy(), 1.5, 7)
        got = None
        deadline = time.monotonic() + 10
        while got is None and time.monotonic() < deadline:  # PUB/SUB: the first frames may predate the subscription
            pub.publish(frame)
            got = sub.read(timeout_s=0.05)
        assert got is not None and got.seq == frame.seq
        if jpeg is None:
            np.testing.assert_array_equal(got.left, frame.left)
        else:
            assert np.abs(got.left.astype(int) - frame.left).mean() < 4
    finally:
        sub.close()
        pub.close()


def test_zmq_malformed_frame_is_a_clear_error():
    import zmq

    ctx = zmq.Context.instance()
    pub = ctx.socket(zmq.PUB)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    sub = ZmqFrameSource(f"tcp://127.0.0.1:{port}")
    try:
        deadline = time.monotonic() + 10
        with pytest.raises(CameraError, match="malformed frame"):
            while time.monotonic() < deadline:
                pub.send(b"\x93not msgpack of a frame")
                sub.read(timeout_s=0.05)
        assert sub.dropped_malformed >= 1
    finally:
        sub.close()
        pub.close(0)


def test_opencv_source_splits_side_by_side(tmp_path):
    cv2 = pytest.importorskip("cv2")
    path = str(tmp_path / "sbs.avi")
    vw = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 24))
    if not vw.isOpened():
        pytest.skip("no MJPG writer in this OpenCV build")
    frame = np.zeros((24, 64, 3), np.uint8)
    frame[:, :32] = (0, 0, 255)  # BGR red on the left half
    frame[:, 32:] = (255, 0, 0)  # blue on the right half
    for _ in range(3):
        vw.write(frame)
    vw.release()
    src = OpenCVFrameSource(path, layout="side_by_side", size=(16, 16))
    f = src.read()
    src.close()
    assert f is not None and f.left.shape == (16, 16, 3)
    assert f.left[8, 8, 0] > 200 and f.left[8, 8, 2] < 60  # RGB: red left
    assert f.right[8, 8, 2] > 200 and f.right[8, 8, 0] < 60


def test_opencv_missing_device_and_bad_layout():
    with pytest.raises(CameraError, match="cannot open camera device"):
        OpenCVFrameSource("/nonexistent/video_device_for_test")
    with pytest.raises(CameraError, match="layouts are: side_by_side, mono"):
        OpenCVFrameSource(0, layout="stereo")
