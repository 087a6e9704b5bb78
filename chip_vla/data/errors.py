"""Errors of the data layer: one root, one small subclass per kind of bad input.

Every message names the file, the field, and what was expected, e.g.::

    data/chunk-000/episode_000003.parquet: field 'action' row 17 col 27 (left.compliance) = 0.31;
    expected a compliance 1/k in [0, 0.05] m/N

Catch :class:`DataError` to handle them all.
"""

from __future__ import annotations

from pathlib import Path

from chip_vla.errors import ChipVlaError


class DataError(ChipVlaError):
    """Root of all chip_vla.data errors.

    file: the file (or folder) that holds the bad input.
    field: the feature / column / key inside it ('' when the file itself is the problem).
    expected: what a valid input looks like.
    """

    def __init__(self, file: str | Path, field: str, problem: str, expected: str) -> None:
        self.file = str(file)
        self.field = field
        self.problem = problem
        self.expected = expected
        where = f"{self.file}: field {field!r}" if field else self.file
        super().__init__(f"{where}: {problem}; expected {expected}")


class MissingFileError(DataError):
    """A file the format requires does not exist (meta/info.json, a video, a parquet file)."""


class FormatError(DataError):
    """A file exists but cannot be parsed, or declares an unsupported format/version."""


class MissingFeatureError(DataError):
    """A feature/column the reader or the mapping needs is not in the dataset."""


class ShapeError(DataError):
    """A feature has the wrong shape or dtype."""


class NonFiniteError(DataError):
    """NaN or inf in a numeric feature."""


class TimestampError(DataError):
    """Timestamps are not strictly increasing or not on the 1/fps grid."""


class FpsMismatchError(DataError):
    """Video frame rate / frame count disagrees with the table."""


class VideoError(DataError):
    """A video file is truncated, corrupt, or cannot be decoded."""


class RangeError(DataError):
    """A value outside its physical range (compliance outside [0, 0.05] m/N, closure outside [0, 1])."""


class RotationTypeError(DataError):
    """An unknown rotation type (modality.json or mapping file)."""


class EmptyEpisodeError(DataError):
    """An episode with no frames."""


class DuplicateEpisodeError(DataError):
    """The same episode index appears twice."""


class MappingError(DataError):
    """The mapping file is invalid or names a feature/field that does not exist."""


class OutputExistsError(DataError):
    """The output folder already exists (and resume/overwrite was not asked for)."""
