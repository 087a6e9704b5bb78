"""--overwrite replaces only folders chip_vla wrote; a killed overwrite leaves the previous output readable."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from test_data_helpers import tree_hash

from chip_vla import cli
from chip_vla import constants as C
from chip_vla.data.atomic import MARKER, atomic_output_dir, output_dir, recover_interrupted
from chip_vla.data.errors import OutputExistsError
from chip_vla.data.export import export_v21
from chip_vla.data.ingest import ingest
from chip_vla.data.reader import open_dataset

REPO = Path(__file__).resolve().parent.parent


def _unrelated(root: Path) -> Path:
    """A folder of someone's files: nested, binary, a symlink."""
    (root / "photos").mkdir(parents=True)
    (root / "notes.txt").write_text("do not delete")
    (root / "photos/cat.bin").write_bytes(bytes(range(256)) * 10)
    (root / "link").symlink_to("notes.txt")
    return root


def _snapshot(root: Path) -> tuple[str, list[tuple[str, int]]]:
    return tree_hash(root), sorted((p.relative_to(root).as_posix(), p.lstat().st_mode) for p in root.rglob("*"))


@pytest.mark.parametrize("how", ["ingest", "export", "eval", "collect", "finetune"])
def test_unrelated_folder_is_refused_byte_for_byte_intact(how: str, synthetic_root: Path, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = _unrelated(tmp_path / "mine")
    before = _snapshot(out)
    if how == "ingest":
        with pytest.raises(OutputExistsError, match=r"not a chip_vla output .*notes\.txt"):
            ingest(synthetic_root, out, overwrite=True)
        rc = cli.main(["ingest", str(synthetic_root), "--out", str(out), "--overwrite"])
    elif how == "export":
        with pytest.raises(OutputExistsError, match="not a chip_vla output"):
            export_v21(synthetic_root, out, overwrite=True)
        rc = cli.main(["export", str(synthetic_root), "--out", str(out), "--overwrite"])
    elif how == "eval":
        rc = cli.main(["eval", "--task", "box_lift", "--policy", "expert", "--trials", "1", "--out", str(out),
                       "--overwrite", "--no-progress"])
    elif how == "collect":
        rc = cli.main(["collect", "--task", "box_lift", "--episodes", "1", "--out", str(out), "--overwrite",
                       "--no-progress", "--image-size", "32", "32"])
    else:
        import yaml
        from conftest import TINY_MODEL

        cfg = tmp_path / "tiny.yaml"
        cfg.write_text(yaml.safe_dump({"model": {**TINY_MODEL}, "train": {"num_workers": 0}}))
        rc = cli.main(["finetune", "--dataset", str(synthetic_root), "--out", str(out), "--config", str(cfg),
                       "--steps", "1", "--batch-size", "2", "--device", "cpu", "--cache-dir", str(tmp_path / "cache"),
                       "--no-progress", "--overwrite"])
    err = capsys.readouterr().err
    assert rc != 0 and "not a chip_vla output" in err and "notes.txt" in err
    assert len([line for line in err.splitlines() if "not a chip_vla output" in line]) == 1
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".mine")) == []  # no sibling left


def test_existing_output_without_overwrite_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    out.mkdir()
    (out / "eval_info.json").write_text("{}")
    before = _snapshot(out)
    with pytest.raises(OutputExistsError, match="--overwrite"), output_dir(out, kind="eval"):
        pass
    assert _snapshot(out) == before


def test_overwrite_replaces_a_chip_vla_output_and_marks_it(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with output_dir(out, kind="run") as d:
        assert d == out.absolute()
        (d / "old.txt").write_text("old")
    assert (out / MARKER).is_file()
    with output_dir(out, overwrite=True, kind="run") as d:
        assert d != out.absolute() and d.parent == out.absolute().parent
        (d / "new.txt").write_text("new")
        assert (out / "old.txt").read_text() == "old"  # the old output stays until the new one is complete
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "new.txt"])
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_failed_overwrite_keeps_the_previous_output(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    with atomic_output_dir(out, kind="dataset") as d:
        (d / "a").write_text("1")
    before = _snapshot(out)
    with pytest.raises(RuntimeError), atomic_output_dir(out, overwrite=True) as d:
        (d / "b").write_text("2")
        raise RuntimeError("crash")
    assert _snapshot(out) == before and [p.name for p in tmp_path.iterdir()] == ["ds"]


def test_crash_between_the_two_renames_is_undone(tmp_path: Path) -> None:
    """The rename fallback (no renameat2): ``out`` moved aside, the new one not yet in place."""
    out = tmp_path / "ds"
    aside = tmp_path / ".ds.old-12345"
    aside.mkdir()
    (aside / MARKER).write_text('{"kind": "dataset", "format": 1}')
    (aside / "x").write_text("previous")
    dead_tmp = tmp_path / ".ds.tmp-999999999-abc"  # a pid that does not exist
    dead_tmp.mkdir()
    done = recover_interrupted(out.absolute())
    assert (out / "x").read_text() == "previous" and not aside.exists() and not dead_tmp.exists()
    assert len(done) == 2


KILLED_INGEST = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    import chip_vla.data.ingest as ing
    real = ing.DatasetRecorder.end_episode
    def slow_end(self, result):
        rec = real(self, result)
        Path(sys.argv[3]).write_text("one episode written")
        time.sleep(600)
        return rec
    ing.DatasetRecorder.end_episode = slow_end
    ing.ingest(sys.argv[1], sys.argv[2], overwrite=True)
""")


def test_killed_overwrite_leaves_the_previous_output_readable(synthetic_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "copy"
    ingest(synthetic_root, out)
    before = tree_hash(out)
    ready = tmp_path / "ready"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", KILLED_INGEST, str(synthetic_root), str(out), str(ready)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not ready.exists():
            assert proc.poll() is None, "the ingest ended before it was killed"
            assert time.monotonic() < deadline, "the ingest never wrote an episode"
            time.sleep(0.2)
        siblings = [p for p in tmp_path.iterdir() if p.name.startswith(".copy.tmp-")]
        assert len(siblings) == 1  # the replacement is being written beside the old output
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert tree_hash(out) == before
    r = open_dataset(out)
    cols = r.read_columns(r.episodes[0], [C.ACTION])
    assert np.isfinite(cols[C.ACTION]).all() and len(r.episodes) == 6
    rep = ingest(synthetic_root, out, overwrite=True)  # the next overwrite cleans the dead sibling up
    assert rep.episodes == 6 and [p.name for p in tmp_path.iterdir() if p.name.startswith(".copy")] == []


def test_a_job_that_fails_before_writing_leaves_no_trace(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    with pytest.raises(RuntimeError), output_dir(out, kind="eval"):
        raise RuntimeError("preflight failed")
    assert not out.exists()
    with output_dir(out, kind="eval") as d:  # and the next run is not refused
        (d / "eval_info.json").write_text("{}")
    assert (out / MARKER).is_file()
