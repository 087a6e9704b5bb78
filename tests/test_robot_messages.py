"""unitree_hg LowCmd_/LowState_ bytes: layouts and CRC against unitree_sdk2py, and the rejection of bad messages."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from chip_vla.runtime.robot import dds_messages as dm

sdk = pytest.importorskip("unitree_sdk2py")
from unitree_sdk2py.idl.default import (  # noqa: E402
    unitree_go_msg_dds__SportModeState_,
    unitree_hg_msg_dds__LowCmd_,
    unitree_hg_msg_dds__LowState_,
)
from unitree_sdk2py.utils.crc import CRC  # noqa: E402


def f32(rng, scale=1.0) -> float:
    return float(np.float32(rng.normal() * scale))


def random_idl_cmd(seed: int):
    rng = np.random.default_rng(seed)
    msg = unitree_hg_msg_dds__LowCmd_()
    msg.mode_pr, msg.mode_machine = int(rng.integers(0, 2)), int(rng.integers(0, 256))
    for m in msg.motor_cmd:
        m.mode = int(rng.integers(0, 256))
        m.q, m.dq, m.tau, m.kp, m.kd = f32(rng), f32(rng), f32(rng, 10), f32(rng, 50), f32(rng)
        m.reserve = int(rng.integers(0, 2**32))
    msg.reserve = [int(x) for x in rng.integers(0, 2**32, 4)]
    return msg


def random_idl_state(seed: int):
    rng = np.random.default_rng(seed)
    s = unitree_hg_msg_dds__LowState_()
    s.version = [int(x) for x in rng.integers(0, 2**32, 2)]
    s.mode_pr, s.mode_machine, s.tick = 0, int(rng.integers(0, 256)), int(rng.integers(0, 2**32))
    s.imu_state.quaternion = [f32(rng) for _ in range(4)]
    s.imu_state.gyroscope = [f32(rng) for _ in range(3)]
    s.imu_state.accelerometer = [f32(rng) for _ in range(3)]
    s.imu_state.rpy = [f32(rng) for _ in range(3)]
    s.imu_state.temperature = int(rng.integers(-100, 100))
    for ms in s.motor_state:
        ms.mode = int(rng.integers(0, 256))
        ms.q, ms.dq, ms.ddq, ms.tau_est, ms.vol = (f32(rng) for _ in range(5))
        ms.temperature = [int(x) for x in rng.integers(-50, 100, 2)]
        ms.sensor = [int(x) for x in rng.integers(0, 2**32, 2)]
        ms.motorstate = int(rng.integers(0, 2**32))
        ms.reserve = [int(x) for x in rng.integers(0, 2**32, 4)]
    s.wireless_remote = [int(x) for x in rng.integers(0, 256, 40)]
    s.reserve = [int(x) for x in rng.integers(0, 2**32, 4)]
    return s


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lowcmd_bytes_and_crc_match_unitree_sdk(seed):
    msg = random_idl_cmd(seed)
    crc = CRC()
    msg.crc = crc.Crc(msg)  # unitree's packing + its compiled crc32_core
    wire = msg.serialize(use_version_2=False)
    rec = dm.lowcmd_from_wire(wire)
    assert len(wire) - 4 == dm.LOWCMD_WIRE_SIZE
    assert dm.lowcmd_to_wire(rec.copy(), set_crc=False) == wire  # byte-exact both ways
    assert dm.message_crc(rec) == msg.crc
    assert dm.crc_ok(rec)
    # fields decoded where the IDL says
    assert rec["motor_cmd"]["q"][7] == pytest.approx(msg.motor_cmd[7].q)
    assert int(rec["motor_cmd"]["mode"][0]) == msg.motor_cmd[0].mode
    assert int(rec["mode_machine"]) == msg.mode_machine
    # the IDL round trip of our own encoding
    assert dm.lowcmd_to_idl(rec) == msg


@pytest.mark.parametrize("seed", [0, 1])
def test_lowstate_bytes_and_crc_match_unitree_sdk(seed):
    s = random_idl_state(seed)
    s.crc = CRC().Crc(s)
    wire = s.serialize(use_version_2=False)
    rec = dm.lowstate_from_wire(wire)
    assert dm.lowstate_to_wire(rec.copy(), set_crc=False) == wire
    assert dm.message_crc(rec) == s.crc
    assert rec["motor_state"]["tau_est"][28] == pytest.approx(s.motor_state[28].tau_est)
    assert int(rec["imu_state"]["temperature"]) == s.imu_state.temperature
    assert dm.lowstate_to_idl(rec).serialize(use_version_2=False) == wire  # (uint8 arrays come back as bytes)


def test_crc32_core_equals_unitree_bitwise_reference():
    crc = CRC()
    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 250):
        words = [int(x) for x in rng.integers(0, 2**32, n, dtype=np.uint64)]
        data = b"".join(struct.pack("<I", w) for w in words)
        assert dm.crc32_core(data) == crc._crc_py(words) == crc._crc_ctypes(words)
    with pytest.raises(dm.MessageError, match="multiple of 4"):
        dm.crc32_core(b"abc")


def test_odometry_offsets_match_idl():
    s = unitree_go_msg_dds__SportModeState_()
    s.position, s.velocity, s.imu_state.quaternion = [1.5, -2.0, 0.75], [0.1, 0.2, -0.3], [0.5, 0.5, 0.5, 0.5]
    pos, vel = dm.odom_from_wire(s.serialize(use_version_2=False))
    np.testing.assert_allclose(pos, [1.5, -2.0, 0.75], atol=1e-6)
    np.testing.assert_allclose(vel, [0.1, 0.2, -0.3], atol=1e-6)
    from unitree_sdk2py.idl.unitree_go.msg.dds_ import SportModeState_

    back = SportModeState_.deserialize(dm.odom_to_wire(pos, vel, [0.5, 0.5, 0.5, 0.5]))
    np.testing.assert_allclose(back.position, pos, atol=1e-6)
    np.testing.assert_allclose(back.imu_state.quaternion, [0.5] * 4)


def good_cmd() -> np.ndarray:
    rec = dm.new_lowcmd()
    rec["mode_machine"] = 5
    m = rec["motor_cmd"]
    m["mode"][:29] = 1
    m["kp"][:29], m["kd"][:29], m["q"][:29] = 40.0, 1.0, 0.1
    rec["crc"] = dm.message_crc(rec)
    return rec


def test_valid_lowcmd_accepted():
    assert dm.lowcmd_errors(good_cmd(), mode_machine=5) == []


def test_bad_crc_rejected():
    rec = good_cmd()
    rec["motor_cmd"]["q"][3] += 0.5  # content changed after the CRC was set
    errors = dm.lowcmd_errors(rec)
    assert len(errors) == 1 and errors[0].startswith("bad CRC")
    st = dm.new_lowstate()
    wire = bytearray(dm.lowstate_to_wire(st))
    wire[100] ^= 0x01
    assert dm.lowstate_errors(dm.lowstate_from_wire(bytes(wire)))[0].startswith("bad CRC")


@pytest.mark.parametrize("disable,enable", [((5,), ()), ((), (30,)), (tuple(range(23, 29)), ())])
def test_wrong_motor_count_rejected(disable, enable):
    rec = good_cmd()
    for i in disable:
        rec["motor_cmd"]["mode"][i] = 0
    for i in enable:
        rec["motor_cmd"]["mode"][i] = 1
    rec["crc"] = dm.message_crc(rec)
    errors = dm.lowcmd_errors(rec)
    assert any(e.startswith("wrong motor count") for e in errors), errors
    assert not any(e.startswith("bad CRC") for e in errors)


def test_wrong_size_or_encoding_rejected():
    wire = dm.lowcmd_to_wire(good_cmd())
    with pytest.raises(dm.MessageError, match="payload is 972 bytes, expected 1000"):
        dm.lowcmd_from_wire(wire[:-28])  # one motor slot short
    with pytest.raises(dm.MessageError, match="little-endian"):
        dm.lowcmd_from_wire(b"\x00\x00\x00\x00" + wire[4:])  # big-endian CDR header
    with pytest.raises(dm.MessageError, match="LowState_"):
        dm.lowstate_from_wire(wire)  # a LowCmd on the state topic


def test_non_finite_and_mode_machine_rejected():
    rec = good_cmd()
    rec["motor_cmd"]["tau"][2] = np.nan
    rec["crc"] = dm.message_crc(rec)
    assert "non-finite q/dq/tau/kp/kd" in dm.lowcmd_errors(rec)
    assert any("mode_machine" in e for e in dm.lowcmd_errors(good_cmd(), mode_machine=6))
    st = dm.new_lowstate()
    st["imu_state"]["quaternion"] = (2.0, 0.0, 0.0, 0.0)
    st["crc"] = dm.message_crc(st)
    assert "norm 2.0000" in dm.lowstate_errors(st)[0]
