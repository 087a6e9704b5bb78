"""A corpus of generated bad inputs: each yields one named error (file + field + expectation) and no output."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml
from test_data_helpers import modality_mapping, tree_hash

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.data import errors as E
from chip_vla.data.export import export_v21
from chip_vla.data.ingest import ingest
from chip_vla.data.video import encode_mp4

EP1 = "data/chunk-000/episode_000001.parquet"
VID1 = f"videos/chunk-000/{C.OBS_IMAGE_LEFT}/episode_000001.mp4"


@pytest.fixture(scope="module")
def valid_v21(synthetic_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return export_v21(synthetic_root, tmp_path_factory.mktemp("valid") / "v21").out


# ----------------------------------------------------------------------------- mutations
def _edit_parquet(root: Path, rel: str, fn: Callable[[dict], None]) -> None:
    path = root / rel
    cols = {k: v for k, v in pq.read_table(path).to_pydict().items()}
    fn(cols)
    arrays = {}
    for k, v in cols.items():
        if k in (C.OBS_STATE, C.ACTION, C.CONTACT_FORCE, C.ASSISTS):
            a = np.asarray(v, dtype=np.float32)
            arrays[k] = pa.FixedSizeListArray.from_arrays(pa.array(a.ravel()), a.shape[1]) if len(a) else \
                pa.array([], type=pa.list_(pa.float32(), 1))
        else:
            arrays[k] = pa.array(v)
    pq.write_table(pa.table(arrays), path)


def _set_action(row: int, col: int, value: float) -> Callable[[dict], None]:
    def fn(cols: dict) -> None:
        cols[C.ACTION][row][col] = value
    return fn


def _json(root: Path, rel: str, fn: Callable[[dict], None]) -> None:
    d = json.loads((root / rel).read_text())
    fn(d)
    (root / rel).write_text(json.dumps(d))


def _jsonl(root: Path, rel: str, fn: Callable[[list], list]) -> None:
    rows = [json.loads(x) for x in (root / rel).read_text().splitlines()]
    (root / rel).write_text("".join(json.dumps(r) + "\n" for r in fn(rows)))


def _reencode_at(root: Path, rel: str, fps: int) -> None:
    import av

    with av.open(str(root / rel)) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    encode_mp4(frames, root / rel, fps)


def _empty_episode(root: Path) -> None:
    _edit_parquet(root, EP1, lambda cols: [v.clear() for v in cols.values()])
    _jsonl(root, "meta/episodes.jsonl", lambda rows: [{**r, "length": 0} if r["episode_index"] == 1 else r for r in rows])


def _non_monotonic(cols: dict) -> None:
    cols["timestamp"][4], cols["timestamp"][5] = cols["timestamp"][5], cols["timestamp"][4]


def _drop_column(name: str) -> Callable[[dict], None]:
    return lambda cols: cols.pop(name)


def _state_width(cols: dict) -> None:
    cols[C.OBS_STATE] = [r[:57] for r in cols[C.OBS_STATE]]


@dataclass(frozen=True)
class Case:
    name: str
    mutate: Callable[[Path], None] | None  # changes the copied source
    mapping: Callable[[dict], None] | None  # changes the mapping
    error: type[E.DataError]
    file: str  # substring of the error's file
    field: str  # substring of the error's field


def _map_source(group: str, target: str, spec: dict) -> Callable[[dict], None]:
    def fn(m: dict) -> None:
        m[group][target] = spec
    return fn


CASES = [
    Case("missing_info_json", lambda r: (r / "meta/info.json").unlink(), None, E.MissingFileError, "meta/info.json", ""),
    Case("missing_feature_column", lambda r: _edit_parquet(r, EP1, _drop_column(C.ACTION)), None,
         E.MissingFeatureError, EP1, C.ACTION),
    Case("wrong_shape_state", lambda r: _edit_parquet(r, EP1, _state_width), None, E.ShapeError, EP1, C.OBS_STATE),
    Case("nan_in_action", lambda r: _edit_parquet(r, EP1, _set_action(3, 5, float("nan"))), None,
         E.NonFiniteError, EP1, C.ACTION),
    Case("inf_in_action", lambda r: _edit_parquet(r, EP1, _set_action(0, 31, float("inf"))), None,
         E.NonFiniteError, EP1, C.ACTION),
    Case("non_monotonic_timestamps", lambda r: _edit_parquet(r, EP1, _non_monotonic), None,
         E.TimestampError, EP1, "timestamp"),
    Case("fps_mismatch_video_vs_table", lambda r: _reencode_at(r, VID1, 10), None, E.FpsMismatchError, VID1,
         C.OBS_IMAGE_LEFT),
    Case("truncated_video", lambda r: (r / VID1).write_bytes((r / VID1).read_bytes()[:600]), None,
         E.VideoError, VID1, C.OBS_IMAGE_LEFT),
    Case("missing_video", lambda r: (r / VID1).unlink(), None, E.MissingFileError, VID1, C.OBS_IMAGE_LEFT),
    Case("compliance_out_of_range", lambda r: _edit_parquet(r, EP1, _set_action(2, 28, 0.3)), None,
         E.RangeError, EP1, C.ACTION),
    Case("unknown_rotation_type_in_modality",
         lambda r: _json(r, "meta/modality.json", lambda d: d["action"]["head_rot6d"].update(rotation_type="euler_xyz")),
         None, E.RotationTypeError, "meta/modality.json", "action.head_rot6d.rotation_type"),
    Case("empty_episode", _empty_episode, None, E.EmptyEpisodeError, "meta/episodes.jsonl", "episode 1"),
    Case("mapping_names_missing_feature", None, _map_source("action", "left.hand", {"source": "observation.gripper"}),
         E.MappingError, "map.yaml", "action.left.hand.source"),
    Case("duplicate_episode_index", lambda r: _jsonl(r, "meta/episodes.jsonl", lambda rows: rows + [rows[2]]), None,
         E.DuplicateEpisodeError, "meta/episodes.jsonl", "episode_index"),
    Case("unknown_rotation_type_in_mapping", None,
         _map_source("action", "head.rot6d", {"source": C.ACTION, "slice": [3, 9], "rotation": "rodrigues"}),
         E.RotationTypeError, "map.yaml", "action.head.rot6d.rotation"),
    Case("mapping_slice_out_of_range", None, _map_source("state", "joints", {"source": C.OBS_STATE, "slice": [40, 69]}),
         E.MappingError, "map.yaml", "state.joints"),
    Case("mapping_unknown_target", None, _map_source("action", "left.gripper", {"constant": 0}),
         E.MappingError, "map.yaml", "action.left.gripper"),
    Case("stiffness_not_positive",
         lambda r: _edit_parquet(r, EP1, _set_action(1, 34, 0.0)),  # base.height, 0.75 elsewhere
         _map_source("action", "left.compliance", {"source": C.ACTION, "index": 34, "convert": "stiffness_to_compliance",
                                                   "clip": [0.0, 0.05]}),
         E.RangeError, EP1, C.ACTION),
    Case("task_index_not_in_tasks", lambda r: _edit_parquet(r, EP1, lambda c: c["task_index"].__setitem__(0, 7)),
         None, E.FormatError, EP1, "task_index"),
    Case("missing_camera_feature", lambda r: _json(r, "meta/info.json", lambda d: d["features"].pop(C.OBS_IMAGE_RIGHT)),
         None, E.MissingFeatureError, "meta/modality.json", "video.right"),
]


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input_yields_one_named_error_and_no_output(case: Case, valid_v21: Path, tmp_path: Path) -> None:
    src = tmp_path / "src"
    shutil.copytree(valid_v21, src)
    mapping = modality_mapping()
    if case.mutate is not None:
        case.mutate(src)
    if case.mapping is not None:
        case.mapping(mapping)
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(mapping))
    before = tree_hash(src)
    out = tmp_path / "out"
    with pytest.raises(E.DataError) as info:
        ingest(src, out, tmp_path / "map.yaml")
    err = info.value
    assert type(err) is case.error, f"{type(err).__name__}: {err}"
    assert case.file in err.file, err
    assert case.field in err.field, err
    msg = str(err)
    assert err.file in msg and "expected" in msg and (not err.field or err.field in msg)
    assert err.expected and err.problem
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []  # no temp leftovers
    assert tree_hash(src) == before  # nothing written into the source


def test_the_corpus_is_at_least_twelve_distinct_cases() -> None:
    assert len({c.name for c in CASES}) >= 12
    assert len({c.error for c in CASES}) >= 10


def test_a_bad_v30_source_is_rejected_without_output(synthetic_root: Path, tmp_path: Path) -> None:
    src = tmp_path / "v3"
    shutil.copytree(synthetic_root, src)
    (src / "meta/tasks.parquet").unlink()
    with pytest.raises(E.MissingFileError) as info:
        ingest(src, tmp_path / "out")
    assert "meta/tasks.parquet" in info.value.file
    assert not (tmp_path / "out").exists()


def test_training_view_rejects_out_of_range_compliance(synthetic_root: Path, tmp_path: Path) -> None:
    from chip_vla.data.training import ChunkDataset

    src = tmp_path / "v3"
    shutil.copytree(synthetic_root, src)
    rel = "data/chunk-000/file-001.parquet"
    t = pq.read_table(src / rel)
    a = np.asarray(t.column(C.ACTION).combine_chunks().flatten()).reshape(t.num_rows, layout.ACTION_DIM).copy()
    a[0, 27] = -0.01
    t = t.set_column(t.schema.get_field_index(C.ACTION), C.ACTION,
                     pa.FixedSizeListArray.from_arrays(pa.array(a.ravel()), layout.ACTION_DIM))
    pq.write_table(t, src / rel)
    with pytest.raises(E.RangeError, match="left.compliance"):
        ChunkDataset(src, cache_dir=tmp_path / "cache", image_size=16)


def test_failure_after_episodes_were_written_leaves_no_output(valid_v21: Path, tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import chip_vla.data.ingest as ingest_mod

    src = tmp_path / "src"
    shutil.copytree(valid_v21, src)
    _edit_parquet(src, "data/chunk-000/episode_000004.parquet", _set_action(2, 0, float("nan")))
    committed = []
    real = ingest_mod.DatasetRecorder.end_episode

    def spy(self, result):  # noqa: ANN001, ANN202
        committed.append(real(self, result))
        return committed[-1]

    monkeypatch.setattr(ingest_mod.DatasetRecorder, "end_episode", spy)
    with pytest.raises(E.NonFiniteError, match="episode_000004.parquet: field 'action': episode 4 frame 2 col 0"):
        ingest(src, tmp_path / "out")
    assert len(committed) == 4  # four episodes were fully written into the temporary folder ...
    assert not (tmp_path / "out").exists()  # ... and none of it is left
    assert [p.name for p in tmp_path.iterdir()] == ["src"]
