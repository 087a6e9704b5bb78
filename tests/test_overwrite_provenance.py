"""Every output says what made it: datasets, checkpoints and eval_info.json carry chip_vla.provenance records
(git commit + dirty flag, constraints.txt hash, dataset fingerprints, assists)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

from chip_vla import cli, provenance
from chip_vla.data.meta import load_chip_meta

SHA40 = re.compile(r"[0-9a-f]{40}")


def _check_base(rec: dict) -> None:
    assert SHA40.fullmatch(rec["git"]["commit"]) and isinstance(rec["git"]["dirty"], bool)
    assert rec["constraints_sha256"] == provenance.constraints_hash() and len(rec["constraints_sha256"]) == 64


def test_dataset_fingerprint_follows_content_not_location(synthetic_root: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(synthetic_root, copy)
    assert provenance.dataset_fingerprint(copy) == provenance.dataset_fingerprint(synthetic_root)
    info = copy / "meta/info.json"
    info.write_text(info.read_text().replace('"fps": 20', '"fps": 21'))
    assert provenance.dataset_fingerprint(copy) != provenance.dataset_fingerprint(synthetic_root)


def test_datasets_and_checkpoints_record_what_made_them(pipeline: dict[str, Path]) -> None:
    meta = load_chip_meta(pipeline["ds"])
    _check_base(meta.provenance)
    run = json.loads((pipeline["run"] / "provenance.json").read_text())
    _check_base(run)
    assert run["datasets"] == {str(pipeline["ds"].absolute()): provenance.dataset_fingerprint(pipeline["ds"])}
    last = json.loads((pipeline["run"] / "checkpoints/last/provenance.json").read_text())
    assert last["datasets"] == run["datasets"]


def test_eval_info_records_git_pins_assists_and_the_checkpoint(pipeline: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "ev"
    assert cli.main(["eval", "--checkpoint", str(pipeline["run"]), "--task", "box_lift", "--trials", "1",
                     "--seed", "1000", "--time-limit", "0.3", "--out", str(out), "--no-progress",
                     "--runtime", "torch"]) == 0
    info = json.loads((out / "eval_info.json").read_text())
    rec = info["provenance"]
    _check_base(rec)
    assert rec["assists"] == info["assists"] and rec["checkpoint"] == str(pipeline["run"])
    assert rec["checkpoint_provenance"]["datasets"] == {
        str(pipeline["ds"].absolute()): provenance.dataset_fingerprint(pipeline["ds"])}
