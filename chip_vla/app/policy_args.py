"""Command-line options that choose an action source, shared by ``chip-vla eval`` and ``chip-vla rollout``."""

from __future__ import annotations

import argparse
from pathlib import Path

from chip_vla.runtime.control.factory import CONTROLLERS, ControllerChoice
from chip_vla.runtime.serving.auth import AuthConfig
from chip_vla.tasks.policy import RUNTIMES, PolicySpec


def add_policy_arguments(p: argparse.ArgumentParser) -> None:
    """--policy / --checkpoint / --policy-server and the runner's chunk and compliance options."""
    g = p.add_argument_group("action source")
    g.add_argument("--policy", default=None, choices=("expert", "checkpoint", "server"),
                   help="action source (default: checkpoint with --checkpoint, server with --policy-server, "
                        "else the scripted expert)")
    g.add_argument("--checkpoint", default=None,
                   help="fine-tuned run / checkpoint directory (runs/NAME) or an .onnx export")
    g.add_argument("--policy-server", default=None, metavar="URL",
                   help="tcp://host:port of `chip-vla serve`, or gr00t://host:port of Isaac-GR00T's inference service")
    g.add_argument("--server-timeout", type=float, default=2.0, help="policy server reply timeout [s]")
    g.add_argument("--client-secret-key", type=Path, default=None,
                   help="CURVE: this client's NAME.key_secret (chip-vla keys) for a server on another machine")
    g.add_argument("--server-key", type=Path, default=None, help="CURVE: the policy server's public NAME.key")
    g.add_argument("--insecure", action="store_true",
                   help="talk to a server on another machine without CURVE (e.g. Isaac-GR00T's); warns per connection")
    g.add_argument("--n-action-steps", type=int, default=None,
                   help="policy steps executed per query (default: the checkpoint's, 8 of the 16-step chunk)")
    g.add_argument("--ensemble-k", type=float, default=None,
                   help="temporal ensembling of overlapping chunks, weight exp(-k * age) (default: off)")
    g.add_argument("--compliance-override", "--compliance", dest="compliance", type=float, nargs=2, default=None,
                   metavar=("LEFT", "RIGHT"),
                   help="fixed 1/k per hand [m/N] replacing the policy's (or the expert's) choice, for ablations")
    g.add_argument("--allow-unseen-task", action="store_true",
                   help="run a task whose instruction the checkpoint was not trained on")
    g.add_argument("--device", default="cpu", help="torch device of a checkpoint policy")
    g.add_argument("--runtime", default=None, choices=RUNTIMES,
                   help="how a checkpoint runs: onnx (exported once and cached as <checkpoint>/policy.onnx, "
                        "parity-checked against torch; ~2x faster on a CPU) or torch "
                        "(default: onnx on --device cpu, else torch)")


def policy_spec_from_args(args: argparse.Namespace) -> PolicySpec:
    """The :class:`PolicySpec` the options describe; ValueError with the option to fix."""
    kind = args.policy or ("checkpoint" if args.checkpoint else "server" if args.policy_server else "expert")
    if kind == "expert" and (args.checkpoint or args.policy_server):
        raise ValueError("--policy expert takes no --checkpoint / --policy-server")
    if args.checkpoint and args.policy_server:
        raise ValueError("give either --checkpoint or --policy-server, not both")
    return PolicySpec(kind=kind, checkpoint=args.checkpoint, server=args.policy_server, device=args.device,
                      compliance=tuple(args.compliance) if args.compliance else None,
                      n_action_steps=args.n_action_steps, ensemble_k=args.ensemble_k,
                      allow_unseen_task=args.allow_unseen_task, timeout_s=args.server_timeout,
                      auth=AuthConfig(secret_key=args.client_secret_key, server_key=args.server_key,
                                      insecure=args.insecure) if args.policy_server else None,
                      runtime=args.runtime or ("onnx" if args.device == "cpu" else "torch"))


def add_controller_arguments(p: argparse.ArgumentParser) -> None:
    """--controller model|learned and the learned controller's policy file."""
    g = p.add_argument_group("controller")
    g.add_argument("--controller", default="model", choices=CONTROLLERS,
                   help="the compliant controller under the action source: model (the model-based one) or "
                        "learned (a learned CHIP policy, --controller-onnx)")
    g.add_argument("--controller-onnx", default=None, metavar="PATH",
                   help="--controller learned: the controller's ONNX file (e.g. bench/chip_policies/chip.onnx)")
    g.add_argument("--controller-impl", default="compiled", choices=("compiled", "python"),
                   help="--controller model: the compiled step (numba, default) or the numpy reference it is "
                        "tested against (several times slower)")


def controller_choice_from_args(args: argparse.Namespace) -> ControllerChoice:
    """The :class:`ControllerChoice` of ``--controller`` / ``--controller-onnx`` / ``--controller-impl``."""
    return ControllerChoice(kind=args.controller, onnx=args.controller_onnx,
                            impl=getattr(args, "controller_impl", "compiled"))


def add_trial_output_arguments(p: argparse.ArgumentParser) -> None:
    """--video / --rrd / --time-limit / --no-progress of a sim trial (chip-vla eval and rollout)."""
    p.add_argument("--video", action="store_true", help="mp4 per trial: scene view + both head cameras, captions")
    p.add_argument("--rrd", action="store_true", help="rerun recording per trial: targets, 1/k, contact forces")
    p.add_argument("--time-limit", type=float, default=None, help="override the task's time limit [s]")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
