"""Evaluation runner: reproducible per seed (workers=2 equals workers=1), bad policies fail their trial
with a reason while the evaluation goes on, eval_info.json in LeRobot's shape, the eval CLI.

Short episodes (a few simulated seconds) keep this file to about two minutes on two cores.
"""

import json

import numpy as np
import pytest

from chip_vla.app.cli import main as cli_main
from chip_vla.tasks import load_task
from chip_vla.tasks.evaluate import run_eval
from chip_vla.tasks.policy import PolicySpec

SHORT_S = 2.0


class WrongLengthPolicy:
    needs_images = False

    def __init__(self, task):
        pass

    def reset(self, env, seed):
        pass

    def select_action(self, obs):
        return np.zeros(34)


class NaNPolicy(WrongLengthPolicy):
    def reset(self, env, seed):
        self.hold = env.loop.hold_input().to_action()
        self.hold[29:31] = 1.0  # keep the board and the wiper
        self.n = 0

    def select_action(self, obs):
        self.n += 1
        a = self.hold.copy()
        if self.n >= 3:
            a[10] = np.nan
        return a


class RaisingPolicy(WrongLengthPolicy):
    def select_action(self, obs):
        raise RuntimeError("model exploded")


@pytest.fixture(scope="module")
def hold_and_wipe():
    return load_task("hold_and_wipe")


def test_same_seed_same_results_on_one_or_two_workers(hold_and_wipe, tmp_path):
    a = run_eval(hold_and_wipe, PolicySpec(), trials=2, seed=5, workers=1, time_limit_s=SHORT_S, plot=False)
    b = run_eval(hold_and_wipe, PolicySpec(), trials=2, seed=5, workers=2, time_limit_s=SHORT_S,
                 out_dir=tmp_path / "w2")
    assert [e.comparable() for e in a.per_episode] == [e.comparable() for e in b.per_episode]
    assert a.per_episode[0].layout != a.per_episode[1].layout  # different seeds, different scenes
    assert a.per_episode[0].max_reward > 0.0  # the expert erased something in 2 s
    # LeRobot's shape
    d = json.loads((tmp_path / "w2" / "eval_info.json").read_text())
    for k in ("episode_ix", "seed", "success", "sum_reward", "max_reward", "time_s", "failure_mode",
              "peak_contact_force_n", "mean_contact_force_n"):
        assert k in d["per_episode"][0]
    for k in ("pc_success", "avg_sum_reward", "avg_max_reward", "eval_s", "eval_ep_s", "n_episodes",
              "pc_success_ci95"):
        assert k in d["aggregated"]
    assert d["assists"]["grasp_assist"] is True and d["assists"]["base_assist"] == "off"
    assert d["per_episode"][0]["failure_mode"].startswith("timeout_ink_left")
    assert (tmp_path / "w2" / "eval_summary.png").stat().st_size > 10_000


@pytest.mark.parametrize(("factory", "mode", "words"), [
    ("test_tasks_eval:WrongLengthPolicy", "bad_action", "34 floats, expected 35"),
    ("test_tasks_eval:NaNPolicy", "nan", "NaN"),
    ("test_tasks_eval:RaisingPolicy", "policy_error", "model exploded"),
])
def test_bad_policy_fails_its_trial_with_a_reason(hold_and_wipe, factory, mode, words):
    info = run_eval(hold_and_wipe, PolicySpec(kind="import", target=factory), trials=2, seed=0, workers=1,
                    time_limit_s=SHORT_S, plot=False)
    assert info.aggregated.n_episodes == 2  # the evaluation went on after the first failure
    for e in info.per_episode:
        assert not e.success and e.failure_mode == mode and words in e.reason
    assert info.aggregated.failure_modes == {mode: 2}


def test_box_lift_scene_is_seeded():
    from chip_vla.tasks.expert_box import mass_from_colour
    from chip_vla.tasks.scenes import BoxLiftScene

    spec = load_task("box_lift")
    a, b, c = BoxLiftScene(spec, 7).layout, BoxLiftScene(spec, 7).layout, BoxLiftScene(spec, 8).layout
    assert a == b and a != c
    for L in (a, c):
        assert spec.scene.box_mass_kg.contains(L.box_mass)
        assert all(spec.scene.box_size_m.contains(s) for s in L.box_size)
        assert mass_from_colour(L.box_rgba, *spec.scene.mass_colour_range_kg) == pytest.approx(L.box_mass, abs=1e-6)


def test_eval_cli_writes_eval_info(tmp_path, capsys):
    out = tmp_path / "box"
    rc = cli_main(["eval", "--policy", "expert", "--task", "box_lift", "--trials", "1", "--seed", "3",
                   "--out", str(out), "--time-limit", "1.0", "--no-progress"])
    assert rc == 0
    d = json.loads((out / "eval_info.json").read_text())
    assert d["task"] == "box_lift" and d["aggregated"]["n_episodes"] == 1
    assert d["assists"]["grasp_assist"] is False  # the box: friction only
    assert "Wilson" in capsys.readouterr().out


def test_eval_cli_unknown_task(tmp_path, capsys):
    assert cli_main(["eval", "--task", "box_lfit", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown task 'box_lfit'" in err and "hold_and_wipe" in err
