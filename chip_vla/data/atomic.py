"""Crash-safe file output: whole folders appear at once, JSON files are replaced atomically.

A folder written with :func:`atomic_output_dir` is built under a hidden sibling
(``.<name>.tmp-<pid>-<rand>``, same file system) and renamed into place only when the body
of the ``with`` block finishes; on any exception the temporary folder is removed, so a failed
ingest/export never leaves a partial output behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from chip_vla.data.errors import OutputExistsError


def write_json_atomic(path: Path, obj: Any, *, indent: int | None = 2) -> None:
    """Write ``obj`` as JSON to ``path`` via a temp file + ``os.replace`` (readers never see half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(obj, f, indent=indent, allow_nan=False)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def check_output_free(out: Path, overwrite: bool) -> None:
    """Raise :class:`OutputExistsError` if ``out`` exists and is not an empty folder (unless overwrite)."""
    if out.exists() and not overwrite and (not out.is_dir() or any(out.iterdir())):
        raise OutputExistsError(out, "", "the output already exists",
                                "a new path (or pass overwrite=True / --overwrite to replace it)")


@contextlib.contextmanager
def atomic_output_dir(out: Path | str, *, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary folder that becomes ``out`` when the block succeeds.

    overwrite: replace an existing ``out`` (the old folder is removed only after the new one
        is complete).
    """
    out = Path(out).absolute()
    check_output_free(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-{os.getpid()}-", dir=out.parent))
    try:
        yield tmp
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.rename(out, old)
            os.rename(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
