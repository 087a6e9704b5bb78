"""Mapping files: how a foreign dataset's features become CHIP's state (58) and action (35).

A mapping is YAML (reference and example in docs/data.md)::

    cameras: {left: observation.images.ego_left, right: observation.images.ego_right}
    fill_unmapped: error            # or "neutral": zeros, identity rotations
    instruction: null               # override the episodes' task strings
    success: true                   # or {source: next.success, reduce: any | all | last}
    state:
      joints:      {source: observation.state, slice: [0, 29]}
      head.pos:    {source: state.head_pos}                  # a modality.json key
      head.rot6d:  {source: state.head_quat, rotation: quaternion, quat_order: wxyz}
    action:
      right_wrist.pos:  {source: action, slice: [0, 3], scale: 0.001}     # mm -> m
      right.compliance: {source: action, index: 7, convert: stiffness_to_compliance, clip: [0, 0.05]}
      right.hand:       {source: action, index: 8, convert: gripper_width, open: 0.08, closed: 0.0}
      base.vx:          {constant: 0.0}
    contact_force: {source: observation.force, slice: [0, 2]}   # optional, [N]

Targets are the field names of :mod:`chip_vla.layout` (``STATE_FIELDS`` / ``ACTION_FIELDS``).
A source is a parquet column (a feature of ``meta/info.json``) or a ``state.<key>`` /
``action.<key>`` entry of ``meta/modality.json``; ``slice`` / ``index`` / ``indices`` /
``names`` pick elements of it (relative to the modality entry). Rotation targets (``*.rot6d``)
convert from ``rotation``: quaternion (``quat_order`` wxyz | xyzw), axis_angle, rotation_6d
(``rot6d_layout`` rows | columns), matrix (``matrix_order`` row_major | column_major) or
euler_angles_<rpy order> (pytorch3d/GR00T: R = R_a0 R_a1 R_a2); the result is rot6d = first two
rows of R. Points are reordered simply by mapping each target to the source slice it comes from.
Scalars: ``x' = scale · x + offset``, then ``convert`` (``stiffness_to_compliance``: c = 1/k,
k in N/m; ``gripper_width``: closure = (open − w)/(open − closed)), then ``clip: [lo, hi]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chip_vla import constants as C
from chip_vla import layout, rotations
from chip_vla.data.errors import FormatError, MappingError, MissingFileError, RangeError, RotationTypeError
from chip_vla.data.modality import EULER_ORDERS, ROTATION_DIMS, ROTATION_TYPES
from chip_vla.data.reader import DatasetReader
from chip_vla.data.validate import frame_label

_TARGETS = {"state": {f.name: f for f in layout.STATE_FIELDS}, "action": {f.name: f for f in layout.ACTION_FIELDS}}
_SPEC_KEYS = {"source", "slice", "index", "indices", "names", "constant", "rotation", "quat_order", "rot6d_layout",
              "matrix_order", "scale", "offset", "convert", "open", "closed", "clip"}
CONVERTERS = ("stiffness_to_compliance", "gripper_width")
_TOP_KEYS = {"version", "cameras", "fill_unmapped", "instruction", "success", "state", "action", "contact_force"}


def _euler_to_matrix(a: np.ndarray, order: str) -> np.ndarray:
    """pytorch3d ``euler_angles_to_matrix`` with GR00T's letters (r->X, p->Y, y->Z): R = R_0 R_1 R_2."""
    R = np.broadcast_to(np.eye(3), (*a.shape[:-1], 3, 3)).copy()
    for k, letter in enumerate(order):
        c, s = np.cos(a[..., k]), np.sin(a[..., k])
        o, z = np.ones_like(c), np.zeros_like(c)
        if letter == "r":
            M = np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)
        elif letter == "p":
            M = np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)
        else:
            M = np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)
        R = R @ M
    return R


def to_rot6d(x: np.ndarray, rotation: str, quat_order: str = "wxyz", rot6d_layout: str = "rows",
             matrix_order: str = "row_major") -> np.ndarray:
    """(T, k) rotations in ``rotation`` -> (T, 6) first two rows of R."""
    if rotation == "quaternion":
        q = x if quat_order == "wxyz" else x[:, [3, 0, 1, 2]]
        R = rotations.quat_to_matrix(q)
    elif rotation == "axis_angle":
        R = rotations.axis_angle_to_matrix(x)
    elif rotation == "rotation_6d":
        if rot6d_layout == "rows":
            R = rotations.rot6d_to_matrix(x)
        else:  # first two columns: transpose of the rows case
            R = np.swapaxes(rotations.rot6d_to_matrix(x), -1, -2)
    elif rotation == "matrix":
        R = x.reshape(-1, 3, 3)
        if matrix_order == "column_major":
            R = np.swapaxes(R, -1, -2)
    elif rotation.startswith("euler_angles_"):
        R = _euler_to_matrix(x, rotation.removeprefix("euler_angles_"))
    else:  # parse() rejects these; kept for direct callers
        raise ValueError(f"unknown rotation {rotation!r}")
    return rotations.matrix_to_rot6d(R)


@dataclass(frozen=True)
class FieldSpec:
    """One target of the mapping, resolved against a source dataset."""

    group: str  # "state" | "action" | "contact_force"
    target: str
    width: int  # output width
    column: str | None = None
    indices: np.ndarray | None = None
    constant: np.ndarray | None = None
    rotation: str | None = None
    opts: dict[str, Any] = field(default_factory=dict)

    def apply(self, cols: dict[str, np.ndarray], n: int, file: Path, episode: int | None = None) -> np.ndarray:
        """(n, width) values of this target for one episode (``episode`` names it in errors)."""
        if self.constant is not None:
            return np.broadcast_to(self.constant, (n, self.width)).astype(np.float64)
        x = cols[self.column].reshape(n, -1)[:, self.indices].astype(np.float64)  # type: ignore[index]
        if self.rotation is not None:
            try:
                return to_rot6d(x, self.rotation, self.opts.get("quat_order", "wxyz"),
                                self.opts.get("rot6d_layout", "rows"), self.opts.get("matrix_order", "row_major"))
            except rotations.RotationError as e:
                at = "" if episode is None else f" in episode {episode}"
                raise RangeError(file, self.column or "", f"cannot decode {self.rotation} for {self.target}{at} ({e})",
                                 f"valid {self.rotation} rotations") from None
        x = x * np.asarray(self.opts.get("scale", 1.0)) + np.asarray(self.opts.get("offset", 0.0))
        conv = self.opts.get("convert")
        if conv == "stiffness_to_compliance":
            if np.any(x <= 0):
                r = int(np.argwhere(x <= 0)[0][0])
                raise RangeError(file, self.column or "", f"stiffness {x[r].tolist()} at {frame_label(r, episode)} (for {self.target})",
                                 "a stiffness k > 0 N/m (inf = stiff)")
            x = 1.0 / x
        elif conv == "gripper_width":
            o, c = float(self.opts["open"]), float(self.opts["closed"])
            x = (o - x) / (o - c)
        if "clip" in self.opts:
            lo, hi = self.opts["clip"]
            x = np.clip(x, lo, hi)
        return x


@dataclass(frozen=True)
class ResolvedMapping:
    """A mapping checked against one source dataset; :meth:`apply` turns its columns into CHIP arrays."""

    file: str
    fields: tuple[FieldSpec, ...]
    cameras: dict[str, str]  # "left"/"right" -> source video key
    instruction: str | None
    success: bool | tuple[str, str]  # constant or (column, reduce)
    filled: tuple[str, ...]  # targets filled with neutral values

    @property
    def columns(self) -> list[str]:
        cols = {f.column for f in self.fields if f.column is not None}
        if isinstance(self.success, tuple):
            cols.add(self.success[0])
        return sorted(cols)

    def apply(self, cols: dict[str, np.ndarray], n: int, file: Path,
              episode: int | None = None) -> dict[str, np.ndarray | bool]:
        out: dict[str, Any] = {C.OBS_STATE: np.zeros((n, layout.STATE_DIM)), C.ACTION: np.zeros((n, layout.ACTION_DIM)),
                               C.CONTACT_FORCE: np.zeros((n, 2))}
        for f in self.fields:
            key = {"state": C.OBS_STATE, "action": C.ACTION, "contact_force": C.CONTACT_FORCE}[f.group]
            if f.group == "contact_force":
                out[key][:] = f.apply(cols, n, file, episode)
            else:
                out[key][:, _TARGETS[f.group][f.target].slice] = f.apply(cols, n, file, episode)
        if isinstance(self.success, tuple):
            col, reduce = self.success
            v = np.asarray(cols[col]).reshape(n, -1).astype(bool).any(axis=1)
            out["success"] = bool(v.any() if reduce == "any" else v.all() if reduce == "all" else v[-1])
        else:
            out["success"] = bool(self.success)
        return out


def _neutral(target: str, width: int) -> np.ndarray:
    if target.endswith(".rot6d"):
        return rotations.matrix_to_rot6d(np.eye(3))
    return np.zeros(width)


class _Parser:
    def __init__(self, raw: dict[str, Any], file: str, reader: DatasetReader) -> None:
        self.raw, self.file, self.r = raw, file, reader
        self.modality = getattr(reader, "modality_info", None)

    def err(self, field: str, problem: str, expected: str) -> MappingError:
        return MappingError(self.file, field, problem, expected)

    def source(self, spec: dict[str, Any], where: str) -> tuple[str, np.ndarray, str | None]:
        """(column, element indices, modality rotation type) of a spec's source + selection."""
        src = spec["source"]
        default_rt = None
        if isinstance(src, str) and src in self.r.features:
            column, base = src, np.arange(self.r.feature_width(src))
            names = self.r.features[src].get("names")
        elif isinstance(src, str) and self.modality is not None and src in self.modality.fields:
            mf = self.modality.fields[src]
            column, base, default_rt = mf.column, np.arange(mf.start, mf.end), mf.rotation_type
            names = None
        else:
            mod_keys = sorted(self.modality.fields) if self.modality is not None else []
            raise self.err(f"{where}.source", f"names {src!r}, which is not a feature of {self.r.info_path}"
                           + (" nor a key of meta/modality.json" if self.modality is not None else ""),
                           f"one of: {', '.join(sorted(self.r.features) + mod_keys)}")
        sel = [k for k in ("slice", "index", "indices", "names") if k in spec]
        if len(sel) > 1:
            raise self.err(where, f"has {sel}", "at most one of slice / index / indices / names")
        try:
            if "slice" in spec:
                a, b = spec["slice"]
                idx = base[int(a):int(b)]
                if len(idx) != int(b) - int(a):
                    raise IndexError
            elif "index" in spec:
                idx = base[[int(spec["index"])]]
            elif "indices" in spec:
                idx = base[[int(i) for i in spec["indices"]]]
            elif "names" in spec:
                if not isinstance(names, list):
                    raise self.err(f"{where}.names", f"{column!r} has no element names in info.json",
                                   "slice / index / indices instead")
                missing = [n for n in spec["names"] if n not in names]
                if missing:
                    raise self.err(f"{where}.names", f"{missing} not among the names of {column!r}",
                                   f"names from {names[:8]}{' ...' if len(names) > 8 else ''}")
                idx = base[[names.index(n) for n in spec["names"]]]
            else:
                idx = base
        except (IndexError, TypeError, ValueError):
            raise self.err(where, f"selection {({k: spec[k] for k in sel})} is out of range or malformed",
                           f"elements within the {len(base)} values of {src!r}") from None
        return column, np.asarray(idx), default_rt

    def field_spec(self, group: str, target: str, spec: Any, width: int) -> FieldSpec:
        where = f"{group}.{target}"
        if isinstance(spec, int | float | list):
            spec = {"constant": spec}
        if not isinstance(spec, dict):
            raise self.err(where, f"is {spec!r}", "a mapping like {source: ..., slice: [a, b]} or {constant: v}")
        unknown = set(spec) - _SPEC_KEYS
        if unknown:
            raise self.err(where, f"unknown keys {sorted(unknown)}", f"keys among {', '.join(sorted(_SPEC_KEYS))}")
        if "constant" in spec:
            try:
                c = np.asarray(spec["constant"], dtype=np.float64).reshape(-1)
            except (TypeError, ValueError):
                raise self.err(f"{where}.constant", f"is {spec['constant']!r}", "a number or a list of numbers") from None
            if c.size == 1:
                c = np.full(width, c[0])
            if c.size != width:
                raise self.err(f"{where}.constant", f"has {c.size} values", f"{width} values for {target}")
            return FieldSpec(group, target, width, constant=c)
        if "source" not in spec:
            raise self.err(where, "has neither 'source' nor 'constant'", "one of them")
        column, idx, default_rt = self.source(spec, where)
        rotation = None
        if target.endswith(".rot6d"):
            rotation = spec.get("rotation", default_rt or "rotation_6d")
            if not isinstance(rotation, str) or rotation not in ROTATION_DIMS:
                raise RotationTypeError(self.file, f"{where}.rotation", f"unknown rotation type {rotation!r}",
                                        f"one of {', '.join(ROTATION_TYPES)}")
            need = ROTATION_DIMS[rotation]
            for k, allowed in (("quat_order", ("wxyz", "xyzw")), ("rot6d_layout", ("rows", "columns")),
                               ("matrix_order", ("row_major", "column_major"))):
                if k in spec and spec[k] not in allowed:
                    raise self.err(f"{where}.{k}", f"is {spec[k]!r}", f"one of {', '.join(allowed)}")
        else:
            if "rotation" in spec:
                raise self.err(f"{where}.rotation", "given for a non-rotation target", "rotation only on *.rot6d targets")
            need = width
        if len(idx) != need:
            raise self.err(where, f"selects {len(idx)} values of {spec['source']!r}",
                           f"{need} values for {target}" + (f" as {rotation}" if rotation else ""))
        for k in ("scale", "offset", "open", "closed"):
            if k in spec and (isinstance(spec[k], bool) or not isinstance(spec[k], int | float)):
                raise self.err(f"{where}.{k}", f"is {spec[k]!r}", "a number")
        conv = spec.get("convert")
        if conv is not None and (not isinstance(conv, str) or conv not in CONVERTERS):
            raise self.err(f"{where}.convert", f"unknown converter {conv!r}", f"one of {', '.join(CONVERTERS)}")
        if conv == "gripper_width":
            if "open" not in spec or "closed" not in spec or float(spec["open"]) == float(spec["closed"]):
                raise self.err(f"{where}.convert", "gripper_width needs distinct 'open' and 'closed' widths",
                               "open: <width when open>, closed: <width when closed>")
        if "clip" in spec and (not isinstance(spec["clip"], list) or len(spec["clip"]) != 2
                               or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in spec["clip"])):
            raise self.err(f"{where}.clip", f"is {spec['clip']!r}", "[lo, hi]")
        opts = {k: spec[k] for k in ("quat_order", "rot6d_layout", "matrix_order", "scale", "offset", "convert",
                                     "open", "closed", "clip") if k in spec}
        return FieldSpec(group, target, width, column=column, indices=idx, rotation=rotation, opts=opts)

    def resolve(self) -> ResolvedMapping:
        raw = self.raw
        unknown = set(raw) - _TOP_KEYS
        if unknown:
            raise self.err("", f"unknown top-level keys {sorted(unknown)}", f"keys among {', '.join(sorted(_TOP_KEYS))}")
        fill = raw.get("fill_unmapped", "error")
        if fill not in ("error", "neutral"):
            raise self.err("fill_unmapped", f"is {fill!r}", "'error' or 'neutral'")
        fields: list[FieldSpec] = []
        filled: list[str] = []
        for group in ("state", "action"):
            section = raw.get(group) or {}
            if not isinstance(section, dict):
                raise self.err(group, f"is {type(section).__name__}", "a mapping of target field -> source spec")
            for target in section:
                if target not in _TARGETS[group]:
                    raise self.err(f"{group}.{target}", "is not a CHIP field",
                                   f"one of {', '.join(_TARGETS[group])} (chip_vla.layout)")
            for target, f in _TARGETS[group].items():
                if target in section:
                    fields.append(self.field_spec(group, target, section[target], f.size))
                elif fill == "neutral":
                    fields.append(FieldSpec(group, target, f.size, constant=_neutral(target, f.size)))
                    filled.append(f"{group}.{target}")
                else:
                    raise self.err(f"{group}.{target}", "is not mapped",
                                   "every CHIP field mapped (or a constant), or fill_unmapped: neutral")
        if raw.get("contact_force") is not None:
            fields.append(self.field_spec("contact_force", "contact_force", raw["contact_force"], 2))
        cams = raw.get("cameras") or {}
        if not isinstance(cams, dict) or not all(isinstance(v, str) for v in cams.values()):
            raise self.err("cameras", f"is {cams!r}", "{left: <video key>, right: <video key>}")
        if set(cams) != {"left", "right"}:
            raise self.err("cameras", f"names {sorted(cams)}", "both 'left' and 'right' (source video keys)")
        cameras: dict[str, str] = {}
        mod_video = self.modality.video if self.modality is not None else {}
        for cam, key in cams.items():
            key = mod_video.get(str(key).removeprefix("video."), key) if key not in self.r.features else key
            if key not in self.r.video_keys:
                raise self.err(f"cameras.{cam}", f"names {cams[cam]!r}, not a video feature of {self.r.info_path}",
                               f"one of {', '.join(self.r.video_keys) or '(no video features)'}")
            cameras[cam] = key
        success = raw.get("success", True)
        if isinstance(success, dict):
            col = success.get("source")
            reduce = success.get("reduce", "any")
            if not isinstance(col, str) or col not in self.r.features:
                raise self.err("success.source", f"names {col!r}, not a feature of {self.r.info_path}",
                               f"one of {', '.join(sorted(self.r.features))}")
            if not isinstance(reduce, str) or reduce not in ("any", "all", "last"):
                raise self.err("success.reduce", f"is {reduce!r}", "any, all or last")
            success = (col, reduce)
        elif not isinstance(success, bool):
            raise self.err("success", f"is {success!r}", "true/false or {source: column, reduce: any|all|last}")
        instr = raw.get("instruction")
        return ResolvedMapping(self.file, tuple(fields), cameras, str(instr) if instr else None, success, tuple(filled))


def load_mapping_file(path: Path | str) -> dict[str, Any]:
    import yaml

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "", "mapping file not found", "a YAML mapping file (docs/data.md)")
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        raise FormatError(path, "", f"invalid YAML ({' '.join(str(e).split())})", "a YAML mapping") from None
    if not isinstance(raw, dict):
        raise FormatError(path, "", f"top level is {type(raw).__name__}", "a YAML mapping of keys")
    return raw


def resolve_mapping(raw: dict[str, Any], reader: DatasetReader, file: str = "<mapping>") -> ResolvedMapping:
    """Check a parsed mapping against ``reader``'s dataset (features, modality.json, shapes).

    Every malformed mapping is a :class:`MappingError` (or another ``DataError``); a value of a type
    the checks above did not foresee is still refused as one, never as a raw TypeError.
    """
    try:
        return _Parser(raw, file, reader).resolve()
    except (TypeError, ValueError, AttributeError, KeyError, IndexError) as e:
        raise MappingError(file, "", f"malformed mapping ({type(e).__name__}: {' '.join(str(e).split())})",
                           "the mapping language of docs/data.md") from None


def identity_mapping(reader: DatasetReader) -> dict[str, Any]:
    """The mapping of a dataset already in CHIP layout (chip_vla datasets, exported or not)."""
    raw: dict[str, Any] = {"cameras": {"left": C.OBS_IMAGE_LEFT, "right": C.OBS_IMAGE_RIGHT}, "state": {}, "action": {}}
    for group, col in (("state", C.OBS_STATE), ("action", C.ACTION)):
        for f in _TARGETS[group].values():
            raw[group][f.name] = {"source": col, "slice": [f.start, f.stop]}
    if C.CONTACT_FORCE in reader.features:
        raw["contact_force"] = {"source": C.CONTACT_FORCE}
    if C.EPISODE_SUCCESS in reader.features:
        raw["success"] = {"source": C.EPISODE_SUCCESS, "reduce": "all"}
    return raw


__all__ = ["CONVERTERS", "EULER_ORDERS", "FieldSpec", "ResolvedMapping", "identity_mapping", "load_mapping_file",
           "resolve_mapping", "to_rot6d"]
