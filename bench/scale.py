"""Executor overhead: the same evaluation trials on the local pool and on Ray, and a 2-node Ray run on localhost.

``python bench/scale.py [--trials 8] [--time-limit 60] [--task box_lift] [--multinode-trials 4]``

1. ``eval_trials_per_min_local``: ``--executor local --workers 2`` over ``--trials`` seeded trials
   (seeds 1000, 1001, ...) of ``--time-limit`` s of sim each, timed from the first submit to the last
   result (``eval_info.json["execution"]["run_s"]``).
2. ``eval_trials_per_min_ray``: the same trials with ``--executor ray`` on a one-machine cluster of
   2 CPUs; ``ray_init_s`` (starting that cluster) is reported apart. The per-episode results must
   equal the local ones (``results_equal``).
3. A simulated multi-node run: ``ray start --head --num-cpus 1`` and ``ray start --address`` (a
   second node, 1 CPU) on localhost, then ``--multinode-trials`` trials through ``--ray-address``
   (``multinode_ok``: both nodes alive, every trial complete and equal to the local result). The
   processes it started are stopped by their ids afterwards (no ``ray stop``, which would stop
   every Ray instance of the user).

The action source is :class:`HoldPolicy` (holds the reset pose, no rendering), so every trial runs the
full time limit: the figure is physics + controller per trial, and what the executor adds to it.
Prints a table and ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))
for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
POLICY = "scale:HoldPolicy"  # this file, imported by the workers (bench/ on their PYTHONPATH)


class HoldPolicy:
    """Holds the pose the episode starts in (hands closed as at reset): each trial lasts its time limit."""

    needs_images = False

    def __init__(self, task):
        pass

    def reset(self, env, seed):
        self.action = env.loop.hold_input().to_action()

    def select_action(self, obs):
        return self.action


def _eval(task, trials: int, limit: float, executor, out: Path):
    from chip_vla.tasks.evaluate import run_eval
    from chip_vla.tasks.policy import PolicySpec

    return run_eval(task, PolicySpec(kind="import", target=POLICY), trials=trials, seed=1000, workers=2,
                    time_limit_s=limit, plot=False, out_dir=out, executor=executor)


def _per_seed(eval_dir: Path) -> dict[int, dict]:
    """The per-episode results of an eval_info.json without timings and trial positions."""
    from chip_vla.tasks.results import TIMING_FIELDS

    d = json.loads((eval_dir / "eval_info.json").read_text())
    return {e["seed"]: {k: v for k, v in e.items() if k not in TIMING_FIELDS and k != "episode_ix"}
            for e in d["per_episode"]}


def _same(ref_dir: Path, other_dir: Path) -> bool:
    """Every trial of ``other_dir`` has the result of the same seed in ``ref_dir``."""
    a, b = _per_seed(ref_dir), _per_seed(other_dir)
    return set(b) <= set(a) and all(a[s] == b[s] for s in b)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pids_with(marker: str) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if marker in (p / "cmdline").read_bytes().decode(errors="replace"):
                    out.append(int(p.name))
            except OSError:
                pass
    return [p for p in out if p != os.getpid()]


def _ray_start(args: list[str], env: dict) -> None:
    for _attempt in range(3):  # a loaded machine can miss the node registration timeout
        r = subprocess.run(args, env=env, capture_output=True, text=True, timeout=240)
        if r.returncode == 0:
            return
        time.sleep(5)
    tail = [ln for ln in (r.stderr + r.stdout).splitlines() if ln.strip()][-1:]
    raise RuntimeError(f"{' '.join(args[1:3])} failed 3 times: {tail}")


def multinode(task, trials: int, limit: float, local_dir: Path, out: Path) -> dict:
    """Head + one more node on localhost (1 CPU each); ``trials`` trials through ``--ray-address``.

    Token authentication is off for this localhost cluster (``RAY_AUTH_MODE=disabled`` for the two
    ``ray start`` and this driver): with Ray 2.60's default a second ``ray start`` on a loaded
    machine failed with InvalidAuthToken. A real cluster keeps tokens (docs/scale.md).
    """
    from chip_vla.runtime.executor import ExecutorSpec

    ray_bin = str(Path(sys.executable).with_name("ray"))
    temp = Path(f"/tmp/chip_vla_scale_{os.getpid()}")  # its path marks the processes this run starts
    shutil.rmtree(temp, ignore_errors=True)
    port = _free_port()
    os.environ["RAY_AUTH_MODE"] = "disabled"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), str(REPO)]), RAY_DISABLE_USAGE_STATS="1")
    addr = f"127.0.0.1:{port}"
    t0 = time.perf_counter()
    try:
        _ray_start([ray_bin, "start", "--head", f"--port={port}", "--num-cpus=1", "--include-dashboard=false",
                    f"--temp-dir={temp}", "--disable-usage-stats"], env)
        _ray_start([ray_bin, "start", f"--address={addr}", "--num-cpus=1", "--disable-usage-stats"], env)
        start_s = time.perf_counter() - t0
        import ray

        info = _eval(task, trials, limit, ExecutorSpec(kind="ray", ray_address=addr, workers=2), out)
        ray.init(address=addr, log_to_driver=False)
        nodes = [n for n in ray.nodes() if n["Alive"]]
        ray.shutdown()
    finally:
        pids = _pids_with(str(temp))
        for pid in pids:
            try:
                os.kill(pid, 15)
            except ProcessLookupError:
                pass
        time.sleep(3)
        for pid in _pids_with(str(temp)):
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass
    ok = len(nodes) == 2 and info.aggregated.n_episodes == trials and not info.execution["worker_lost"] \
        and _same(local_dir, out)
    return {"multinode_ok": ok, "multinode_nodes": len(nodes), "multinode_trials": trials,
            "multinode_start_s": round(start_s, 1), "multinode_run_s": info.execution["run_s"],
            "multinode_trials_per_min": round(trials / info.execution["run_s"] * 60, 3),
            "multinode_stopped_pids": len(pids)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="box_lift")
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--time-limit", type=float, default=60.0, help="sim seconds per trial")
    ap.add_argument("--multinode-trials", type=int, default=4, help="0 skips the 2-node run")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench_scale"))
    ap.add_argument("--multinode-only", action="store_true",
                    help="only the 2-node run, checked against OUT/local/eval_info.json of an earlier run")
    a = ap.parse_args()
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in [str(HERE), os.environ.get("PYTHONPATH", "")] if p)
    sys.path.insert(0, str(HERE))
    from chip_vla.runtime.executor import ExecutorSpec
    from chip_vla.tasks import load_task

    task, out = load_task(a.task), Path(a.out)
    rows, fig = [], {}
    load0 = os.getloadavg()
    if not a.multinode_only:
        local = _eval(task, a.trials, a.time_limit, ExecutorSpec(kind="local", workers=2), out / "local")
        load1 = os.getloadavg()
        ray_info = _eval(task, a.trials, a.time_limit, ExecutorSpec(kind="ray", workers=2), out / "ray")
        load2 = os.getloadavg()
        lx, rx = local.execution, ray_info.execution
        fig["eval_trials_per_min_local"] = round(a.trials / lx["run_s"] * 60, 3)
        fig["eval_trials_per_min_ray"] = round(a.trials / rx["run_s"] * 60, 3)
        fig["ratio_ray_over_local"] = round(fig["eval_trials_per_min_ray"] / fig["eval_trials_per_min_local"], 3)
        fig["ray_init_s"] = rx["init_s"]
        fig["results_equal"] = _same(out / "local", out / "ray")
        fig["trials"], fig["sim_s_per_trial"] = a.trials, min(e.time_s for e in local.per_episode)
        rows += [("local, 2 workers", lx["run_s"], fig["eval_trials_per_min_local"], load0, load1),
                 ("ray, 2 CPUs", rx["run_s"], fig["eval_trials_per_min_ray"], load1, load2)]
    if a.multinode_trials > 0:
        load2 = os.getloadavg()
        try:
            fig.update(multinode(task, a.multinode_trials, a.time_limit, out / "local", out / "multinode"))
            rows.append((f"ray, 2 nodes x 1 CPU ({a.multinode_trials} trials)", fig["multinode_run_s"],
                         fig["multinode_trials_per_min"], load2, os.getloadavg()))
        except Exception as e:  # noqa: BLE001 - reported in the JSON line, the other figures stand
            fig.update(multinode_ok=False, multinode_error=f"{type(e).__name__}: {e}"[:400])
    fig["loadavg_1min_start_end"] = [round(load0[0], 2), round(os.getloadavg()[0], 2)]
    print(f"\n{a.trials} trials of {a.task}, {a.time_limit:.0f} s sim each (HoldPolicy), seeds 1000..")
    print("| executor | first submit -> last result [s] | trials/min | load 1/5/15 min before -> after |")
    print("|---|---|---|---|")
    for name, s, per_min, l0, l1 in rows:
        print(f"| {name} | {s:.1f} | {per_min:.2f} | {l0[0]:.1f}/{l0[1]:.1f}/{l0[2]:.1f} -> "
              f"{l1[0]:.1f}/{l1[1]:.1f}/{l1[2]:.1f} |")
    if "ray_init_s" in fig:
        print(f"ray_init_s {fig['ray_init_s']}, ratio ray/local {fig['ratio_ray_over_local']}, "
              f"results equal {fig['results_equal']}")
    print(json.dumps(fig))
    return 0


if __name__ == "__main__":
    sys.exit(main())
