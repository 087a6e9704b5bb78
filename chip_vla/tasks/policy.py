"""Action sources for evaluation: the scripted teleoperator, a learned policy, any importable source.

A policy has ``needs_images`` (render the stereo pair into every observation), ``reset(env, seed)``
and ``select_action(obs) -> (35,)``. :class:`PolicySpec` is the picklable description a worker
process turns into a policy with :func:`make_policy` (one policy and one sim per process).

* ``expert``: the privileged scripted teleoperator of the task (``compliance`` fixes its 1/k).
* ``checkpoint``: a fine-tuned chip_vla checkpoint / run directory (torch) or ``.onnx`` export,
  run by :class:`chip_vla.runtime.rollout.PolicyRunner` (chunks every ``n_action_steps``, cameras
  rendered only at queries, optional temporal ensembling, ``compliance`` overrides its 1/k).
* ``server``: the same runner with the chunks from a policy server (``tcp://host:port`` for
  ``chip-vla serve``, ``gr00t://host:port`` for Isaac-GR00T's inference service).
* ``import``: any factory ``module:attr`` called with the task spec (custom action sources, tests).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from chip_vla.runtime.serving.auth import AuthConfig
from chip_vla.tasks.kind import get_kind
from chip_vla.tasks.spec import TaskSpec

POLICY_KINDS = ("expert", "checkpoint", "server", "import")
RUNTIMES = ("torch", "onnx")


@dataclass(frozen=True)
class PolicySpec:
    kind: str = "expert"  # 'expert' | 'checkpoint' | 'server' | 'import'
    checkpoint: str | None = None  # kind 'checkpoint': run / checkpoint directory or .onnx file
    server: str | None = None  # kind 'server': tcp://host:port (chip-vla serve) or gr00t://host:port
    target: str | None = None  # kind 'import': "package.module:Factory", called with the task spec
    compliance: tuple[float, float] | None = None  # fixed 1/k per hand [m/N] replacing the policy's (ablations)
    device: str = "cpu"  # torch device of a checkpoint
    n_action_steps: int | None = None  # learned policies: steps executed per query (None: the policy's)
    ensemble_k: float | None = None  # learned policies: temporal ensembling exp(-k * age) (None: off)
    allow_unseen_task: bool = False  # learned policies: run a task the checkpoint was not trained on
    timeout_s: float = 2.0  # kind 'server': reply timeout [s]
    auth: AuthConfig | None = None  # kind 'server': CURVE client keys or insecure (runtime.serving.auth)
    # kind 'checkpoint': 'torch', or 'onnx' (exported once, cached as <checkpoint>/policy.onnx, parity-checked,
    # run by onnxruntime on one thread: about 2x faster chunks on a CPU than torch, measured 12 vs 26 ms)
    runtime: str = "torch"

    def __post_init__(self) -> None:
        if self.kind not in POLICY_KINDS:
            raise ValueError(f"PolicySpec.kind must be one of {', '.join(POLICY_KINDS)}, got {self.kind!r}")
        if self.kind == "checkpoint" and not self.checkpoint:
            raise ValueError("PolicySpec.checkpoint is required for kind 'checkpoint' (--checkpoint PATH)")
        if self.kind == "server" and not self.server:
            raise ValueError("PolicySpec.server is required for kind 'server' (--policy-server tcp://host:port)")
        if self.runtime not in RUNTIMES:
            raise ValueError(f"PolicySpec.runtime must be one of {', '.join(RUNTIMES)}, got {self.runtime!r}")
        if self.kind == "import" and (not self.target or ":" not in self.target):
            raise ValueError(f"PolicySpec.target must be 'module:Factory' for kind 'import', got {self.target!r}")

    def resolved(self) -> PolicySpec:
        """This spec with runtime 'onnx' made concrete: ``checkpoint`` becomes its cached ``.onnx`` export.

        Called once in the parent before trials are spread over workers (one export, no race).
        """
        if self.kind != "checkpoint" or self.runtime != "onnx" or str(self.checkpoint).endswith(".onnx"):
            return self
        from chip_vla.model.onnx_policy import cached_onnx

        return replace(self, checkpoint=str(cached_onnx(self.checkpoint)))

    @property
    def name(self) -> str:
        if self.kind in ("checkpoint", "server"):
            base = f"checkpoint:{self.checkpoint}" if self.kind == "checkpoint" else f"server:{self.server}"
            return base if self.compliance is None else f"{base}(1/k={self.compliance[0]:g},{self.compliance[1]:g})"
        if self.kind == "import":
            return f"import:{self.target}"
        return "expert" if self.compliance is None else f"expert(1/k={self.compliance[0]:g},{self.compliance[1]:g})"


def make_expert(spec: TaskSpec, compliance: tuple[float, float] | None = None):
    """The scripted teleoperator of ``spec.kind`` (its registered :class:`~chip_vla.tasks.kind.TaskKind`)."""
    return get_kind(spec.kind).make_expert(spec, compliance)


def make_policy(p: PolicySpec, task: TaskSpec):
    if p.kind == "expert":
        return make_expert(task, p.compliance)
    if p.kind == "import":
        import importlib

        mod, attr = p.target.split(":", 1)  # type: ignore[union-attr]
        return getattr(importlib.import_module(mod), attr)(task)
    return make_learned(p)


def make_learned(p: PolicySpec, asynchronous: bool = False):
    """The :class:`~chip_vla.runtime.rollout.PolicyRunner` of a 'checkpoint' / 'server' spec."""
    from chip_vla.runtime.rollout import RunnerConfig, make_runner

    p = p.resolved()
    cfg = RunnerConfig(n_action_steps=p.n_action_steps, ensemble_k=p.ensemble_k, compliance_override=p.compliance,
                       allow_unseen_task=p.allow_unseen_task, asynchronous=asynchronous)
    return make_runner(checkpoint=p.checkpoint if p.kind == "checkpoint" else None,
                       server=p.server if p.kind == "server" else None, config=cfg, device=p.device,
                       timeout_s=p.timeout_s, auth=p.auth)
