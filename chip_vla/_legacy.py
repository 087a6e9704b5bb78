"""Old import paths of modules that moved in the 0.2 layering (kept for one release).

``import chip_vla.runtime.controller`` still works: a meta-path finder hands out the module from its
new home (the *same* module object, so monkeypatching either name patches both) and warns once with
a :class:`DeprecationWarning` naming the new path. ``chip_vla.runtime.sim`` is a package now; it
re-exports what the old ``sim`` module had.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

MOVED: dict[str, str] = {
    "chip_vla.runtime.controller": "chip_vla.runtime.control.controller",
    "chip_vla.runtime.kinematics": "chip_vla.runtime.control.kinematics",
    "chip_vla.runtime.locomotion": "chip_vla.runtime.control.locomotion",
    "chip_vla.runtime.types": "chip_vla.runtime.control.types",
    "chip_vla.runtime.motor_limits": "chip_vla.runtime.control.motor_limits",
    "chip_vla.runtime.learned_controller": "chip_vla.runtime.control.learned_controller",
    "chip_vla.runtime.sonic_layout": "chip_vla.runtime.control.sonic_layout",
    "chip_vla.runtime.sim.g1": "chip_vla.runtime.g1",  # moved there and back during the 0.2 layering
    "chip_vla.runtime.render": "chip_vla.runtime.sim.render",
    "chip_vla.runtime.loop": "chip_vla.runtime.sim.loop",
    "chip_vla.runtime.robot_dds": "chip_vla.runtime.robot.robot_dds",
    "chip_vla.runtime.dds_io": "chip_vla.runtime.robot.dds_io",
    "chip_vla.runtime.dds_messages": "chip_vla.runtime.robot.dds_messages",
    "chip_vla.runtime.sim_robot": "chip_vla.runtime.robot.sim_robot",
    "chip_vla.runtime.robot_transport": "chip_vla.runtime.robot.robot_transport",
    "chip_vla.runtime.watchdog": "chip_vla.runtime.robot.watchdog",
    "chip_vla.runtime.robot_rollout": "chip_vla.runtime.robot.robot_rollout",
    "chip_vla.runtime.cameras": "chip_vla.runtime.robot.cameras",
    "chip_vla.runtime.policy_server": "chip_vla.runtime.serving.policy_server",
    "chip_vla.runtime.policy_client": "chip_vla.runtime.serving.policy_client",
    "chip_vla.runtime.policy_protocol": "chip_vla.runtime.serving.policy_protocol",
    "chip_vla.runtime.msgpack_codec": "chip_vla.runtime.serving.msgpack_codec",
    "chip_vla.runtime.zmq_req": "chip_vla.runtime.serving.zmq_req",
    "chip_vla.runtime.gr00t_client": "chip_vla.runtime.serving.gr00t_client",
    "chip_vla.cli": "chip_vla.app.cli",
    "chip_vla.runtime.cli_demo": "chip_vla.app.cli_demo",
    "chip_vla.runtime.cli_eval": "chip_vla.app.cli_eval",
    "chip_vla.runtime.cli_pipeline": "chip_vla.app.cli_pipeline",
    "chip_vla.runtime.cli_rollout": "chip_vla.app.cli_rollout",
    "chip_vla.runtime.cli_serve": "chip_vla.app.cli_serve",
    "chip_vla.runtime.cli_sim_robot": "chip_vla.app.cli_sim_robot",
    "chip_vla.runtime.pipeline": "chip_vla.app.pipeline",
    "chip_vla.runtime.compliance_metric": "chip_vla.app.compliance_metric",
    "chip_vla.runtime.policy_args": "chip_vla.app.policy_args",
    "chip_vla.data.cli_collect": "chip_vla.app.cli_collect",
    "chip_vla.data.cli_export": "chip_vla.app.cli_export",
    "chip_vla.data.cli_ingest": "chip_vla.app.cli_ingest",
    "chip_vla.data.cli_inspect": "chip_vla.app.cli_inspect",
    "chip_vla.data.cli_view": "chip_vla.app.cli_view",
    "chip_vla.model.cli_export_onnx": "chip_vla.app.cli_export_onnx",
    "chip_vla.model.cli_finetune": "chip_vla.app.cli_finetune",
    "chip_vla.model.training": "chip_vla.train.training",
    "chip_vla.model.data_bridge": "chip_vla.train.data_bridge",
    "chip_vla.model.run_logs": "chip_vla.train.run_logs",
    "chip_vla.model.sampler": "chip_vla.train.sampler",
    "chip_vla.data.sim_source": "chip_vla.tasks.sim_source",
}


class _MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolves an old module name to its new module (registered under both names)."""

    def __init__(self) -> None:
        self._own_spec: dict = {}

    def find_spec(self, fullname, path=None, target=None):
        if fullname in MOVED:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        new = MOVED[spec.name]
        warnings.warn(f"{spec.name} moved to {new}; the old path works for one release", DeprecationWarning,
                      stacklevel=3)
        module = importlib.import_module(new)
        self._own_spec[spec.name] = module.__spec__
        return module

    def exec_module(self, module) -> None:
        # importlib set the alias spec on the shared module object: give it back its own
        module.__spec__ = self._own_spec.pop(module.__spec__.name, module.__spec__)


def install() -> None:
    if not any(isinstance(f, _MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _MovedModuleFinder())
