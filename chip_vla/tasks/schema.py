"""Typed reading of task files: dataclass schemas filled from TOML tables, one clear error per problem.

:func:`parse` walks a frozen dataclass's fields and the matching table of a task file. Every
problem raises :class:`~chip_vla.tasks.errors.TaskFileError` naming the file and the dotted field
(``scene.box_mass_kg``): a missing field, a wrong type, an empty range (``min > max``), a value
outside its allowed interval, an unknown key (a typo must not be silently ignored).

Field kinds: ``float`` (ints accepted), ``int``, ``bool``, ``str``, :class:`Range` (``[min, max]``),
``tuple[float, ...]`` (fixed length from the default or ``metadata={"len": n}``), a nested dataclass
(a sub-table). ``metadata={"choices": (...)}`` restricts a string; ``{"min": a, "max": b}`` bounds
a number or both ends of a range.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from chip_vla.tasks.errors import TaskFileError


@dataclass(frozen=True)
class Range:
    """A closed interval ``[lo, hi]`` sampled uniformly; ``lo == hi`` is a fixed value."""

    lo: float
    hi: float

    def sample(self, rng: np.random.Generator) -> float:
        return float(self.lo) if self.lo == self.hi else float(rng.uniform(self.lo, self.hi))

    def sample_int(self, rng: np.random.Generator) -> int:
        return int(rng.integers(int(self.lo), int(self.hi) + 1))

    def contains(self, v: float) -> bool:
        return self.lo <= v <= self.hi


def _type_name(v: Any) -> str:
    return {bool: "bool", int: "int", float: "float", str: "string", list: "array", dict: "table"}.get(
        type(v), type(v).__name__)


def _number(v: Any, file: str, name: str, want_int: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (want_int and not isinstance(v, int)):
        raise TaskFileError(file, name, f"expected {'an int' if want_int else 'a number'}, got {_type_name(v)} "
                            f"{v!r}")
    if not np.isfinite(v):
        raise TaskFileError(file, name, f"expected a finite number, got {v!r}")
    return int(v) if want_int else float(v)


def _bounds(v: float, meta: typing.Mapping, file: str, name: str) -> None:
    lo, hi = meta.get("min"), meta.get("max")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise TaskFileError(file, name, f"value {v!r} is outside the allowed interval [{lo}, {hi}]")


def parse(cls: type, data: Any, file: str, prefix: str = "") -> Any:
    """Build dataclass ``cls`` from the table ``data`` of ``file``; ``prefix`` is the dotted path."""
    if not isinstance(data, dict):
        raise TaskFileError(file, prefix or "(top level)", f"expected a table, got {_type_name(data)}")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise TaskFileError(file, f"{prefix}{unknown[0]}", f"unknown key; keys of this table are: "
                            f"{', '.join(sorted(known))}")
    kwargs = {}
    for f in fields(cls):
        name = f"{prefix}{f.name}"
        has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        if f.name not in data:
            if has_default:
                continue
            raise TaskFileError(file, name, "missing (required)")
        kwargs[f.name] = _value(hints[f.name], f, data[f.name], file, name)
    try:
        return cls(**kwargs)
    except ValueError as e:  # __post_init__ cross-field checks
        raise TaskFileError(file, prefix.rstrip(".") or "(top level)", str(e)) from e


def _value(tp: Any, f: dataclasses.Field, v: Any, file: str, name: str) -> Any:
    meta = f.metadata
    if dataclasses.is_dataclass(tp) and tp is not Range:
        return parse(tp, v, file, name + ".")
    if tp is Range:
        if not isinstance(v, list) or len(v) != 2:
            raise TaskFileError(file, name, f"expected a range [min, max], got {_type_name(v)} {v!r}")
        want_int = bool(meta.get("int"))
        lo = _number(v[0], file, name, want_int)
        hi = _number(v[1], file, name, want_int)
        if lo > hi:
            raise TaskFileError(file, name, f"empty range: min {lo!r} > max {hi!r}")
        _bounds(lo, meta, file, name)
        _bounds(hi, meta, file, name)
        return Range(lo, hi)
    if tp is bool:
        if not isinstance(v, bool):
            raise TaskFileError(file, name, f"expected true/false, got {_type_name(v)} {v!r}")
        return v
    if tp is int:
        out = _number(v, file, name, want_int=True)
        _bounds(out, meta, file, name)
        return out
    if tp is float:
        out = _number(v, file, name)
        _bounds(out, meta, file, name)
        return out
    if tp is str:
        if not isinstance(v, str):
            raise TaskFileError(file, name, f"expected a string, got {_type_name(v)} {v!r}")
        choices = meta.get("choices")
        if choices and v not in choices:
            raise TaskFileError(file, name, f"{v!r} is not one of: {', '.join(choices)}")
        return v
    if typing.get_origin(tp) is tuple:
        n = meta.get("len")
        if n is None and f.default is not dataclasses.MISSING:
            n = len(f.default)
        if not isinstance(v, list) or (n is not None and len(v) != n):
            raise TaskFileError(file, name, f"expected an array of {n} numbers, got {_type_name(v)} {v!r}")
        out = tuple(_number(x, file, f"{name}[{i}]") for i, x in enumerate(v))
        for i, x in enumerate(out):
            _bounds(x, meta, file, f"{name}[{i}]")
        return out
    raise TypeError(f"schema field {name} has an unsupported type {tp!r}")  # a bug in the schema, not the file
