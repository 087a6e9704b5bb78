"""The built-in task kinds, one module each (imported by :func:`chip_vla.tasks.kind.get_kind` on first use)."""
