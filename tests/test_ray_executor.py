"""The executor seam: a local Ray cluster (2 CPUs) gives the local executor's per-episode results for
``eval`` (4 trials) and ``collect`` (3 episodes); a worker killed mid-trial is retried and the
evaluation is complete (``eval_info.json`` counts the retries); a worker that dies on every attempt
is ``worker_lost``; ``--ray-address`` at nothing is one clear error.

Tiny trials (1 s of simulated ``box_lift``, the scripted expert) keep this file to a few minutes on 2 cores.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from chip_vla.runtime.executor import ExecutorSpec, LocalExecutor, Outcome, run_all
from chip_vla.tasks import load_task
from chip_vla.tasks.evaluate import run_eval
from chip_vla.tasks.policy import PolicySpec, make_policy

ray = pytest.importorskip("ray", reason="Ray is the optional extra chip_vla[ray] (make test installs it)")

SHORT_S = 1.0
KILL_ENV = "CHIP_VLA_TEST_KILL_DIR"
HERE = Path(__file__).resolve().parent


# ----------------------------------------------------------------------------- worker-side helpers
def _square(x: int) -> int:
    return x * x


def _die(x: int) -> int:
    os.kill(os.getpid(), signal.SIGKILL)
    return x


def _die_once(x: str) -> str:
    """Kills its worker the first time it runs for a key ending in 0."""
    marker = Path(os.environ[KILL_ENV]) / f"unit_{x}"
    if x.endswith("0") and not marker.exists():
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return x


def _raise(x: int) -> int:
    raise ValueError(f"task {x} failed")


class KillOnceExpert:
    """The scripted expert, whose worker kills itself (SIGKILL) at step 5 of the first attempt of seeds 1 and 3."""

    KILL_SEEDS = (1, 3)

    def __init__(self, task):
        self._p = make_policy(PolicySpec(kind="expert"), task)

    def __getattr__(self, name):
        return getattr(self.__dict__["_p"], name)

    def reset(self, env, seed):
        self._seed, self._n = seed, 0
        self._p.reset(env, seed)

    def select_action(self, obs):
        self._n += 1
        marker = Path(os.environ[KILL_ENV]) / f"trial_{self._seed}"
        if self._seed in self.KILL_SEEDS and self._n == 5 and not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
        return self._p.select_action(obs)


class KillAlwaysExpert(KillOnceExpert):
    """The scripted expert, whose worker kills itself at step 3 of every attempt."""

    def select_action(self, obs):
        self._n += 1
        if self._n == 3:
            os.kill(os.getpid(), signal.SIGKILL)
        return self._p.select_action(obs)


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A local one-machine Ray cluster of 2 CPUs; its workers import this file and see the kill folder."""
    kill_dir = tmp_path_factory.mktemp("kill")
    os.environ[KILL_ENV] = str(kill_dir)  # inherited by the raylet, its workers and spawned pools
    old_path = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(HERE), old_path or ""]).rstrip(os.pathsep)
    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"OMP_NUM_THREADS": "1", "LP_NUM_THREADS": "1"}})
    print(f"ray.init(num_cpus=2): {time.perf_counter() - t0:.1f} s, load {os.getloadavg()}")
    yield kill_dir
    ray.shutdown()
    os.environ.pop(KILL_ENV)
    if old_path is None:
        os.environ.pop("PYTHONPATH")
    else:
        os.environ["PYTHONPATH"] = old_path


@pytest.fixture(scope="module")
def box():
    return load_task("box_lift")


@pytest.fixture(scope="module")
def local4(box, tmp_path_factory):
    """The reference: 4 trials (seeds 0..3) on the local executor, 2 workers."""
    return run_eval(box, PolicySpec(kind="expert"), trials=4, seed=0, workers=2, time_limit_s=SHORT_S, plot=False,
                    out_dir=tmp_path_factory.mktemp("local4"))


def _comparable(info):
    """Per seed, every field but timings and the trial's position in its evaluation."""
    return {e.seed: {k: v for k, v in e.comparable().items() if k != "episode_ix"} for e in info.per_episode}


# ----------------------------------------------------------------------------- executor unit behaviour
@pytest.mark.parametrize("kind", ["local", "ray"])
def test_ray_and_local_executor_run_every_task_once(kind, cluster):
    ex = ExecutorSpec(kind=kind, workers=2).make()
    try:
        got = sorted((o.key, o.value, o.attempts) for o in run_all(ex, _square, ((i, i) for i in range(6))))
    finally:
        ex.close()
    assert got == [(i, i * i, 1) for i in range(6)]
    assert ex.retries == 0


@pytest.mark.parametrize("kind", ["local", "ray"])
def test_ray_and_local_executor_retry_a_dead_worker_then_mark_it_lost(kind, cluster):
    ex = ExecutorSpec(kind=kind, workers=2, max_retries=1).make()
    try:
        outs = {o.key: o for o in run_all(ex, _die_once, ((k, f"{kind}{k}") for k in range(3)))}
        assert sorted(outs) == [0, 1, 2] and all(not o.lost and o.value == f"{kind}{k}" for k, o in outs.items())
        assert outs[0].attempts == 2 and ex.retries >= 1  # local: the other trials in flight are resubmitted too
        assert kind == "local" or (ex.retries == 1 and outs[1].attempts == outs[2].attempts == 1)
        (lost,) = list(run_all(ex, _die, [(9, 9)]))
    finally:
        ex.close()
    assert isinstance(lost, Outcome) and lost.lost and lost.value is None and lost.attempts == 2
    assert lost.reason


def test_ray_executor_reraises_a_task_exception(cluster):
    ex = ExecutorSpec(kind="ray", workers=2).make()
    try:
        with pytest.raises(ValueError, match="task 3 failed"):
            list(run_all(ex, _raise, [(3, 3)]))
    finally:
        ex.close()
    assert ex.retries == 0


# ----------------------------------------------------------------------------- eval
def test_ray_eval_of_4_trials_equals_the_local_executor(cluster, box, local4, tmp_path):
    info = run_eval(box, PolicySpec(kind="expert"), trials=4, seed=0, workers=2, time_limit_s=SHORT_S, plot=False,
                    out_dir=tmp_path, executor=ExecutorSpec(kind="ray", workers=2))
    assert _comparable(info) == _comparable(local4)
    assert len({json.dumps(e.layout, sort_keys=True) for e in info.per_episode}) == 4  # 4 different scenes
    d = json.loads((tmp_path / "eval_info.json").read_text())
    assert d["execution"]["executor"] == "ray" and d["execution"]["retries"] == 0
    assert local4.execution["executor"] == "local"


@pytest.mark.parametrize(("kind", "seed", "killed"), [("ray", 0, 1), ("local", 2, 3)])
def test_ray_and_local_worker_killed_mid_trial_is_retried(cluster, box, local4, tmp_path, kind, seed, killed):
    info = run_eval(box, PolicySpec(kind="import", target="test_ray_executor:KillOnceExpert"), trials=2, seed=seed,
                    workers=2, time_limit_s=SHORT_S, plot=False, out_dir=tmp_path,
                    executor=ExecutorSpec(kind=kind, workers=2))
    assert (cluster / f"trial_{killed}").exists(), [(e.seed, e.failure_mode, e.reason) for e in info.per_episode]
    ref = _comparable(local4)
    assert _comparable(info) == {s: ref[s] for s in (seed, seed + 1)}  # complete, and the same results
    d = json.loads((tmp_path / "eval_info.json").read_text())["execution"]
    assert d["retries"] >= 1 and d["attempts"][str(killed - seed)] == 2 and d["worker_lost"] == []


def test_ray_worker_lost_on_every_attempt_is_a_failed_trial(cluster, box, tmp_path):
    info = run_eval(box, PolicySpec(kind="import", target="test_ray_executor:KillAlwaysExpert"), trials=2, seed=0,
                    workers=2, time_limit_s=SHORT_S, plot=False, out_dir=tmp_path,
                    executor=ExecutorSpec(kind="ray", workers=2, max_retries=1))
    assert info.aggregated.n_episodes == 2 and info.aggregated.failure_modes == {"worker_lost": 2}
    for e in info.per_episode:
        assert not e.success and e.failure_mode == "worker_lost" and e.reason.startswith("2 attempts: WorkerCrashed")
    d = json.loads((tmp_path / "eval_info.json").read_text())["execution"]
    assert d["retries"] == 2 and d["worker_lost"] == [0, 1] and d["attempts"] == {"0": 2, "1": 2}


# ----------------------------------------------------------------------------- collect
def _episodes_by_seed(root: Path) -> dict[int, dict]:
    import pandas as pd

    from chip_vla.data.meta import load_chip_meta

    meta = load_chip_meta(root)
    df = pd.concat([pd.read_parquet(f) for f in sorted((root / "data").rglob("*.parquet"))])
    out = {}
    for e in meta.episodes:
        rows = df[df["episode_index"] == e.index].sort_values("frame_index")
        out[e.seed] = {"length": e.length, "success": e.success, "info": e.info,
                       "action": np.stack(rows["action"].to_numpy()),
                       "state": np.stack(rows["observation.state"].to_numpy())}
    return out


def test_ray_collect_of_3_episodes_equals_the_local_executor_also_in_shards(cluster, tmp_path):
    from chip_vla.app.cli import main

    common = ["collect", "--task", "box_lift", "--episodes", "3", "--time-limit", str(SHORT_S), "--keep-failures",
              "--image-size", "32", "32", "--no-progress", "--workers", "2"]
    assert main([*common, "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--out", str(tmp_path / "ray"), "--executor", "ray"]) == 0
    a, b = _episodes_by_seed(tmp_path / "local"), _episodes_by_seed(tmp_path / "ray")
    assert sorted(a) == sorted(b) == [0, 1, 2]
    for s in a:
        assert a[s]["length"] == b[s]["length"] and a[s]["success"] == b[s]["success"]
        assert a[s]["info"] == b[s]["info"]
        np.testing.assert_array_equal(a[s]["action"], b[s]["action"])
        np.testing.assert_array_equal(a[s]["state"], b[s]["state"])
    # --shards: each Ray worker writes its own shard (seed blocks 0.. and 6..), merged by LeRobot's aggregation
    assert main([*common, "--out", str(tmp_path / "shards"), "--executor", "ray", "--shards"]) == 0
    c = _episodes_by_seed(tmp_path / "shards")
    assert sorted(c) == [0, 1, 6] and not (tmp_path / "shards.shards").exists()
    for s in (0, 1):
        assert c[s]["info"] == a[s]["info"]
        np.testing.assert_array_equal(c[s]["action"], a[s]["action"])
        np.testing.assert_array_equal(c[s]["state"], a[s]["state"])


# ----------------------------------------------------------------------------- bad input
def test_ray_address_pointing_at_nothing_is_one_clear_error(tmp_path):
    r = subprocess.run([sys.executable, "-m", "chip_vla.app.cli", "eval", "--task", "box_lift", "--policy", "expert",
                        "--trials", "1", "--out", str(tmp_path), "--executor", "ray", "--ray-address",
                        "127.0.0.1:1"], capture_output=True, text=True, timeout=60)  # a hang fails here
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("chip-vla eval:")]
    assert len(lines) == 1 and "127.0.0.1:1" in lines[0] and "ray start --head" in lines[0]
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "eval_info.json").exists()


def test_ray_address_without_ray_executor_is_refused():
    with pytest.raises(ValueError, match="--executor ray"):
        ExecutorSpec(kind="local", ray_address="auto")
    assert LocalExecutor(1).slots == 1
