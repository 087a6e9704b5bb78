"""The CHIP tasks in sim: task files as data, scenes, ink, grasp model, scripted teleoperator, evaluator.

Light to import: the registry (:func:`task_ids`, :func:`load_task`) reads ``chip_vla/tasks/specs/*.toml`` (package data) without
importing MuJoCo. Everything heavy lives in submodules (``env``, ``expert``, ``evaluate``).
"""

from __future__ import annotations

from chip_vla.tasks.errors import PolicyError, TaskError, TaskFileError, UnknownTaskError
from chip_vla.tasks.registry import TASKS_DIR, load_task, load_task_file, task_ids

__all__ = ["TASKS_DIR", "PolicyError", "TaskError", "TaskFileError", "UnknownTaskError", "load_task",
           "load_task_file", "task_ids"]
