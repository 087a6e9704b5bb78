"""Write one episode as a rerun recording (``.rrd``, offline): cameras, 3-point targets, plots.

Entities (timeline ``frame`` and ``time``):

* ``cameras/left``, ``cameras/right`` — the stereo images;
* ``root/target/<point>`` — commanded 3-point targets (action 0:27) as 3D transforms with axes,
  ``root/measured/<point>`` — measured poses (state 29:56), both in the root (pelvis) frame;
* ``plots/compliance/<hand>`` [m/N], ``plots/closure/<hand>``, ``plots/contact_force/<hand>`` [N],
  ``plots/base/<command>``, ``plots/assists/<assist>``;
* ``episode`` — a text document with the instruction, success and provenance.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from chip_vla import constants as C
from chip_vla import layout, rotations
from chip_vla.data import features as F
from chip_vla.data.errors import MissingFeatureError
from chip_vla.data.meta import load_chip_meta
from chip_vla.data.reader import open_dataset


def view_episode(root: Path | str, episode: int, out: Path | str, *, max_frames: int | None = None) -> Path:
    """Write episode ``episode`` (its index in the dataset) of ``root`` to ``out`` (.rrd)."""
    import rerun as rr

    reader = open_dataset(root)
    reader.check_chip_schema()
    eps = {e.index: e for e in reader.episodes}
    if episode not in eps:
        raise MissingFeatureError(reader.root / "meta", "episode_index", f"no episode {episode}",
                                  f"one of {min(eps, default=0)}..{max(eps, default=-1)}")
    ep = eps[episode]
    extra = [k for k in (C.CONTACT_FORCE, C.ASSISTS) if k in reader.features]
    cols = reader.read_columns(ep, [C.OBS_STATE, C.ACTION, *extra, "task_index"])
    n = ep.length if max_frames is None else min(ep.length, max_frames)
    images = {cam: reader.read_frames(ep, key)[:n] for cam, key in zip(C.CAMERA_NAMES, C.OBS_IMAGES, strict=True)}
    meta = load_chip_meta(reader.root)
    rec_meta = next((e for e in meta.episodes if e.index == episode), None) if meta else None
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("chip_vla_view")
    rec.save(out)
    instr = reader.task_of(int(cols["task_index"].reshape(-1)[0]), ep.data_path)
    doc = [f"# {reader.root.name} — episode {episode}", f"instruction: {instr}", f"frames: {ep.length} @ {reader.fps} fps"]
    if rec_meta is not None:
        doc += [f"success: {rec_meta.success}", f"seed: {rec_meta.seed}", f"assists: {rec_meta.assists}",
                f"info: {rec_meta.info}"]
    rec.log("episode", rr.TextDocument("\n\n".join(doc), media_type="text/markdown"), static=True)
    log_static_axes(rec)
    action, state = cols[C.ACTION], cols[C.OBS_STATE]
    for t in range(n):
        rec.set_time("frame", sequence=t)
        rec.set_time("time", duration=t / reader.fps)
        log_frame(rec, action[t], state[t], images={cam: img[t] for cam, img in images.items()},
                  contact_force=cols[C.CONTACT_FORCE][t] if C.CONTACT_FORCE in cols else None,
                  assists=np.asarray(cols[C.ASSISTS])[t] if C.ASSISTS in cols else None)
    rec.flush()
    rec.disconnect()
    return out


def log_static_axes(rec) -> None:
    """Axis glyphs for the target (long) and measured (short) 3-point frames under ``root/``."""
    import rerun as rr

    for kind in ("target", "measured"):
        for p in layout.POINTS:
            rec.log(f"root/{kind}/{p}", rr.TransformAxes3D(0.08 if kind == "target" else 0.05), static=True)


def log_frame(rec, action: np.ndarray, state: np.ndarray, images: dict[str, np.ndarray] | None = None,
              contact_force: np.ndarray | None = None, assists: np.ndarray | None = None) -> None:
    """Log one step at the recording's current time: cameras, 3-point target/measured frames, plots.

    action: (35,) layout.ACTION_NAMES; state: (58,) layout.STATE_NAMES; images: camera -> (H, W, 3);
    contact_force: (2,) per hand [N]; assists: (2,) features.ASSIST_NAMES on/off.
    """
    import rerun as rr

    for cam, img in (images or {}).items():
        rec.log(f"cameras/{cam}", rr.Image(img))
    for p in layout.POINTS:
        for kind, vec, off in (("target", action, 0), ("measured", state, layout.STATE_POSES.start)):
            block = vec[layout.pose_slice(p, off)]
            R = rotations.rot6d_to_matrix(block[3:9], strict=False)
            rec.log(f"root/{kind}/{p}", rr.Transform3D(translation=block[:3], mat3x3=R))
    for i, hand in enumerate(layout.HANDS):
        rec.log(f"plots/compliance/{hand}", rr.Scalars(float(action[layout.ACTION_COMPLIANCE.start + i])))
        rec.log(f"plots/closure/{hand}", rr.Scalars(float(action[layout.ACTION_HANDS.start + i])))
        if contact_force is not None:
            rec.log(f"plots/contact_force/{hand}", rr.Scalars(float(contact_force[i])))
    for name in ("base.vx", "base.vy", "base.yaw_rate", "base.height"):
        rec.log(f"plots/base/{name.removeprefix('base.')}", rr.Scalars(float(action[layout.ACTION[name]][0])))
    if assists is not None:
        for i, a in enumerate(F.ASSIST_NAMES):
            rec.log(f"plots/assists/{a}", rr.Scalars(float(assists[i])))
