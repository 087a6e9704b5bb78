"""What a mapping is checked against before a source dataset is loaded: its ``meta/info.json`` schema."""

from __future__ import annotations

from pathlib import Path

from chip_vla.data.lerobot_v21 import load_modality_file
from chip_vla.data.reader import DatasetReader


class DatasetSchema(DatasetReader):
    """A dataset's ``meta/info.json`` (and, for LeRobot v2.x, ``meta/modality.json``) without its episodes.

    What a mapping is checked against before the source is loaded (:func:`read_schema`): the
    features, their shapes and names, the video keys and the modality keys, from two small
    JSON files, so a bad mapping is refused in milliseconds instead of after LeRobot has read
    the episode table.
    """

    format = "schema"

    def __init__(self, root: Path | str) -> None:
        super().__init__(root)
        self.modality_info = None
        if str(self.info["codebase_version"]).startswith("v2"):
            self.modality, self.modality_info = load_modality_file(self.root, self.features)


def read_schema(root: Path | str) -> DatasetSchema:
    """The schema of the dataset at ``root`` (see :class:`DatasetSchema`); reads no episode."""
    return DatasetSchema(root)


__all__ = ["DatasetSchema", "read_schema"]
