"""Crash-safe output: whole folders appear at once, JSON files are replaced atomically, and
``--overwrite`` replaces only a folder chip_vla wrote.

Every output folder chip_vla writes (dataset, export, run, evaluation) carries a marker file,
:data:`MARKER` (``.chip_vla_output``: JSON ``{"kind": ..., "format": 1}``); a chip_vla dataset
is also recognised by its ``meta/chip_vla.json``. :func:`check_output_free` refuses a
non-empty ``out`` unless ``overwrite``, and with ``overwrite`` still refuses, untouched, any
folder without the marker, naming what it holds.

:func:`atomic_output_dir` builds the new output under a hidden sibling
(``.<name>.tmp-<pid>-<rand>``, same file system) and moves it into place only when the body
of the ``with`` block finishes: on Linux by one ``renameat2(RENAME_EXCHANGE)`` (the old and
new folders swap atomically), elsewhere by two renames (old → ``.<name>.old-<pid>``, new →
``out``; a crash between them is undone by the next call, :func:`recover_interrupted`). On any
exception, or a kill, the previous output stays where it was, readable.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from chip_vla.data.errors import OutputExistsError

MARKER = ".chip_vla_output"
MARKER_FORMAT = 1
#: Files that mark a folder chip_vla wrote before :data:`MARKER` existed (dataset sidecar).
LEGACY_MARKERS = ("meta/chip_vla.json",)
_RENAME_EXCHANGE = 2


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


def write_marker(folder: Path | str, kind: str) -> None:
    """Mark ``folder`` as a chip_vla output of ``kind`` ("dataset", "export", "run", "eval", ...)."""
    write_json_atomic(Path(folder) / MARKER, {"kind": kind, "format": MARKER_FORMAT})


def is_chip_vla_output(folder: Path) -> bool:
    """Whether ``folder`` carries chip_vla's marker (or a legacy one)."""
    return any((folder / m).is_file() for m in (MARKER, *LEGACY_MARKERS))


def describe_folder(folder: Path, limit: int = 4) -> str:
    """What ``folder`` holds, in a few words: ``3 entries (a.csv, notes.txt, photos/)``."""
    try:
        entries = sorted(folder.iterdir(), key=lambda p: p.name)
    except OSError as e:
        return f"an unreadable folder ({e.strerror})"
    names = [p.name + ("/" if p.is_dir() else "") for p in entries[:limit]]
    more = f", … {len(entries) - limit} more" if len(entries) > limit else ""
    return f"{len(entries)} entr{'y' if len(entries) == 1 else 'ies'} ({', '.join(names)}{more})"


def check_output_free(out: Path, overwrite: bool) -> None:
    """Raise :class:`OutputExistsError` unless ``out`` is absent, an empty folder, or (with ``overwrite``)
    a folder chip_vla wrote. Nothing is changed either way."""
    out = Path(out)
    if not out.exists() and not out.is_symlink():
        return
    if out.is_dir() and not out.is_symlink() and {p.name for p in out.iterdir()} <= {MARKER}:
        return  # empty, or only the marker of a job that failed before writing anything
    if not out.is_dir() or out.is_symlink():
        raise OutputExistsError(out, "", "exists and is not a folder (nothing was changed)",
                                "a new path for the output folder")
    if not overwrite:
        raise OutputExistsError(out, "", f"already exists and holds {describe_folder(out)}",
                                "a new path, or --overwrite to replace a folder chip_vla wrote")
    if not is_chip_vla_output(out):
        raise OutputExistsError(out, "", f"is not a chip_vla output (no {MARKER}): it holds {describe_folder(out)}; "
                                "nothing was changed", "a new path; --overwrite replaces only folders chip_vla wrote")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def recover_interrupted(out: Path) -> list[str]:
    """Undo what a killed :func:`atomic_output_dir` left beside ``out``; returns what was done.

    A ``.<name>.old-<pid>`` sibling with ``out`` missing is the previous output of an overwrite
    killed between its two renames: it is moved back. Temporary siblings of processes no
    longer alive are removed.
    """
    done: list[str] = []
    parent = out.parent
    if not parent.is_dir():
        return done
    for p in sorted(parent.glob(f".{out.name}.old-*")):
        if not out.exists():
            os.rename(p, out)
            done.append(f"restored {out} from {p.name}")
        else:
            shutil.rmtree(p, ignore_errors=True)
            done.append(f"removed {p.name}")
    for p in parent.glob(f".{out.name}.tmp-*"):
        try:
            pid = int(p.name.removeprefix(f".{out.name}.tmp-").split("-")[0])
        except ValueError:
            continue
        if pid != os.getpid() and not _pid_alive(pid):
            shutil.rmtree(p, ignore_errors=True)
            done.append(f"removed {p.name}")
    return done


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths with Linux ``renameat2(RENAME_EXCHANGE)``; False where unsupported."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    rc = fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def replace_dir(new: Path, out: Path) -> None:
    """Move the complete folder ``new`` to ``out``, replacing an existing ``out`` as atomically as the OS allows."""
    if not out.exists():
        os.rename(new, out)
        return
    if _exchange(new, out):  # ``new`` now holds the previous output
        shutil.rmtree(new, ignore_errors=True)
        return
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    os.rename(out, old)
    os.rename(new, out)
    shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def atomic_output_dir(out: Path | str, *, overwrite: bool = False, kind: str = "dataset") -> Iterator[Path]:
    """Yield a temporary folder that becomes ``out`` (marked as chip_vla's ``kind``) when the block succeeds.

    overwrite: replace an existing ``out`` that chip_vla wrote (the old folder stays in place
        until the new one is complete; any other folder is refused untouched).
    """
    out = Path(out).absolute()
    recover_interrupted(out)
    check_output_free(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-{os.getpid()}-", dir=out.parent))
    try:
        yield tmp
        write_marker(tmp, kind)
        check_output_free(out, overwrite)  # again: something may have appeared at ``out`` meanwhile
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextlib.contextmanager
def output_dir(out: Path | str, *, overwrite: bool = False, kind: str = "run") -> Iterator[Path]:
    """Where a long job (fine-tune, evaluation) writes ``--out``; yields the folder to write into.

    A new or empty ``out`` is created, marked and written in place (a killed job can resume
    there). An existing chip_vla output with ``overwrite``: the job writes a hidden sibling
    that replaces ``out`` only when the block finishes (:func:`atomic_output_dir`), so a kill
    leaves the previous output readable. Anything else is refused untouched.
    """
    out = Path(out).absolute()
    recover_interrupted(out)
    if overwrite and out.is_dir() and any(out.iterdir()):
        with atomic_output_dir(out, overwrite=True, kind=kind) as tmp:
            yield tmp
        return
    check_output_free(out, overwrite=False)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    write_marker(out, kind)
    try:
        yield out
    except BaseException:
        if {p.name for p in out.iterdir()} <= {MARKER}:  # failed before writing anything: leave no trace
            (out / MARKER).unlink(missing_ok=True)
            if created:
                with contextlib.suppress(OSError):
                    out.rmdir()
        raise


__all__ = ["MARKER", "output_dir", "atomic_output_dir", "check_output_free", "describe_folder", "is_chip_vla_output",
           "recover_interrupted", "replace_dir", "write_json_atomic", "write_marker"]
