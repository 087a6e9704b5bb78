"""Bad teleop input: malformed stream messages, keys outside the map, recording over another dataset."""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path

import numpy as np
import pytest

from chip_vla.teleop.errors import MessageError, RecordTargetError, UnknownKeyError
from chip_vla.teleop.keymap import default_keymap
from chip_vla.teleop.sonic_message import HEADER_SIZE, PlannerMessage, decode, encode_json, encode_packed

_POS = np.array([0.3, 0.2, 0.0, 0.3, -0.2, 0.0, 0.0, 0.0, 0.4])
_QUAT = np.tile([1.0, 0.0, 0.0, 0.0], 3)


def _json(**fields) -> bytes:
    d = {"mode": 0, "movement": [0, 0, 0], "facing": [1, 0, 0]}
    d.update(fields)
    return b"planner" + json.dumps(d).encode()


def _packed_short_payload() -> bytes:
    good = encode_packed(PlannerMessage(mode=0, movement=np.zeros(3), facing=np.array([1.0, 0, 0])))
    return good[:-4]  # the header declares 4 bytes more than arrive


@pytest.mark.parametrize("data, field, words", [
    (_json(vr_position=[0.1] * 8), "vr_position", "8 values"),
    (_json(vr_position=[0.1, float("nan")] + [0.1] * 7), "vr_position", "NaN"),
    (_json(vr_position=list(_POS), vr_orientation=[1, 0, 0, 0, 0.5, 0, 0, 0, 1, 0, 0, 0]), "vr_orientation",
     "norm 0.500"),
    (_json(vr_position=list(_POS), vr_orientation=[0.0] * 12), "vr_orientation", "norm 0.000"),
    (_json(vr_position=list(_POS), vr_compliance=[0.1, 0.9, 0.0]), "vr_compliance", "[0, 0.5]"),
    (_json(vr_position=[5.0] + [0.0] * 8), "vr_position", "from the pelvis"),
    (_json(vr_orientation=list(_QUAT)), "vr_position", "is missing"),
    (_json(mode=7), "mode", "supported mode"),
    (b"planner" + json.dumps({"movement": [0, 0, 0], "facing": [1, 0, 0]}).encode(), "mode", "is missing"),
    (_json(movement="fast"), "movement", "not numeric"),
    (_json(height=3.0), "height", "below 1.5 m"),
    (_packed_short_payload(), "height", "payload bytes"),
    (encode_packed(PlannerMessage(0, np.zeros(3), np.array([1.0, 0, 0]))) + b"xx", "", "beyond the header"),
    (b"planner" + b"{}".ljust(HEADER_SIZE, b"\x00"), "fields", "missing"),
    (b"planner\xc1\xff\x00", "", "neither SONIC packed, JSON nor msgpack"),
    (b"planner", "", "is empty"),
])
def test_malformed_messages_name_the_field(data, field, words):
    with pytest.raises(MessageError) as e:
        decode(data)
    assert e.value.field == field
    assert words in str(e.value) and "expected" in str(e.value) and "dropped" in str(e.value)


def test_big_endian_packed_message_decodes():
    fields = [{"name": "mode", "dtype": "i32", "shape": [1]}, {"name": "movement", "dtype": "f32", "shape": [3]},
              {"name": "facing", "dtype": "f64", "shape": [3]}]
    head = json.dumps({"v": 1, "endian": "be", "count": 1, "fields": fields}).encode().ljust(HEADER_SIZE, b"\x00")
    body = struct.pack(">i", 2) + struct.pack(">3f", 1, 0, 0) + struct.pack(">3d", 0, 1, 0)
    m = decode(b"planner" + head + body)
    assert m.mode == 2 and m.facing.tolist() == [0.0, 1.0, 0.0]


def test_json_round_trip_renormalises_quaternions_within_tolerance():
    q = _QUAT.copy()
    q[0] = 1.01  # 1 % off unit norm: accepted and renormalised
    m = decode(encode_json(PlannerMessage(0, np.zeros(3), np.array([1.0, 0, 0]), vr_position=_POS, vr_orientation=q)))
    np.testing.assert_allclose(np.linalg.norm(m.vr_orientation.reshape(3, 4), axis=1), 1.0)


def test_unknown_key_lists_the_keys():
    km = default_keymap()
    with pytest.raises(UnknownKeyError) as e:
        km.lookup("Q")
    msg = str(e.value)
    assert "unknown key 'Q'" in msg and "enter" in msg and "press ? for the key map" in msg


def _tree_hash(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        h.update(str(p.relative_to(root)).encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


def test_recording_into_another_dataset_is_refused_and_nothing_is_touched(synthetic_root, tmp_path, capsys):
    from chip_vla.app.cli import main
    from chip_vla.teleop.recording import check_record_target, open_recorder

    before = _tree_hash(synthetic_root)
    # a chip_vla dataset of another task, even with --append
    for append in (False, True):
        with pytest.raises(RecordTargetError, match="holds a dataset of task 'synthetic'.*nothing was written"):
            open_recorder(synthetic_root, "box_lift", "pick up the box", (32, 32), append=append)
    # the CLI says so and exits 2 before building anything
    rc = main(["teleop", "--task", "box_lift", "--record", str(synthetic_root), "--no-keyboard",
               "--stream", f"ipc://{tmp_path}/x.sock", "--image-size", "32"])
    assert rc == 2 and "holds a dataset of task 'synthetic'" in capsys.readouterr().err
    # same task, other image size / no --append
    with pytest.raises(RecordTargetError, match="32x32 px images"):
        check_record_target(synthetic_root, "synthetic", (64, 64), append=True)
    with pytest.raises(RecordTargetError, match="pass --append"):
        check_record_target(synthetic_root, "synthetic", (32, 32), append=False)
    assert check_record_target(synthetic_root, "synthetic", (32, 32), append=True) is True
    assert _tree_hash(synthetic_root) == before

    # a folder with other files, and a LeRobot dataset not written by chip_vla
    other = tmp_path / "notes"
    other.mkdir()
    (other / "todo.txt").write_text("keep me")
    lerobot = tmp_path / "lerobot"
    (lerobot / "meta").mkdir(parents=True)
    (lerobot / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v3.0", "fps": 30}))
    for root, words in ((other, "other files (todo.txt)"), (lerobot, "a LeRobot dataset not written by chip_vla")):
        snap = _tree_hash(root)
        with pytest.raises(RecordTargetError, match=words.replace("(", r"\(").replace(")", r"\)")):
            open_recorder(root, "box_lift", "pick up the box", (64, 64), append=True)
        assert _tree_hash(root) == snap
    # a new or empty folder is fine
    assert check_record_target(tmp_path / "new", "box_lift", (64, 64), append=False) is False


def test_docs_key_map_matches_the_code():
    doc = (Path(__file__).resolve().parent.parent / "docs" / "teleop.md").read_text(encoding="utf-8")
    assert default_keymap().markdown() in doc
