"""Shared helpers of the chip_vla.data tests (no tests here)."""

from __future__ import annotations

import hashlib
from pathlib import Path

from chip_vla import constants as C
from chip_vla import layout


def tree_hash(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def modality_mapping() -> dict:
    """Maps every CHIP field from the exported modality.json keys (not raw slices)."""
    m: dict = {"cameras": {"left": "video.left", "right": "video.right"}, "state": {}, "action": {},
               "contact_force": {"source": C.CONTACT_FORCE}, "success": {"source": C.EPISODE_SUCCESS, "reduce": "all"}}
    for group, fields in (("state", layout.STATE_FIELDS), ("action", layout.ACTION_FIELDS)):
        for f in fields:
            m[group][f.name] = {"source": f"{group}.{f.name.replace('.', '_')}"}
    return m
