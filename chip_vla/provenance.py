"""Provenance: what made a dataset, a checkpoint or an evaluation, so a number can be traced back.

A record (a JSON-ready dict, :func:`record`) holds

* ``git``: ``{"commit": <sha> | None, "dirty": bool | None}`` of the chip_vla source tree (tracked
  files only; ``None`` outside a git checkout or without git);
* ``constraints_sha256``: SHA-256 of the repository's ``constraints.txt`` (the pins the venv was
  built from), or None when the file is absent (an installed wheel);
* ``datasets``: ``{path: fingerprint}`` of the datasets it came from (:func:`dataset_fingerprint`);
* ``assists``: the sim shortcuts that were on, as the caller states them;
* ``chip_vla_version`` and the UTC time.

Standard library only (contract layer): every package may call it.
"""

from __future__ import annotations

import datetime as _dt
import functools
import hashlib
import json
import subprocess
from collections.abc import Iterable
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parent.parent
FORMAT = 1


@functools.lru_cache(maxsize=4)
def git_state(repo: Path = REPO_ROOT) -> dict[str, Any]:
    """``{"commit", "dirty"}`` of the git checkout at ``repo`` (None values when unknown)."""
    def git(*args: str) -> str | None:
        try:
            r = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return r.stdout if r.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "dirty": None}
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit.strip(), "dirty": None if status is None else bool(status.strip())}


def file_sha256(path: Path) -> str | None:
    """SHA-256 of a file's bytes, or None if it does not exist."""
    path = Path(path)
    if not path.is_file():
        return None
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def constraints_hash(repo: Path = REPO_ROOT) -> str | None:
    return file_sha256(Path(repo) / "constraints.txt")


def dataset_fingerprint(root: Path | str) -> str:
    """SHA-256 over a dataset's metadata and table files (contents) and its videos (names and sizes).

    Equal for a byte-identical copy anywhere; changes when an episode, a value or the metadata does.
    Videos are hashed by size only (they are large and a value change shows in the tables).
    """
    root = Path(root)
    h = hashlib.sha256()
    for p in sorted(q for q in root.rglob("*") if q.is_file()):
        rel = p.relative_to(root).as_posix()
        if rel.startswith(".") or "/." in rel or rel == ".chip_vla_output":
            continue
        h.update(rel.encode() + b"\0")
        if p.suffix in (".json", ".jsonl", ".parquet"):
            h.update(bytes.fromhex(file_sha256(p) or ""))
        else:
            h.update(str(p.stat().st_size).encode())
    return h.hexdigest()


def record(datasets: Iterable[Path | str] = (), assists: dict[str, Any] | None = None,
           **extra: Any) -> dict[str, Any]:
    """A provenance record (module doc); ``extra`` keys are added as they are (JSON-ready values)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        ver = version("chip_vla")
    except PackageNotFoundError:
        ver = None
    out: dict[str, Any] = {
        "format": FORMAT,
        "git": dict(git_state()),
        "constraints_sha256": constraints_hash(),
        "chip_vla_version": ver,
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "datasets": {str(Path(d).absolute()): dataset_fingerprint(d) for d in datasets},
        "assists": dict(assists) if assists is not None else None,
    }
    out.update(extra)
    json.dumps(out)  # JSON-ready, or TypeError here rather than at write time
    return out


__all__ = ["constraints_hash", "dataset_fingerprint", "file_sha256", "git_state", "record"]
