"""Fuzz targets shared by tests/test_fuzz_decoders.py and bench/faults.py (no tests here).

Each :class:`Target` is a decoder of untrusted input, a hypothesis strategy of inputs (raw bytes /
text *and* structured near-valid messages, which reach the deep checks), and the error type the
package promises: any input must give a valid result or that error — never another exception,
and never more than :data:`EXAMPLE_TIMEOUT_S` (a hang).
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import tempfile
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
from hypothesis import strategies as st

from chip_vla import layout
from chip_vla.errors import ChipVlaError

EXAMPLE_TIMEOUT_S = 5.0

# ----------------------------------------------------------------------------- building blocks
scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**63 - 1), st.floats(allow_nan=True),
                    st.text(max_size=12))
small_scalars = st.one_of(st.booleans(), st.integers(-5, 40), st.floats(-2, 2, allow_nan=False), st.text(max_size=6))


def json_like(keys: st.SearchStrategy[str], leaves: st.SearchStrategy[Any] = scalars) -> st.SearchStrategy[Any]:
    return st.recursive(leaves, lambda inner: st.one_of(st.lists(inner, max_size=6),
                                                       st.dictionaries(keys, inner, max_size=6)), max_leaves=20)


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Raise TimeoutError if the block runs longer than ``seconds`` (main thread, POSIX)."""
    def on_alarm(*_: Any) -> None:
        raise TimeoutError(f"decoder ran longer than {seconds} s (a hang)")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


@dataclass(frozen=True)
class Target:
    """One decoder under fuzz: ``run(x)`` returns normally (valid) or raises ``allowed``."""

    name: str
    strategy: st.SearchStrategy[Any]
    run: Callable[[Any], None]
    allowed: type[ChipVlaError]

    def check(self, x: Any) -> str:
        """'ok' or 'refused' (the package's own error); anything else propagates."""
        with time_limit(EXAMPLE_TIMEOUT_S):
            try:
                self.run(x)
            except self.allowed as e:
                msg = str(e)
                if not msg or "\n" in msg.strip():
                    raise AssertionError(f"{self.name}: refusal is not one line: {msg!r}") from None
                return "refused"
        return "ok"


# ----------------------------------------------------------------------------- mapping YAML
MAPPING_KEYS = st.sampled_from(["cameras", "fill_unmapped", "instruction", "success", "state", "action",
                                "contact_force", "left", "right", "source", "slice", "index", "indices", "names",
                                "constant", "rotation", "quat_order", "scale", "offset", "convert", "open", "closed",
                                "clip", "reduce", "joints", "head.pos", "right.compliance", "left_wrist.rot6d",
                                "observation.state", "action", "video.cam", "neutral", "error"])
_SCHEMA_INFO = {
    "codebase_version": "v2.1", "fps": 20, "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
    "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
    "features": {"observation.state": {"dtype": "float32", "shape": [12], "names": [f"s{i}" for i in range(12)]},
                 "action": {"dtype": "float32", "shape": [9], "names": None},
                 "next.success": {"dtype": "bool", "shape": [1]},
                 "observation.images.cam": {"dtype": "video", "shape": [32, 32, 3],
                                            "names": ["height", "width", "channels"]}}}
_MODALITY = {"state": {"arm": {"start": 0, "end": 7}, "quat": {"start": 7, "end": 11, "rotation_type": "quaternion"}},
             "action": {"pos": {"start": 0, "end": 3}, "k": {"start": 8, "end": 9}},
             "video": {"cam": {"original_key": "observation.images.cam"}}}


def _mapping_dir() -> Path:
    root = Path(tempfile.mkdtemp(prefix="chip_vla_fuzz_mapping_"))
    (root / "meta").mkdir()
    (root / "meta/info.json").write_text(json.dumps(_SCHEMA_INFO))
    (root / "meta/modality.json").write_text(json.dumps(_MODALITY))
    return root


def _valid_mapping() -> dict[str, Any]:
    return {"cameras": {"left": "video.cam", "right": "observation.images.cam"}, "fill_unmapped": "neutral",
            "action": {"right_wrist.pos": {"source": "action.pos", "scale": 0.001},
                       "right.compliance": {"source": "action", "index": 8, "convert": "stiffness_to_compliance",
                                            "clip": [0, 0.05]}},
            "state": {"head.rot6d": {"source": "state.quat", "quat_order": "xyzw"}},
            "success": {"source": "next.success", "reduce": "any"}}


@st.composite
def mutated_mapping(draw: st.DrawFn) -> dict[str, Any]:
    """The valid mapping with a few entries replaced, deleted or added (structure-aware fuzz)."""
    m = json.loads(json.dumps(_valid_mapping()))
    for _ in range(draw(st.integers(1, 4))):
        path = draw(st.sampled_from([("cameras",), ("cameras", "left"), ("fill_unmapped",), ("success",),
                                     ("success", "reduce"), ("action",), ("action", "right_wrist.pos"),
                                     ("action", "right_wrist.pos", "slice"), ("action", "right.compliance", "index"),
                                     ("action", "right.compliance", "clip"), ("action", "right.compliance", "convert"),
                                     ("state", "head.rot6d", "rotation"), ("state", "head.rot6d", "source"),
                                     ("contact_force",), ("instruction",), ("state", "joints")]))
        node = m
        for k in path[:-1]:
            if not isinstance(node.get(k), dict):
                node[k] = {}
            node = node[k]
        if draw(st.booleans()):
            node[path[-1]] = draw(json_like(MAPPING_KEYS, small_scalars))
        else:
            node.pop(path[-1], None)
    return m


_MAPPING_ROOT: list[Path] = []


def _run_mapping(x: str | dict[str, Any]) -> None:
    import yaml

    from chip_vla.data.mapping import load_mapping_file, resolve_mapping
    from chip_vla.data.schema import read_schema

    if not _MAPPING_ROOT:
        _MAPPING_ROOT.append(_mapping_dir())
    root = _MAPPING_ROOT[0]
    text = x if isinstance(x, str) else yaml.safe_dump(x)
    f = root / "map.yaml"
    f.write_text(text, encoding="utf-8", errors="surrogatepass")
    raw = load_mapping_file(f)
    rm = resolve_mapping(raw, read_schema(root), str(f))
    n = 3
    cols = {"observation.state": np.ones((n, 12)), "action": np.full((n, 9), 2.0), "next.success": np.ones((n, 1))}
    rm.apply(cols, n, f, episode=0)


# ----------------------------------------------------------------------------- task TOML
_SPEC_DIR = Path(__file__).resolve().parent.parent / "chip_vla/tasks/specs"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(e) for e in v if not isinstance(e, dict)) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(e)}" for k, e in v.items()) + "}"
    return '""'


def to_toml(d: dict[str, Any]) -> str:
    """A TOML text of nested tables of scalars / lists (enough for task files)."""
    top = [f"{json.dumps(str(k))} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    tables = [f"[{json.dumps(str(k))}]\n" + "\n".join(f"{json.dumps(str(kk))} = {_toml_value(vv)}"
                                                      for kk, vv in v.items())
              for k, v in d.items() if isinstance(v, dict)]
    return "\n".join(top) + "\n\n" + "\n\n".join(tables) + "\n"


@st.composite
def mutated_task(draw: st.DrawFn) -> str:
    name = draw(st.sampled_from(sorted(p.name for p in _SPEC_DIR.glob("*.toml"))))
    d = tomllib.loads((_SPEC_DIR / name).read_text(encoding="utf-8"))
    d.pop("plugin", None)
    for _ in range(draw(st.integers(1, 4))):
        table = draw(st.sampled_from([None, *[k for k, v in d.items() if isinstance(v, dict)]]))
        node = d if table is None else d[table]
        keys = sorted(node) + ["bogus_key"]
        key = draw(st.sampled_from(keys))
        action = draw(st.sampled_from(["replace", "delete", "nan"]))
        if action == "delete":
            node.pop(key, None)
        elif action == "nan":
            node[key] = float("nan")
        else:
            node[key] = draw(st.one_of(small_scalars, st.lists(small_scalars, max_size=4),
                                       st.floats(allow_nan=True, allow_infinity=True)))
    return to_toml(d)


def _run_task(text: str) -> None:
    from chip_vla.tasks import load_task_file

    with tempfile.TemporaryDirectory(prefix="chip_vla_fuzz_task_") as d:
        f = Path(d) / "t.toml"
        f.write_text(text, encoding="utf-8", errors="surrogatepass")
        load_task_file(f)


# ----------------------------------------------------------------------------- SONIC planner messages
PLANNER_KEYS = st.sampled_from(["mode", "movement", "facing", "speed", "height", "vr_position", "vr_orientation",
                                "vr_compliance", "upper_body_position", "left_hand_joints", "extra"])


def _planner_dict() -> st.SearchStrategy[dict[str, Any]]:
    vec = st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=13)
    return st.dictionaries(PLANNER_KEYS, st.one_of(vec, small_scalars, st.integers(-3, 9)), max_size=8)


@st.composite
def sonic_packed(draw: st.DrawFn) -> bytes:
    """SONIC's packed layout (JSON header of field specs, NUL padded, then binary data) with random specs/data."""
    from chip_vla.teleop.sonic_message import HEADER_SIZE

    fields = draw(st.lists(st.fixed_dictionaries({"name": PLANNER_KEYS, "dtype": st.sampled_from(
        ["f32", "f64", "i32", "u8", "bool", "x"]), "shape": st.lists(st.integers(-1, 12), max_size=2)}), max_size=5))
    header = json.dumps({"v": draw(st.sampled_from([1, 2, "x"])), "endian": draw(st.sampled_from(["le", "be", "?"])),
                         "count": draw(st.integers(-1, 3)), "fields": fields}).encode()
    if len(header) >= HEADER_SIZE:
        header = header[:HEADER_SIZE - 1]
    sizes = {"f32": 4, "f64": 8, "i32": 4, "u8": 1, "bool": 1}
    exact = sum(sizes.get(f["dtype"], 0) * math.prod(max(s, 0) for s in f["shape"]) for f in fields)
    n = exact if draw(st.booleans()) and exact < 4000 else draw(st.integers(0, 400))
    return b"planner" + header.ljust(HEADER_SIZE, b"\x00") + draw(st.binary(min_size=n, max_size=n))


def _run_sonic(data: bytes) -> None:
    from chip_vla.teleop.sonic_message import decode

    decode(data)


# ----------------------------------------------------------------------------- msgpack codec
@st.composite
def fake_ndarray(draw: st.DrawFn) -> dict[str, Any]:
    return {"__ndarray__": draw(st.sampled_from([True, 1, "yes"])),
            "dtype": draw(st.sampled_from(["<f4", "<f8", "|u1", "<i8", "|b1", "O", "<U3", "V8", "x", 7])),
            "shape": draw(st.one_of(st.lists(st.integers(-3, 2**40), max_size=4), small_scalars)),
            "data": draw(st.one_of(st.binary(max_size=64), small_scalars))}


def _run_msgpack(data: bytes) -> None:
    from chip_vla.runtime.serving.msgpack_codec import pack, unpack

    obj = unpack(data)
    pack(obj)  # whatever was accepted must also be sendable


# ----------------------------------------------------------------------------- GR00T replies
_ACTION_KEYS = ["action.joints", "action.head_pos", "action.right_compliance", "action.left_hand", "junk"]


def _npy(a: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


@st.composite
def gr00t_reply(draw: st.DrawFn) -> bytes:
    from chip_vla.runtime.serving.gr00t_client import ACTION_KEYS

    keys = [k for k, _ in ACTION_KEYS]
    d: dict[str, Any] = {}
    for k in keys if draw(st.booleans()) else draw(st.lists(st.sampled_from(keys + _ACTION_KEYS), max_size=4)):
        kind = draw(st.sampled_from(["ok", "shape", "nan", "garbage_npy", "scalar", "huge"]))
        width = next((s.stop - s.start for kk, s in ACTION_KEYS if kk == k), 3)
        if kind == "ok":
            a = draw(st.floats(-10, 10)) * np.ones((16, width), np.float32)
        elif kind == "shape":
            a = np.zeros(draw(st.lists(st.integers(0, 20), max_size=3)), np.float32)
        elif kind == "nan":
            a = np.full((16, width), np.nan, np.float32)
        else:
            a = None
        if kind == "garbage_npy":
            d[k] = {"__ndarray_class__": True, "as_npy": draw(st.binary(max_size=200))}
        elif kind == "huge":  # a header declaring far more data than was sent (a memory bomb)
            big = draw(st.integers(10**6, 10**15))
            d[k] = {"__ndarray_class__": True,
                    "as_npy": _npy(np.zeros(3, np.float32)).replace(b"(3,)", f"({big},)".encode())}
        elif kind == "scalar":
            d[k] = draw(small_scalars)
        else:
            d[k] = {"__ndarray_class__": True, "as_npy": _npy(a)}
    if draw(st.booleans()):
        d = {"error": draw(st.text(max_size=10))} if draw(st.booleans()) else d
    return msgpack.packb(d)


def _run_gr00t(data: bytes) -> None:
    from chip_vla.runtime.serving.gr00t_client import from_bytes, gr00t_to_chip_actions

    reply = from_bytes(data)
    out = gr00t_to_chip_actions(reply)
    if out.shape != (16, layout.ACTION_DIM) or not np.all(np.isfinite(out)):
        raise AssertionError(f"gr00t_to_chip_actions accepted a reply and returned {out.shape} / non-finite")


# ----------------------------------------------------------------------------- DDS LowState
@st.composite
def lowstate_wire(draw: st.DrawFn) -> bytes:
    from chip_vla.runtime.robot.dds_messages import CDR_LE_HEADER, LOWSTATE_WIRE_SIZE

    kind = draw(st.sampled_from(["random", "sized", "valid_mutated"]))
    if kind == "random":
        return draw(st.binary(max_size=1200))
    if kind == "sized":
        return CDR_LE_HEADER + draw(st.binary(min_size=LOWSTATE_WIRE_SIZE, max_size=LOWSTATE_WIRE_SIZE))
    from chip_vla.runtime.robot.dds_messages import lowstate_to_wire, new_lowstate

    wire = bytearray(lowstate_to_wire(new_lowstate()))
    for _ in range(draw(st.integers(1, 8))):
        i = draw(st.integers(4, len(wire) - 1))
        wire[i] = draw(st.integers(0, 255))
    return bytes(wire)


def _run_lowstate(data: bytes) -> None:
    from chip_vla.runtime.robot.dds_messages import lowstate_errors, lowstate_from_wire

    rec = lowstate_from_wire(data)
    errs = lowstate_errors(rec)
    if not isinstance(errs, list) or not all(isinstance(e, str) for e in errs):
        raise AssertionError(f"lowstate_errors returned {errs!r}")


def targets() -> dict[str, Target]:
    from chip_vla.data.errors import DataError
    from chip_vla.runtime.errors import ChipRuntimeError
    from chip_vla.runtime.robot.dds_messages import MessageError as DdsMessageError
    from chip_vla.runtime.serving.gr00t_client import Gr00tError
    from chip_vla.runtime.serving.msgpack_codec import CodecError
    from chip_vla.tasks.errors import TaskError
    from chip_vla.teleop.errors import TeleopError

    assert issubclass(DdsMessageError, ChipRuntimeError)
    text = st.text(max_size=300)
    return {
        "mapping_yaml": Target("mapping_yaml", st.one_of(text, json_like(MAPPING_KEYS), mutated_mapping()),
                               _run_mapping, DataError),
        "task_toml": Target("task_toml", st.one_of(text, mutated_task()), _run_task, TaskError),
        "sonic_message": Target("sonic_message", st.one_of(
            st.binary(max_size=300), sonic_packed(), _planner_dict().map(lambda d: b"planner" + json.dumps(d).encode()),
            _planner_dict().map(lambda d: msgpack.packb(d))), _run_sonic, TeleopError),
        "msgpack_codec": Target("msgpack_codec", st.one_of(
            st.binary(max_size=300), json_like(st.text(max_size=5)).map(lambda o: msgpack.packb(o, use_bin_type=True)),
            st.lists(fake_ndarray(), max_size=3).map(lambda o: msgpack.packb(o, use_bin_type=True))),
                                _run_msgpack, CodecError),
        "gr00t_reply": Target("gr00t_reply", st.one_of(st.binary(max_size=300), gr00t_reply()), _run_gr00t, Gr00tError),
        "dds_lowstate": Target("dds_lowstate", lowstate_wire(), _run_lowstate, DdsMessageError),
    }
