"""The G1's visual meshes decimated once and cached on disk (software GL renders the heavy STLs slowly)."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np


def _cache_dir() -> Path:
    root = os.environ.get("CHIP_VLA_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "chip_vla")
    return Path(root)


def decimated_mesh_dir(src_dir: Path, max_faces: int) -> Path:
    """Decimate every STL in ``src_dir`` to <= ``max_faces`` faces once; cache as binary STL."""
    import trimesh

    key = hashlib.sha1(f"{src_dir.resolve()}:{max_faces}:v1".encode()).hexdigest()[:12]
    out = _cache_dir() / f"g1_meshes_{max_faces}_{key}"
    done = out / ".done"
    if done.exists():
        return out
    import fast_simplification

    tmp = out.with_name(out.name + f".tmp{os.getpid()}")
    tmp.mkdir(parents=True, exist_ok=True)
    for f in sorted(src_dir.iterdir()):
        if f.suffix.lower() != ".stl":
            continue
        mesh = trimesh.load(f, force="mesh")
        if len(mesh.faces) > max_faces:
            v, fc = fast_simplification.simplify(np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces),
                                                 target_reduction=1.0 - max_faces / len(mesh.faces))
            mesh = trimesh.Trimesh(v, fc, process=False)
        mesh.export(tmp / f.name, file_type="stl")
    (tmp / ".done").touch()
    try:
        tmp.rename(out)
    except OSError:  # another process won the race
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    return out
