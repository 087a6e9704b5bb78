"""Unitree G1 low-level messages (``unitree_hg`` ``LowCmd_`` / ``LowState_``) as bytes: layouts, CRC, checks.

Two byte layouts of the same fields matter:

* the **C struct** of Unitree's SDK (every nested struct aligned to 4 bytes): what the robot's
  firmware and ``unitree_sdk2py.utils.crc.CRC`` checksum. ``LowCmd_`` is 1004 bytes, ``LowState_``
  2092 bytes; the CRC covers every 32-bit word but the last (the ``crc`` field itself).
* **XCDR1 little endian**, what cyclonedds puts on the wire after its 4-byte encapsulation header:
  the same fields in the same order, but a nested struct is not padded up front, so the first
  motor's ``mode`` byte follows the preceding field directly. ``LowCmd_`` is 1000 bytes of payload,
  ``LowState_`` 2088. Every later byte is the C struct's, shifted by 4.

Messages are numpy records of the C-struct dtypes below (:data:`LOWCMD_DTYPE`,
:data:`LOWSTATE_DTYPE`); :func:`lowcmd_to_wire` / :func:`lowcmd_from_wire` convert to and from
cyclonedds' bytes (header included) without the pure-Python IDL serializer, which costs ~1 ms per
``LowCmd_`` here (too slow for a 500 Hz loop). ``tests/test_robot_messages.py`` checks both layouts
byte for byte against ``unitree_sdk2py``'s IDL classes and its ``CRC``.

CRC: Unitree's ``crc32_core`` is CRC-32/MPEG-2 (polynomial 0x04C11DB7, initial value 0xFFFFFFFF, no
reflection, no final xor) over the struct read as little-endian 32-bit words, each word fed most
significant bit first. :func:`crc32_core` computes it with ``zlib`` on bit-reversed bytes (~15 µs).
"""

from __future__ import annotations

import zlib

import numpy as np

from chip_vla.runtime.errors import ChipRuntimeError

NUM_MOTOR_SLOTS = 35  # motor slots in the unitree_hg messages
NUM_BODY_MOTORS = 29  # slots 0..28 drive the G1's 29 body joints (chip_vla.layout.JOINT_NAMES order)

# XCDR1 little-endian encapsulation headers cyclonedds writes (and XCDR2 LE, accepted on input).
CDR_LE_HEADER = b"\x00\x01\x00\x00"
_ACCEPTED_HEADERS = (b"\x00\x01", b"\x00\x07", b"\x00\x09", b"\x00\x0b")

MOTOR_CMD_DTYPE = np.dtype({
    "names": ["mode", "q", "dq", "tau", "kp", "kd", "reserve"],
    "formats": ["u1", "<f4", "<f4", "<f4", "<f4", "<f4", "<u4"],
    "offsets": [0, 4, 8, 12, 16, 20, 24], "itemsize": 28})
LOWCMD_DTYPE = np.dtype({
    "names": ["mode_pr", "mode_machine", "motor_cmd", "reserve", "crc"],
    "formats": ["u1", "u1", (MOTOR_CMD_DTYPE, NUM_MOTOR_SLOTS), ("<u4", 4), "<u4"],
    "offsets": [0, 1, 4, 984, 1000], "itemsize": 1004})

IMU_DTYPE = np.dtype({
    "names": ["quaternion", "gyroscope", "accelerometer", "rpy", "temperature"],
    "formats": [("<f4", 4), ("<f4", 3), ("<f4", 3), ("<f4", 3), "<i2"],
    "offsets": [0, 16, 28, 40, 52], "itemsize": 56})
MOTOR_STATE_DTYPE = np.dtype({
    "names": ["mode", "q", "dq", "ddq", "tau_est", "temperature", "vol", "sensor", "motorstate", "reserve"],
    "formats": ["u1", "<f4", "<f4", "<f4", "<f4", ("<i2", 2), "<f4", ("<u4", 2), "<u4", ("<u4", 4)],
    "offsets": [0, 4, 8, 12, 16, 20, 24, 28, 36, 40], "itemsize": 56})
LOWSTATE_DTYPE = np.dtype({
    "names": ["version", "mode_pr", "mode_machine", "tick", "imu_state", "motor_state", "wireless_remote",
              "reserve", "crc"],
    "formats": [("<u4", 2), "u1", "u1", "<u4", IMU_DTYPE, (MOTOR_STATE_DTYPE, NUM_MOTOR_SLOTS), ("u1", 40),
                ("<u4", 4), "<u4"],
    "offsets": [0, 8, 9, 12, 16, 72, 2032, 2072, 2088], "itemsize": 2092})

LOWCMD_WIRE_SIZE = 1000  # XCDR payload bytes (after the 4-byte header)
LOWSTATE_WIRE_SIZE = 2088

# (C-struct byte of the first motor's mode, XCDR byte of it): the only place the layouts differ.
_LOWCMD_SPLIT = (4, 2)
_LOWSTATE_SPLIT = (72, 70)


class MessageError(ChipRuntimeError, ValueError):
    """A malformed low-level message (size, header, CRC, motor count, non-finite values)."""


# ----------------------------------------------------------------------------- CRC
_BITREV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _bitrev32(x: int) -> int:
    return int(f"{x:032b}"[::-1], 2)


def crc32_core(data: bytes) -> int:
    """Unitree's ``crc32_core`` over ``data`` (a multiple of 4 bytes) read as little-endian uint32 words."""
    if len(data) % 4:
        raise MessageError(f"CRC input must be a multiple of 4 bytes, got {len(data)}")
    big_endian = np.frombuffer(data, dtype="<u4").astype(">u4").tobytes()  # each word MSB first
    # CRC-32/MPEG-2 == bit-reversed reflected CRC-32 (zlib's) of the bit-reversed bytes, without its xorout
    return _bitrev32(zlib.crc32(big_endian.translate(_BITREV8)) ^ 0xFFFFFFFF)


def c_bytes(rec: np.ndarray) -> bytes:
    """The C struct of a record with zeroed padding (numpy copies leave struct gaps uninitialised)."""
    clean = np.zeros((), dtype=rec.dtype)
    clean[...] = rec
    return clean.tobytes()


def message_crc(rec: np.ndarray) -> int:
    """The CRC a record should carry: over its C struct minus the trailing ``crc`` word."""
    return crc32_core(c_bytes(rec)[:-4])


def crc_ok(rec: np.ndarray) -> bool:
    return int(rec["crc"]) == message_crc(rec)


# ----------------------------------------------------------------------------- records
def new_lowcmd() -> np.ndarray:
    """A zeroed ``LowCmd_`` record (0-d array of :data:`LOWCMD_DTYPE`)."""
    return np.zeros((), dtype=LOWCMD_DTYPE)


def new_lowstate() -> np.ndarray:
    """A zeroed ``LowState_`` record with an identity IMU quaternion."""
    rec = np.zeros((), dtype=LOWSTATE_DTYPE)
    rec["imu_state"]["quaternion"] = (1.0, 0.0, 0.0, 0.0)
    return rec


def _to_wire(rec: np.ndarray, split: tuple[int, int]) -> bytes:
    c = c_bytes(rec)
    c_at, cdr_at = split
    return CDR_LE_HEADER + c[:cdr_at] + c[c_at:c_at + 1] + b"\x00" + c[c_at + 4:]


def _from_wire(data: bytes, split: tuple[int, int], size: int, dtype: np.dtype, name: str) -> np.ndarray:
    if len(data) < 4 or data[:2] not in _ACCEPTED_HEADERS:
        raise MessageError(f"{name}: not a little-endian CDR sample (header {data[:4]!r}); expected {CDR_LE_HEADER!r}")
    payload = data[4:]
    # cyclonedds pads samples to 4 bytes; anything else is a different message
    if len(payload) != size:
        raise MessageError(f"{name}: payload is {len(payload)} bytes, expected {size} (unitree_hg {name} with "
                           f"{NUM_MOTOR_SLOTS} motor slots): wrong message type or motor count")
    c_at, cdr_at = split
    c = payload[:cdr_at] + b"\x00" * (c_at - cdr_at) + payload[cdr_at:cdr_at + 1] + b"\x00\x00\x00" + payload[cdr_at + 2:]
    return np.frombuffer(bytearray(c), dtype=dtype).reshape(())


def _wire_codec(split: int, size: int, dtype: np.dtype, name: str):
    """The (to_wire, from_wire) pair of one message type: ``to_wire(rec, set_crc=True)`` gives header + XCDR
    bytes (setting the record's ``crc`` first unless ``set_crc`` is False); ``from_wire(data)`` the record."""

    def to_wire(rec: np.ndarray, set_crc: bool = True) -> bytes:
        if set_crc:
            rec["crc"] = message_crc(rec)
        return _to_wire(rec, split)

    def from_wire(data: bytes) -> np.ndarray:
        return _from_wire(data, split, size, dtype, name)

    to_wire.__doc__ = f"Header + XCDR bytes of a ``{name}`` record (sets its ``crc`` first unless ``set_crc`` is False)."
    from_wire.__doc__ = f"The ``{name}`` record of header + XCDR bytes (:class:`MessageError` if malformed)."
    return to_wire, from_wire


lowcmd_to_wire, lowcmd_from_wire = _wire_codec(_LOWCMD_SPLIT, LOWCMD_WIRE_SIZE, LOWCMD_DTYPE, "LowCmd_")
lowstate_to_wire, lowstate_from_wire = _wire_codec(_LOWSTATE_SPLIT, LOWSTATE_WIRE_SIZE, LOWSTATE_DTYPE, "LowState_")


# ----------------------------------------------------------------------------- checks
def lowcmd_errors(rec: np.ndarray, n_motors: int = NUM_BODY_MOTORS, mode_machine: int | None = None) -> list[str]:
    """Why a received ``LowCmd_`` must be rejected (empty list: accept).

    Checks the CRC, the motor count (exactly slots ``0..n_motors-1`` enabled with ``mode`` 1 and
    the remaining slots disabled), finite values, non-negative gains and, when given, ``mode_machine``.
    """
    errors = []
    if not crc_ok(rec):
        errors.append(f"bad CRC: message says {int(rec['crc']):#010x}, content gives {message_crc(rec):#010x}")
    m = rec["motor_cmd"]
    enabled = np.flatnonzero(m["mode"] != 0)
    if len(enabled) != n_motors or (n_motors and enabled[-1] != n_motors - 1):
        errors.append(f"wrong motor count: {len(enabled)} motor slots enabled ({enabled.tolist()[:8]}"
                      f"{'...' if len(enabled) > 8 else ''}), expected slots 0..{n_motors - 1} ({n_motors} motors)")
    body = m[:n_motors]
    vals = np.stack([body[k] for k in ("q", "dq", "tau", "kp", "kd")])
    if not np.all(np.isfinite(vals)):
        errors.append("non-finite q/dq/tau/kp/kd")
    elif np.any(body["kp"] < 0) or np.any(body["kd"] < 0):
        errors.append("negative kp/kd")
    if mode_machine is not None and int(rec["mode_machine"]) != mode_machine:
        errors.append(f"mode_machine {int(rec['mode_machine'])} does not match the robot's {mode_machine}")
    return errors


def lowstate_errors(rec: np.ndarray, n_motors: int = NUM_BODY_MOTORS) -> list[str]:
    """Why a received ``LowState_`` must be rejected: bad CRC, non-finite joints/IMU, non-unit quaternion."""
    errors = []
    if not crc_ok(rec):
        errors.append(f"bad CRC: message says {int(rec['crc']):#010x}, content gives {message_crc(rec):#010x}")
    ms = rec["motor_state"][:n_motors]
    imu = rec["imu_state"]
    vals = np.concatenate([ms["q"], ms["dq"], imu["quaternion"], imu["gyroscope"]])
    if not np.all(np.isfinite(vals)):
        errors.append("non-finite joint or IMU values")
    elif abs(float(np.linalg.norm(imu["quaternion"])) - 1.0) > 1e-3:
        errors.append(f"IMU quaternion has norm {float(np.linalg.norm(imu['quaternion'])):.4f}, expected 1")
    return errors


# ----------------------------------------------------------------------------- unitree_sdk2py interop
def lowcmd_to_idl(rec: np.ndarray):
    """The ``unitree_sdk2py`` ``LowCmd_`` object with the record's fields (CRC as stored)."""
    from unitree_sdk2py.idl.unitree_hg.msg.dds_ import LowCmd_

    return LowCmd_.deserialize(lowcmd_to_wire(rec.copy(), set_crc=False))


def lowcmd_from_idl(msg) -> np.ndarray:
    return lowcmd_from_wire(msg.serialize(use_version_2=False))


def lowstate_to_idl(rec: np.ndarray):
    from unitree_sdk2py.idl.unitree_hg.msg.dds_ import LowState_

    return LowState_.deserialize(lowstate_to_wire(rec.copy(), set_crc=False))


def lowstate_from_idl(msg) -> np.ndarray:
    return lowstate_from_wire(msg.serialize(use_version_2=False))


# ----------------------------------------------------------------------------- odometry (unitree_go SportModeState_)
# Byte offsets in the XCDR1 payload of unitree_go SportModeState_ (516 bytes incl. header), checked against the
# IDL serializer in tests: imu quaternion (4 f32) at 12, position (3 f32) at 80, velocity (3 f32) at 96.
ODOM_WIRE_SIZE = 512
_ODOM_QUAT, _ODOM_POS, _ODOM_VEL = 12, 80, 96


def odom_to_wire(pos: np.ndarray, vel: np.ndarray, quat_wxyz: np.ndarray) -> bytes:
    """A ``SportModeState_`` sample carrying base position, linear velocity (world) and orientation."""
    buf = bytearray(ODOM_WIRE_SIZE)
    buf[_ODOM_QUAT:_ODOM_QUAT + 16] = np.asarray(quat_wxyz, "<f4").tobytes()
    buf[_ODOM_POS:_ODOM_POS + 12] = np.asarray(pos, "<f4").tobytes()
    buf[_ODOM_VEL:_ODOM_VEL + 12] = np.asarray(vel, "<f4").tobytes()
    return CDR_LE_HEADER + bytes(buf)


def odom_from_wire(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), velocity (3,)) of a ``SportModeState_`` sample, world frame."""
    if len(data) < 4 or data[:2] not in _ACCEPTED_HEADERS or len(data) - 4 != ODOM_WIRE_SIZE:
        raise MessageError(f"SportModeState_: {len(data)} bytes with header {data[:4]!r}, expected "
                           f"{ODOM_WIRE_SIZE + 4} little-endian CDR")
    p = data[4:]
    pos = np.frombuffer(p, "<f4", 3, _ODOM_POS).astype(float)
    vel = np.frombuffer(p, "<f4", 3, _ODOM_VEL).astype(float)
    return pos, vel
