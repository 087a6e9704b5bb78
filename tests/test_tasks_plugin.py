"""Task kinds are plug-ins: a fourth kind defined only in tests/plugins/ runs through the evaluator."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from chip_vla.tasks import TaskFileError, load_task_file
from chip_vla.tasks.evaluate import run_eval
from chip_vla.tasks.kind import (
    DuplicateKindError,
    TaskKind,
    UnknownKindError,
    get_kind,
    kind_ids,
    register_kind,
)
from chip_vla.tasks.policy import PolicySpec

PLUGINS = Path(__file__).parent / "plugins"


@pytest.fixture
def plugin_path(monkeypatch):
    monkeypatch.syspath_prepend(str(PLUGINS))
    monkeypatch.setenv("PYTHONPATH", str(PLUGINS))  # for spawned eval workers


def test_builtin_kinds_are_registered_once_each():
    assert {"wipe_whiteboard", "hold_and_wipe", "box_lift"} <= set(kind_ids())
    for k in ("wipe_whiteboard", "hold_and_wipe", "box_lift"):
        assert get_kind(k).id == k and get_kind(k).failure_modes


def test_unknown_kind_lists_the_registered_ones():
    with pytest.raises(UnknownKindError, match="registered kinds are: .*box_lift.*hold_and_wipe"):
        get_kind("box_throw")


def test_a_task_file_of_an_unregistered_kind_is_refused(tmp_path):
    f = tmp_path / "press_button.toml"
    f.write_text("\n".join(ln for ln in (PLUGINS / "press_button.toml").read_text().splitlines()
                           if not ln.startswith("plugin")))
    assert "press_button" not in kind_ids()  # (runs before the plug-in is imported in this file)
    with pytest.raises(TaskFileError, match="registered kinds are"):
        load_task_file(f)


def test_a_kind_registered_twice_names_both_modules():
    class Imposter(TaskKind):
        id = "box_lift"
        spec_type = type(get_kind("box_lift")).spec_type

    with pytest.raises(DuplicateKindError, match=r"by chip_vla\.tasks\.kinds\.box_lift and by .*test_tasks_plugin"):
        register_kind(Imposter())


def test_plugin_field_must_name_an_importable_module(tmp_path):
    f = tmp_path / "t.toml"
    f.write_text((PLUGINS / "press_button.toml").read_text().replace('"press_button"\ninstruction',
                                                                      '"no_such_plugin_mod"\ninstruction'))
    with pytest.raises(Exception, match="no_such_plugin_mod.*cannot be imported"):
        load_task_file(f)


def test_the_test_only_kind_runs_through_the_evaluator(plugin_path, tmp_path):
    spec = load_task_file(PLUGINS / "press_button.toml")
    assert spec.kind == "press_button" and type(spec).__module__ == "press_button"
    info = run_eval(spec, PolicySpec(kind="expert"), trials=1, seed=3, workers=1, out_dir=tmp_path, plot=False)
    ep = info.per_episode[0]
    assert ep.success, (ep.failure_mode, ep.reason)
    assert 2.0 <= ep.peak_contact_force_n[1] < 30.0  # about depth / (1/k) = 4 N, limited by the compliance
    data = json.loads((tmp_path / "eval_info.json").read_text())
    assert data["aggregated"]["pc_success"] == 100.0
    # a softer hand presses too softly to count: the same kind, its own failure mode
    soft = run_eval(spec, PolicySpec(kind="expert", compliance=(0.0, 0.05)), trials=1, seed=3, workers=1,
                    time_limit_s=4.0, plot=False)
    assert not soft.per_episode[0].success and soft.per_episode[0].failure_mode == "too_soft"
