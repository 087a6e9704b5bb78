"""SONIC's planner message (ZMQ topic ``planner``): wire layouts, and validation into a typed message.

Layout (GR00T-WholeBodyControl ``gear_sonic_deploy``, ``input_command.hpp`` / ``zmq_manager``; its
Python senders build the same bytes): the topic name, then a **1280-byte JSON header** padded with
NUL bytes, ``{"v": 1, "endian": "le", "count": 1, "fields": [{"name", "dtype", "shape"}, ...]}``,
then the fields' raw values back to back in header order (dtypes ``f32 f64 i32 i64 u8 bool``).

Fields (SI units; directions and positions in metres):

==================  =====  ==============================================================================
``mode``            1 int  locomotion mode: 0 idle, 1 slow walk, 2 walk, 3 run, 4 squat (SONIC's indices;
                           its other modes — kneeling, crawling, boxing, style walks — are refused)
``movement``        3      desired movement direction, **world** frame (z up); ~0 = stand still
``facing``          3      desired facing direction, world frame; heading = atan2(y, x)
``speed``           1      [m/s]; <= 0: the mode's default speed
``height``          1      pelvis height [m]; < 0: the mode's default
``vr_position``     9      left wrist, right wrist, head positions in the **root (pelvis) frame** [m]
``vr_orientation``  12     the same three orientations as unit quaternions (w, x, y, z)
``vr_compliance``   3      left arm, right arm, head compliance in SONIC's units 1/k x 10, [0, 0.5]
==================  =====  ==============================================================================

``mode``, ``movement`` and ``facing`` are required (as in SONIC); ``vr_orientation`` and
``vr_compliance`` need ``vr_position``. SONIC's own deploy ignores ``vr_compliance`` (compliance is
keyboard-only there); chip_vla honours it. For senders that do not build packed bytes, the same
fields are accepted as a JSON object or a msgpack map (lists or chip_vla's msgpack arrays), with or
without the topic prefix. Anything malformed — sizes, NaN/inf, non-unit quaternions, values out of
range, unknown modes — raises :class:`~chip_vla.teleop.errors.MessageError` naming the field.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from chip_vla.teleop.errors import MessageError

TOPIC = "planner"
HEADER_SIZE = 1280  # bytes of the NUL-padded JSON header
MODES: dict[int, str] = {0: "idle", 1: "slow_walk", 2: "walk", 3: "run", 4: "squat"}
VR_COMPLIANCE_MAX = 0.5  # SONIC's units: 1/k x 10, i.e. 1/k <= 0.05 m/N
QUAT_NORM_TOL = 0.02  # |norm - 1| accepted for a "unit" quaternion (renormalised)
MAX_POSITION_M = 2.0  # |vr_position| bound in the root frame [m]

_DTYPES: dict[str, str] = {"f32": "<f4", "f64": "<f8", "i32": "<i4", "i64": "<i8", "u8": "u1", "bool": "?"}
_SIZES: dict[str, int] = {"mode": 1, "movement": 3, "facing": 3, "speed": 1, "height": 1, "vr_position": 9,
                          "vr_orientation": 12, "vr_compliance": 3}
_REQUIRED = ("mode", "movement", "facing")
_POINTS = ("left wrist", "right wrist", "head")


@dataclass(frozen=True)
class PlannerMessage:
    """One validated planner message (see module doc for units and frames)."""

    mode: int
    movement: np.ndarray  # (3,) world frame
    facing: np.ndarray  # (3,) world frame
    speed: float = -1.0  # [m/s]; <= 0: mode default
    height: float = -1.0  # [m]; < 0: mode default
    vr_position: np.ndarray | None = None  # (9,) [left wrist, right wrist, head] xyz, root frame [m]
    vr_orientation: np.ndarray | None = None  # (12,) [left, right, head] unit quaternions wxyz
    vr_compliance: np.ndarray | None = None  # (3,) [left, right, head] in 1/k x 10

    @property
    def mode_name(self) -> str:
        return MODES[self.mode]


# ----------------------------------------------------------------------------- decode
def _strip_topic(data: bytes, topic: str) -> bytes:
    t = topic.encode()
    return data[len(t):] if t and data.startswith(t) else data


def _unpack_packed(body: bytes) -> dict[str, np.ndarray]:
    head = body[:HEADER_SIZE].rstrip(b"\x00")
    try:
        header = json.loads(head.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise MessageError("", f"has an unreadable {HEADER_SIZE}-byte header ({e})",
                           "a NUL-padded JSON header {v, endian, count, fields}") from None
    fields = header.get("fields") if isinstance(header, dict) else None
    if not isinstance(fields, list):
        raise MessageError("fields", "is missing from the header", "a list of {name, dtype, shape}")
    endian = header.get("endian", "le")
    if endian not in ("le", "be"):
        raise MessageError("endian", f"is {endian!r}", "'le' or 'be'")
    out: dict[str, np.ndarray] = {}
    at = HEADER_SIZE
    for f in fields:
        try:
            name, dtype, shape = str(f["name"]), str(f["dtype"]), [int(s) for s in f["shape"]]
        except (KeyError, TypeError, ValueError):
            raise MessageError("fields", f"entry {f!r} is malformed", "{name, dtype, shape}") from None
        if dtype not in _DTYPES:
            raise MessageError(name, f"has dtype {dtype!r}", f"one of {', '.join(_DTYPES)}")
        if any(d < 0 for d in shape) or len(shape) > 4:
            raise MessageError(name, f"has shape {shape}", "at most 4 non-negative dimensions")
        dt = np.dtype(_DTYPES[dtype])
        if endian == "be":
            dt = dt.newbyteorder(">")
        n = int(np.prod(shape)) if shape else 1
        nbytes = n * dt.itemsize
        if at + nbytes > len(body):
            raise MessageError(name, f"needs {nbytes} payload bytes but only {len(body) - at} remain",
                               "a payload as long as the header's fields")
        out[name] = np.frombuffer(body, dtype=dt, count=n, offset=at).astype(np.float64).reshape(shape or [1])
        at += nbytes
    if at != len(body):
        raise MessageError("", f"has {len(body) - at} payload bytes beyond the header's fields",
                           "a payload exactly as long as the declared fields")
    return out


def decode(data: bytes, topic: str = TOPIC) -> PlannerMessage:
    """A validated :class:`PlannerMessage` from SONIC packed bytes, a JSON object or a msgpack map."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MessageError("", f"is a {type(data).__name__}", "bytes")
    body = _strip_topic(bytes(data), topic)
    if not body:
        raise MessageError("", "is empty", "a planner message")
    if body[:1] == b"{" and len(body) >= HEADER_SIZE and b"\x00" in body[:HEADER_SIZE]:
        raw: dict[str, Any] = _unpack_packed(body)
    elif body[:1] == b"{":
        try:
            raw = json.loads(body.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise MessageError("", f"is not valid JSON ({e})", "a JSON object of planner fields") from None
    else:
        from chip_vla.runtime.serving.msgpack_codec import CodecError, unpack

        try:
            raw = unpack(body)
        except CodecError as e:
            raise MessageError("", f"is neither SONIC packed, JSON nor msgpack ({e})",
                               "a planner message (see chip_vla.teleop.sonic_message)") from None
    if not isinstance(raw, dict):
        raise MessageError("", f"decodes to a {type(raw).__name__}", "a map of planner fields")
    return validate(raw)


# ----------------------------------------------------------------------------- validate
def _vector(raw: dict[str, Any], name: str) -> np.ndarray | None:
    if name not in raw or raw[name] is None:
        return None
    try:
        v = np.asarray(raw[name], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise MessageError(name, f"is not numeric ({type(raw[name]).__name__})", f"{_SIZES[name]} numbers") from None
    if v.size != _SIZES[name]:
        raise MessageError(name, f"has {v.size} values", f"{_SIZES[name]} values")
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        raise MessageError(name, f"has NaN/inf at index {bad.tolist()}", "finite values")
    return v


def validate(raw: dict[str, Any]) -> PlannerMessage:
    """Check a decoded field map (see module doc); unit quaternions are renormalised."""
    for name in _REQUIRED:
        if name not in raw:
            raise MessageError(name, "is missing", f"the required fields {', '.join(_REQUIRED)}")
    vals = {name: _vector(raw, name) for name in _SIZES}
    mode_f = float(vals["mode"][0])
    if mode_f != int(mode_f) or int(mode_f) not in MODES:
        raise MessageError("mode", f"is {mode_f:g}",
                           "a supported mode: " + ", ".join(f"{k} {v}" for k, v in MODES.items()))
    if vals["vr_position"] is None and (vals["vr_orientation"] is not None or vals["vr_compliance"] is not None):
        raise MessageError("vr_position", "is missing but vr_orientation / vr_compliance are present",
                           "vr_position (9) with them")
    pos = vals["vr_position"]
    if pos is not None:
        far = np.flatnonzero(np.linalg.norm(pos.reshape(3, 3), axis=1) > MAX_POSITION_M)
        if far.size:
            raise MessageError("vr_position", f"puts the {_POINTS[far[0]]} {np.linalg.norm(pos.reshape(3, 3)[far[0]]):.2f} m"
                               " from the pelvis", f"root-frame positions within {MAX_POSITION_M} m [m]")
    quat = vals["vr_orientation"]
    if quat is not None:
        q = quat.reshape(3, 4)
        norms = np.linalg.norm(q, axis=1)
        for i, nrm in enumerate(norms):
            if abs(nrm - 1.0) > QUAT_NORM_TOL:
                raise MessageError("vr_orientation", f"quaternion {i} ({_POINTS[i]}) has norm {nrm:.3f}",
                                   f"unit quaternions (w, x, y, z), |norm - 1| <= {QUAT_NORM_TOL}")
        quat = (q / norms[:, None]).reshape(12)
    comp = vals["vr_compliance"]
    if comp is not None and (np.any(comp < 0) or np.any(comp > VR_COMPLIANCE_MAX)):
        raise MessageError("vr_compliance", f"is {np.round(comp, 4).tolist()}",
                           f"values in [0, {VR_COMPLIANCE_MAX}] (SONIC's 1/k x 10; 1/k <= 0.05 m/N)")
    speed = float(vals["speed"][0]) if vals["speed"] is not None else -1.0
    height = float(vals["height"][0]) if vals["height"] is not None else -1.0
    if height > 1.5:
        raise MessageError("height", f"is {height:.2f} m", "a pelvis height below 1.5 m, or < 0 for the default")
    return PlannerMessage(mode=int(mode_f), movement=vals["movement"], facing=vals["facing"], speed=speed,
                          height=height, vr_position=pos, vr_orientation=quat, vr_compliance=comp)


# ----------------------------------------------------------------------------- encode
def _fields(msg: PlannerMessage) -> list[tuple[str, str, np.ndarray]]:
    out = [("mode", "i32", np.array([msg.mode], np.int32)),
           ("movement", "f32", np.asarray(msg.movement, np.float32)),
           ("facing", "f32", np.asarray(msg.facing, np.float32)),
           ("speed", "f32", np.array([msg.speed], np.float32)),
           ("height", "f32", np.array([msg.height], np.float32))]
    for name in ("vr_position", "vr_orientation", "vr_compliance"):
        v = getattr(msg, name)
        if v is not None:
            out.append((name, "f32", np.asarray(v, np.float32).reshape(-1)))
    return out


def encode_packed(msg: PlannerMessage, topic: str = TOPIC) -> bytes:
    """SONIC's packed bytes (topic + 1280-byte header + little-endian payload), as its senders build them."""
    fields = _fields(msg)
    header = {"v": 1, "endian": "le", "count": 1,
              "fields": [{"name": n, "dtype": d, "shape": [int(a.size)]} for n, d, a in fields]}
    head = json.dumps(header, separators=(",", ":")).encode("utf-8")
    if len(head) > HEADER_SIZE:
        raise MessageError("", f"header is {len(head)} bytes", f"at most {HEADER_SIZE}")
    payload = b"".join(a.astype(a.dtype.newbyteorder("<")).tobytes() for _, _, a in fields)
    return topic.encode() + head.ljust(HEADER_SIZE, b"\x00") + payload


def encode_json(msg: PlannerMessage, topic: str = TOPIC) -> bytes:
    """The same fields as a JSON object (after the topic prefix)."""
    d = {n: (a.tolist() if a.size > 1 or n in ("movement", "facing") else a.item()) for n, _, a in _fields(msg)}
    return topic.encode() + json.dumps(d).encode("utf-8")


def heading(v: np.ndarray) -> float | None:
    """atan2(y, x) of a world-frame direction; None when its horizontal part is ~0."""
    if math.hypot(float(v[0]), float(v[1])) < 1e-5:
        return None
    return math.atan2(float(v[1]), float(v[0]))
