"""chip-vla inspect / view / export / ingest: the subcommands over the library functions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from chip_vla import constants as C
from chip_vla import layout
from chip_vla.app.cli import main
from chip_vla.data.meta import load_chip_meta
from chip_vla.data.reader import open_dataset
from chip_vla.data.summary import summarize


def test_inspect_reports_counts_tasks_and_success(synthetic_root: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["inspect", str(synthetic_root), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    meta = load_chip_meta(synthetic_root)
    r = open_dataset(synthetic_root)
    assert d["episodes"] == 6 and d["frames"] == sum(e.length for e in r.episodes) and d["fps"] == C.FPS
    assert d["successes"] == sum(e.success for e in meta.episodes)
    assert abs(d["success_rate"] - d["successes"] / 6) < 1e-12
    assert {c["key"] for c in d["cameras"]} == set(C.OBS_IMAGES)
    assert sum(n for _, n in d["tasks"]) == 6
    comp = next(s for s in d["field_stats"] if s["field"] == "action.left.compliance")
    acts = np.concatenate([r.read_columns(e, [C.ACTION])[C.ACTION] for e in r.episodes])
    assert comp["max"] == pytest.approx(acts[:, layout.ACTION["left.compliance"]].max(), rel=1e-6)
    assert main(["inspect", str(synthetic_root)]) == 0
    text = capsys.readouterr().out
    assert "demo success rate" in text and "observation.images.left" in text


def test_inspect_of_a_missing_dataset_fails_with_a_message(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["inspect", str(tmp_path / "nope")]) == 1
    assert "meta/info.json" in capsys.readouterr().err


def test_view_writes_a_rerun_recording(synthetic_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "ep.rrd"
    assert main(["view", str(synthetic_root), "--episode", "2", "--out", str(out)]) == 0
    import rerun.recording

    rec = rerun.recording.load_recording(out)
    paths = {c.entity_path for c in rec.schema().component_columns()}
    for p in ("/cameras/left", "/cameras/right", "/plots/compliance/left", "/plots/compliance/right",
              "/plots/contact_force/right", "/episode", *(f"/root/target/{q}" for q in layout.POINTS)):
        assert p in paths, p
    assert {c.name for c in rec.schema().index_columns()} >= {"frame", "time"}


def test_view_unknown_episode(synthetic_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["view", str(synthetic_root), "--episode", "99", "--out", str(tmp_path / "x.rrd")]) == 1
    assert "no episode 99" in capsys.readouterr().err


def test_export_and_ingest_commands(synthetic_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["export", str(synthetic_root), "--out", str(tmp_path / "v21")]) == 0
    assert main(["ingest", str(tmp_path / "v21"), "--out", str(tmp_path / "back")]) == 0
    assert summarize(tmp_path / "back", with_stats=False).episodes == 6
    assert main(["export", str(synthetic_root), "--out", str(tmp_path / "v21")]) == 1  # exists
    assert "already exists" in capsys.readouterr().err
