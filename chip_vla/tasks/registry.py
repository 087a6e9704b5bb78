"""Task registry: ``chip_vla/tasks/specs/<id>.toml`` files (package data), read on demand. An unknown id lists the ids that exist."""

from __future__ import annotations

import dataclasses
import importlib.resources
import os
import tomllib
from pathlib import Path

from chip_vla.tasks.errors import TaskFileError, UnknownTaskError
from chip_vla.tasks.kind import UnknownKindError, get_kind, kind_ids, load_plugin
from chip_vla.tasks.schema import parse
from chip_vla.tasks.spec import TaskSpec

# shipped as package data (chip_vla/tasks/specs/*.toml), so a wheel or `pip install .` has the tasks too;
# CHIP_VLA_TASKS_DIR points the registry at another folder of task files
TASKS_DIR = Path(os.environ.get("CHIP_VLA_TASKS_DIR", str(importlib.resources.files("chip_vla.tasks") / "specs")))
SUFFIX = ".toml"


def task_ids(tasks_dir: str | Path | None = None) -> list[str]:
    """The ids of every task file in ``tasks_dir`` (default :data:`TASKS_DIR`), sorted."""
    d = Path(tasks_dir or TASKS_DIR)
    return sorted(p.stem for p in d.glob(f"*{SUFFIX}")) if d.is_dir() else []


def load_task(task_id: str, tasks_dir: str | Path | None = None) -> TaskSpec:
    """The spec of task ``task_id``; :class:`UnknownTaskError` lists the ids when there is no such file."""
    d = Path(tasks_dir or TASKS_DIR)
    path = d / f"{task_id}{SUFFIX}"
    if not path.is_file():
        ids = task_ids(d)
        raise UnknownTaskError(f"unknown task {task_id!r}; tasks are: {', '.join(ids) or '(none)'} "
                               f"(files {d}/*{SUFFIX})")
    return load_task_file(path)


def load_task_file(path: str | Path) -> TaskSpec:
    """Read and validate one task file (any name); errors name the file and the field."""
    path = Path(path)
    file = str(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise TaskFileError(file, "(syntax)", f"not valid TOML: {e}") from e
    except OSError as e:
        raise TaskFileError(file, "(file)", f"cannot be read: {e}") from e
    plugin = data.pop("plugin", None)
    if plugin is not None:
        if not isinstance(plugin, str):
            raise TaskFileError(file, "plugin", f"must be a module name string, got {plugin!r}")
        load_plugin(plugin, file)
    kind = data.get("kind")
    if kind is None:
        raise TaskFileError(file, "kind", f"missing (required); registered kinds are: {', '.join(kind_ids())}")
    try:
        task_kind = get_kind(kind) if isinstance(kind, str) else None
    except UnknownKindError:
        task_kind = None
    if task_kind is None:
        raise TaskFileError(file, "kind", f"{kind!r} is not a registered kind; registered kinds are: "
                            f"{', '.join(kind_ids())} (a kind outside chip_vla needs plugin = \"package.module\")")
    if "file" in data:
        raise TaskFileError(file, "file", "reserved (filled by the loader)")
    spec = parse(task_kind.spec_type, data, file)
    if spec.id != path.stem:
        raise TaskFileError(file, "id", f"{spec.id!r} differs from the file name {path.stem!r}")
    return dataclasses.replace(spec, file=file)
