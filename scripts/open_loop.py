"""Open-loop check of a policy on recorded demonstrations: its first predicted action vs the demonstrator's.

    python scripts/open_loop.py --checkpoint runs/NAME --dataset runs/DEMOS --episodes 0 1 --every 10

For every ``--every``-th frame of each episode the policy sees the recorded stereo pair, state (and state history,
when its config has one) and predicts a chunk; the table gives, per time, the error of the chunk's first action
against the recorded label, by action group: head / left / right wrist position [cm], per-hand 1/k [m/N],
closure, base. A policy whose open-loop error is small where its closed loop fails is drifting off the demos'
states (compounding error); one that is already wrong here has not learned the phase.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="run directory or checkpoint of the policy")
    p.add_argument("--dataset", required=True, help="chip_vla dataset root with the demonstrations")
    p.add_argument("--episodes", type=int, nargs="+", default=[0], help="episode indices (default: 0)")
    p.add_argument("--every", type=int, default=10, help="query every N-th frame (20 Hz frames; default 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the flow's noise")
    a = p.parse_args(argv)

    import torch

    from chip_vla import constants as C
    from chip_vla import layout
    from chip_vla.data.reader import open_dataset
    from chip_vla.model.checkpoint import load_policy

    torch.set_num_threads(1)
    policy = load_policy(a.checkpoint)
    cfg = policy.config
    hist = tuple(getattr(cfg, "state_history", ()) or ())
    reader = open_dataset(a.dataset)
    rng = np.random.default_rng(a.seed)
    groups = {"head cm": slice(0, 3), "lwrist cm": slice(9, 12), "rwrist cm": slice(18, 21)}
    print(f"{'ep':>3} {'t [s]':>6} " + " ".join(f"{g:>9}" for g in groups)
          + f" {'1/k L':>13} {'1/k R':>13} {'closure':>8} {'base':>7}")
    errs: dict[str, list[float]] = {g: [] for g in groups}
    for ei in a.episodes:
        ep = reader.episodes[ei]
        cols = reader.read_columns(ep, [C.OBS_STATE, C.ACTION])
        state, action = cols[C.OBS_STATE].astype(np.float32), cols[C.ACTION].astype(np.float64)
        imgs = {c: reader.read_frames(ep, k) for c, k in zip(("left", "right"), C.OBS_IMAGES, strict=True)}
        instr = ep.tasks[0] if getattr(ep, "tasks", None) else cfg.instructions[0]
        for t in range(0, ep.length, a.every):
            obs = {C.BATCH_IMAGES: np.stack([imgs[c][t].transpose(2, 0, 1) for c in cfg.cameras]),
                   C.BATCH_STATE: state[t], C.BATCH_INSTRUCTION: instr}
            if hist:
                obs[C.BATCH_STATE_HISTORY] = np.stack([state[max(t - k, 0)] for k in hist])
            noise = rng.standard_normal((1, cfg.chunk_size, layout.ACTION_DIM)).astype(np.float32)
            pred = np.asarray(policy.predict_action_chunk(obs, noise=torch.from_numpy(noise)))[0, 0].astype(np.float64)
            row = []
            for g, s in groups.items():
                e = 100 * float(np.linalg.norm(pred[s] - action[t, s]))
                errs[g].append(e)
                row.append(f"{e:9.1f}")
            ck, ca = pred[layout.ACTION_COMPLIANCE], action[t, layout.ACTION_COMPLIANCE]
            print(f"{ei:3d} {t / C.FPS:6.1f} " + " ".join(row)
                  + f" {ck[0]:.3f}/{ca[0]:.3f}  {ck[1]:.3f}/{ca[1]:.3f}"
                  + f" {np.abs(pred[layout.ACTION_HANDS] - action[t, layout.ACTION_HANDS]).max():8.2f}"
                  + f" {np.abs(pred[layout.ACTION_BASE] - action[t, layout.ACTION_BASE]).max():7.3f}")
    print(json.dumps({f"open_loop_{g.split()[0]}_cm_mean": round(float(np.mean(v)), 2) for g, v in errs.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
