"""Task kinds as plug-ins: one class per kind binds its spec, scene, expert, evaluator and failure modes.

A task *file* (``<id>.toml``) names its ``kind``; several files may share a kind (a heavy-box variant of
``box_lift``). A *kind* is one module that subclasses :class:`TaskKind` and registers one instance with
:func:`register_kind` at import. Nothing else in the package names a kind: the scene builder, the scripted
teleoperator, the success predicate, the failure modes and any kind-specific state the evaluator needs all
come from the registered instance. ``docs/tasks.md`` ("Adding a task") walks through a new one.

Where kinds come from:

* the built-in kinds, one module each in :mod:`chip_vla.tasks.kinds` (imported on the first lookup);
* a plug-in module named by a task file's ``plugin = "package.module"`` field, imported before its kind
  is looked up (a kind outside the package: tests, a lab's own tasks).

Registering a kind id twice is an error at import that names both modules; an unknown kind lists the
registered ones.
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from chip_vla.tasks.errors import TaskError
from chip_vla.tasks.spec import TaskSpec

if TYPE_CHECKING:  # annotations only: the kinds import these, the registry does not need them
    from chip_vla.tasks.contacts import Contacts
    from chip_vla.tasks.scenes import TaskScene
    from chip_vla.tasks.success import Evaluator


class DuplicateKindError(TaskError, ValueError):
    """Two modules register the same kind id."""


class UnknownKindError(TaskError, KeyError):
    """No registered kind has this id."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class TaskKind:
    """One kind of task. Subclass it in the kind's module and register an instance with :func:`register_kind`.

    Class attributes:
        id: the ``kind`` value of task files (``[a-z_]+``).
        spec_type: the frozen dataclass a task file of this kind is parsed into (a :class:`TaskSpec` subclass).
        failure_modes: every ``failure_mode`` this kind's evaluator can report (beyond the shared ``fell``,
            ``nan``, ``bad_action``, ``policy_error``), for documentation and plots.
        objects_in_hand_at_reset: the scene starts with an object welded in a hand (reported under ``assists``).
    """

    id: ClassVar[str]
    spec_type: ClassVar[type[TaskSpec]]
    failure_modes: ClassVar[tuple[str, ...]] = ()
    objects_in_hand_at_reset: ClassVar[bool] = False

    def make_scene(self, spec: TaskSpec, seed: int) -> TaskScene:
        """The seeded scene (props added to the G1 model; layout, graspables, ink)."""
        raise NotImplementedError

    def make_expert(self, spec: TaskSpec, compliance: tuple[float, float] | None = None) -> Any:
        """The privileged scripted teleoperator (an action source: ``reset(env, seed)``, ``select_action(obs)``)."""
        raise NotImplementedError

    def make_evaluator(self, spec: TaskSpec) -> Evaluator:
        """The per-episode success / failure bookkeeping (:class:`chip_vla.tasks.success.Evaluator` subclass)."""
        raise NotImplementedError

    def monitor(self, env: Any) -> KindMonitor:
        """The per-episode reader of this kind's state (called once the scene is built)."""
        return KindMonitor()


class KindMonitor:
    """Reads a kind's own signals each control step (one per episode: it may keep body / geom ids)."""

    def observe(self, contacts: Contacts) -> dict[str, Any]:
        """Kind-specific :class:`~chip_vla.tasks.success.TaskState` fields at this control step (built-in
        fields such as ``box_pos``, or a plug-in's own under ``extra``); ``contacts`` are this step's."""
        return {}

    def grasp_contact(self, hand_force_n: np.ndarray) -> np.ndarray | None:
        """Per-hand 0/1 "holding" signals beyond the grasp weld (e.g. a hand pressing the box), or None."""
        return None


_REGISTRY: dict[str, TaskKind] = {}
_BUILTINS_LOADED = False


def register_kind(kind: TaskKind) -> TaskKind:
    """Register ``kind`` under ``kind.id``; a second registration of the id names both modules."""
    kid = getattr(type(kind), "id", None)
    if not isinstance(kid, str) or not kid:
        raise TaskError(f"{type(kind).__module__}.{type(kind).__name__}: a TaskKind needs a class attribute "
                        "id = '<kind>'")
    spec_type = getattr(type(kind), "spec_type", None)
    if not (isinstance(spec_type, type) and issubclass(spec_type, TaskSpec)):
        raise TaskError(f"{type(kind).__module__}: kind {kid!r} needs spec_type = <a TaskSpec subclass>")
    old = _REGISTRY.get(kid)
    if old is not None and type(old) is not type(kind):
        raise DuplicateKindError(f"task kind {kid!r} is registered twice: by {type(old).__module__} and by "
                                 f"{type(kind).__module__}; rename one of them")
    _REGISTRY[kid] = kind
    return kind


def _load_builtins() -> None:
    global _BUILTINS_LOADED
    if _BUILTINS_LOADED:
        return
    _BUILTINS_LOADED = True
    from chip_vla.tasks import kinds

    for info in pkgutil.iter_modules(kinds.__path__, kinds.__name__ + "."):
        importlib.import_module(info.name)


def load_plugin(module: str, file: str = "") -> None:
    """Import a kind plug-in module (a task file's ``plugin`` field)."""
    try:
        importlib.import_module(module)
    except ImportError as e:
        where = f"{file}: " if file else ""
        raise TaskError(f"{where}plugin {module!r} cannot be imported ({e}); put the module on PYTHONPATH "
                        "or fix the name") from e


def kind_ids() -> tuple[str, ...]:
    """The registered kind ids, sorted."""
    _load_builtins()
    return tuple(sorted(_REGISTRY))


def get_kind(kind_id: str) -> TaskKind:
    """The registered kind ``kind_id``; :class:`UnknownKindError` lists the registered kinds."""
    _load_builtins()
    try:
        return _REGISTRY[kind_id]
    except KeyError:
        raise UnknownKindError(f"unknown task kind {kind_id!r}; registered kinds are: {', '.join(kind_ids())} "
                               "(a kind outside chip_vla needs `plugin = \"package.module\"` in the task file)"
                               ) from None
