"""VR / external stream in SONIC's planner-message layout: wire formats, mapping, and a live ZMQ stream."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chip_vla.rotations import matrix_to_quat, quat_to_matrix, yaw_matrix
from chip_vla.runtime.control.types import ThreePoint
from chip_vla.runtime.serving.msgpack_codec import pack
from chip_vla.teleop.sonic_message import HEADER_SIZE, PlannerMessage, decode, encode_json, encode_packed
from chip_vla.teleop.stream import StreamConfig, StreamInput, message_to_command


def _msg(**kw) -> PlannerMessage:
    base = dict(mode=0, movement=np.zeros(3), facing=np.array([1.0, 0, 0]), speed=-1.0, height=-1.0)
    base.update(kw)
    return PlannerMessage(**base)


def _vr(targets: ThreePoint) -> tuple[np.ndarray, np.ndarray]:
    """chip_vla targets (head, left, right) -> SONIC vr_position / vr_orientation (left, right, head)."""
    order = [1, 2, 0]
    return targets.pos[order].reshape(9), matrix_to_quat(targets.rot[order]).reshape(12)


def test_packed_layout_is_sonics_and_round_trips():
    pos = np.arange(9) * 0.01
    quat = np.tile([1.0, 0, 0, 0], 3)
    m = _msg(mode=2, movement=np.array([1.0, 0, 0]), speed=0.3, vr_position=pos, vr_orientation=quat,
             vr_compliance=np.array([0.1, 0.5, 0.0]))
    data = encode_packed(m)
    assert data.startswith(b"planner{") and len(data) == len(b"planner") + HEADER_SIZE + 4 * (1 + 3 + 3 + 1 + 1 + 9 + 12 + 3)
    for wire in (data, encode_json(m), pack({"mode": 2, "movement": [1.0, 0, 0], "facing": [1.0, 0, 0], "speed": 0.3,
                                             "vr_position": pos, "vr_orientation": quat,
                                             "vr_compliance": [0.1, 0.5, 0.0]})):
        d = decode(wire)
        assert d.mode == 2 and d.mode_name == "walk" and d.speed == pytest.approx(0.3)
        np.testing.assert_allclose(d.vr_position, pos, atol=1e-6)
        np.testing.assert_allclose(d.vr_compliance, [0.1, 0.5, 0.0], atol=1e-6)


def test_message_to_command_orders_points_scales_compliance_and_steers_the_base():
    R = quat_to_matrix(np.array([[1.0, 0, 0, 0], [0.9238795, 0, 0.3826834, 0], [0.9238795, 0, 0, 0.3826834]]))
    cur = ThreePoint(np.zeros((3, 3)), np.stack([np.eye(3)] * 3))
    sonic_pos = np.array([0.3, 0.2, 0.0, 0.3, -0.2, 0.1, 0.0, 0.0, 0.4])  # left, right, head
    sonic_quat = matrix_to_quat(R).reshape(12)
    m = _msg(mode=2, movement=np.array([0.0, 1.0, 0.0]), facing=np.array([0.0, 1.0, 0.0]), speed=0.3,
             vr_position=sonic_pos, vr_orientation=sonic_quat, vr_compliance=np.array([0.1, 0.3, 0.2]))
    yaw = math.pi / 2  # the robot already faces world +y
    c = message_to_command(m, yaw, cur, StreamConfig())
    np.testing.assert_allclose(c.targets.pos, [[0.0, 0.0, 0.4], [0.3, 0.2, 0.0], [0.3, -0.2, 0.1]])
    np.testing.assert_allclose(c.targets.rot, R[[2, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(c.compliance, [0.01, 0.03])  # SONIC's units are 1/k x 10; head ignored
    # walking toward world +y while facing +y is straight ahead in the root frame, no turning
    assert c.base.vx == pytest.approx(0.3) and c.base.vy == pytest.approx(0.0, abs=1e-9)
    assert c.base.yaw_rate == pytest.approx(0.0, abs=1e-9) and c.base.height == pytest.approx(0.74)
    # facing world +x from yaw +90 deg: turn right (negative yaw rate), standing still in idle
    c2 = message_to_command(_msg(mode=0, movement=np.array([1.0, 0, 0])), yaw, cur, StreamConfig())
    assert c2.base.vx == 0 and c2.base.vy == 0 and c2.base.yaw_rate == pytest.approx(-1.5 * math.pi / 2)
    assert c2.targets is None and c2.compliance is None  # no vr fields: targets and compliance untouched
    sq = message_to_command(_msg(mode=4, height=-1.0), 0.0, cur, StreamConfig())
    assert sq.base.height == pytest.approx(0.55)


def test_pull_socket_holds_the_last_valid_message(tmp_path):
    import zmq

    ep = f"ipc://{tmp_path}/pull.sock"
    with StreamInput(StreamConfig(endpoint=ep, socket="pull")) as s:
        push = zmq.Context.instance().socket(zmq.PUSH)
        push.setsockopt(zmq.LINGER, 0)
        push.connect(ep)
        push.send(encode_json(_msg(mode=1)))
        push.send(b"planner{not json")
        push.send(encode_json(_msg(mode=9)))  # unknown mode
        got = 0
        for _ in range(50):
            s.poll(0.1)
            if s.received >= 3:
                break
        got = s.valid
        push.close()
    assert got == 1 and s.errors == 2 and s.last.mode == 1
    assert "mode" in s.last_error and "supported mode" in s.last_error


def test_live_sonic_stream_drives_the_wrist_and_the_compliance(tmp_path):
    import zmq

    from chip_vla.teleop.session import SessionConfig, TeleopSession

    ep = f"ipc://{tmp_path}/planner.sock"
    pub = zmq.Context.instance().socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.bind(ep)  # the VR sender binds, chip_vla subscribes (as SONIC's deploy does)
    s = TeleopSession(SessionConfig(task_id="box_lift", realtime=False, status=False,
                                    stream=StreamConfig(endpoint=ep, socket="sub", timeout_s=10.0)))
    try:
        s.start()
        t0 = s.operator.targets.copy()
        wrist0 = s.obs.state[47:50].copy()  # measured right wrist, root frame
        goal = t0.copy()
        goal.pos[2] += [0.04, -0.02, 0.03]  # right wrist: forward, out, up
        # keep the sender's heading = the robot's start heading (world frame)
        R = s.env.d.xmat[s.env.g1.root_body].reshape(3, 3)
        facing = yaw_matrix(math.atan2(R[1, 0], R[0, 0]))[:, 0]
        pos, quat = _vr(goal)
        stiff = encode_packed(_msg(facing=facing, vr_position=pos, vr_orientation=quat,
                                   vr_compliance=np.array([0.0, 0.0, 0.0])))

        def send(data: bytes) -> None:
            pub.send(data)
            assert s.stream.poll(2.0) >= 0

        for _ in range(200):  # ZMQ's slow joiner: the first messages may be lost before the SUB connects
            pub.send(stiff)
            if s.stream.poll(0.02):
                break
        assert s.stream.valid >= 1, "no stream message arrived"
        for _ in range(20):  # 1 s at 20 Hz, the sender streaming at the same rate
            send(stiff)
            assert s.tick()
        wrist = s.obs.state[47:50]
        np.testing.assert_allclose(s.operator.targets.pos, goal.pos, atol=1e-6)
        assert np.linalg.norm(wrist - goal.pos[2]) < 0.01  # the robot's wrist followed the stream
        assert np.linalg.norm(wrist - wrist0) > 0.04
        k = s.env.loop.controller.diag.stiffness
        assert k[0] == pytest.approx(k[1]) and k[1] > 1000  # 1/k = 0: the stiff mode

        # the operator turns the right hand compliant from the stream: 0.3 x 0.1 = 0.03 m/N
        soft = encode_packed(_msg(facing=facing, vr_position=pos, vr_orientation=quat,
                                  vr_compliance=np.array([0.0, 0.3, 0.0])))
        for _ in range(2):
            send(soft)
            assert s.tick()
        assert s.operator.compliance[1] == pytest.approx(0.03, abs=1e-7)
        assert s.operator.to_action()[28] == pytest.approx(0.03, abs=1e-7)
        k = s.env.loop.controller.diag.stiffness
        assert k[1] == pytest.approx(1 / 0.03, rel=1e-3) and k[0] > 1000  # reached the controller

        # malformed messages are dropped, the last valid one is held
        bad_quat = quat.copy()
        bad_quat[4:8] *= 0.5
        nan_pos = pos.copy()
        nan_pos[3] = np.nan
        for bad in (encode_packed(_msg(vr_position=pos, vr_orientation=bad_quat)),
                    encode_json(_msg(vr_position=nan_pos)), b"planner" + b"\x00" * 7):
            send(bad)
            assert s.tick()
        assert s.stream.errors == 3 and s.summary().stream_errors == 3
        assert s.operator.compliance[1] == pytest.approx(0.03, abs=1e-7)
        np.testing.assert_allclose(s.operator.targets.pos, goal.pos, atol=1e-6)
        assert any("vr_orientation" in m and "norm" in m for m in s.messages)
        assert any("vr_position" in m and "NaN" in m for m in s.messages)
    finally:
        s.close()
        pub.close()
    assert s.summary().stream_errors == 3 and s.summary().stream_valid >= 23  # counts survive close()


def test_rerun_log_writes_an_rrd(tmp_path):
    from chip_vla.teleop.preview import RerunLog

    log = RerunLog(tmp_path / "s.rrd")
    img = np.zeros((32, 32, 3), np.uint8)
    for t in range(3):
        log.log(0.05 * t, {"left": img, "right": img}, np.zeros(35), np.zeros(58), np.array([1.0, 2.0]), 0)
    log.close()
    assert (tmp_path / "s.rrd").stat().st_size > 1000
