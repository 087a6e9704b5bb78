"""Task files as data: the registry, and one clear error per malformed file naming the file and field."""

from pathlib import Path

import pytest

from chip_vla.tasks import TaskFileError, UnknownTaskError, load_task, load_task_file, task_ids
from chip_vla.tasks.registry import TASKS_DIR
from chip_vla.tasks.spec import BoxLiftSpec, HoldAndWipeSpec, WipeWhiteboardSpec

TASKS = ("box_lift", "hold_and_wipe", "wipe_whiteboard")


def test_registry_lists_the_three_tasks():
    assert set(TASKS) <= set(task_ids())


@pytest.mark.parametrize(("tid", "cls"), [("box_lift", BoxLiftSpec), ("hold_and_wipe", HoldAndWipeSpec),
                                          ("wipe_whiteboard", WipeWhiteboardSpec)])
def test_each_task_loads_with_its_schema(tid, cls):
    spec = load_task(tid)
    assert isinstance(spec, cls)
    assert spec.id == tid and spec.time_limit_s == 120.0 and spec.instruction
    assert spec.file.endswith(f"{tid}.toml")


def test_paper_compliance_defaults():
    hw = load_task("hold_and_wipe")
    assert (hw.compliance.left, hw.compliance.right) == (0.001, 0.05)
    ww = load_task("wipe_whiteboard")
    assert ww.compliance.right == 0.05
    assert load_task("box_lift").grasp.assist is False  # the box: friction only


def test_unknown_task_lists_the_ids():
    with pytest.raises(UnknownTaskError) as e:
        load_task("box_lfit")
    msg = str(e.value)
    assert "box_lfit" in msg
    for t in TASKS:
        assert t in msg


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def _box_text() -> str:
    return (TASKS_DIR / "box_lift.toml").read_text()


def test_the_shipped_file_parses_from_a_copy(tmp_path):
    spec = load_task_file(_write(tmp_path, "box_lift", _box_text()))
    assert spec.scene.box_mass_kg.lo == 0.3


@pytest.mark.parametrize(("edit", "field", "words"), [
    (lambda t: t.replace('instruction = "pick up the box from the stand, turn left and put it on the table"\n', ""),
     "instruction", "missing"),
    (lambda t: t.replace("box_mass_kg = [0.3, 1.0]", 'box_mass_kg = "heavy"'), "scene.box_mass_kg", "range"),
    (lambda t: t.replace("box_mass_kg = [0.3, 1.0]", "box_mass_kg = [1.0, 0.3]"), "scene.box_mass_kg", "min 1.0 > max 0.3"),
    (lambda t: t.replace("time_limit_s = 120.0", 'time_limit_s = "two minutes"'), "time_limit_s", "number"),
    (lambda t: t.replace("left = 0.02", "left = 0.5"), "compliance.left", "outside"),
    (lambda t: t.replace("squeeze_m = 0.10", "squeeze_mm = 0.10"), "expert.squeeze_mm", "unknown key"),
    (lambda t: t.replace('kind = "box_lift"', 'kind = "box_throw"'), "kind", "is not a registered kind; registered kinds are: box_lift, hold_and_wipe"),
    (lambda t: t.replace("assist = false", "assist = 0"), "grasp.assist", "true/false"),
    (lambda t: t.replace('id = "box_lift"', 'id = "other"'), "id", "file name"),
])
def test_malformed_file_names_file_and_field(tmp_path, edit, field, words):
    text = edit(_box_text())
    assert text != _box_text()
    p = _write(tmp_path, "box_lift", text)
    with pytest.raises(TaskFileError) as e:
        load_task_file(p)
    assert e.value.field == field
    assert str(p) in str(e.value) and f"'{field}'" in str(e.value)
    assert words in str(e.value)


def test_toml_syntax_error_names_the_file(tmp_path):
    p = _write(tmp_path, "box_lift", _box_text() + "\n[scene\n")
    with pytest.raises(TaskFileError, match="not valid TOML") as e:
        load_task_file(p)
    assert str(p) in str(e.value)


def test_registry_over_another_directory(tmp_path):
    _write(tmp_path, "box_lift", _box_text())
    assert task_ids(tmp_path) == ["box_lift"]
    with pytest.raises(UnknownTaskError, match="tasks are: box_lift"):
        load_task("hold_and_wipe", tmp_path)
