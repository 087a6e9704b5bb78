"""chip_vla.data: record, ingest, export, inspect and serve LeRobot datasets (see docs/data.md).

Entry points: :func:`chip_vla.data.recorder.record_episodes` (sources: :mod:`chip_vla.data.source`),
:class:`chip_vla.data.training.ChunkDataset`, :func:`chip_vla.data.ingest.ingest`,
:func:`chip_vla.data.export.export_v21`, :func:`chip_vla.data.summary.summarize`,
:func:`chip_vla.data.view.view_episode`. Errors derive from :class:`chip_vla.data.errors.DataError`.
Submodules are imported on use (LeRobot alone takes ~10 s to import).
"""
