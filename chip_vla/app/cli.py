"""The ``chip-vla`` command: one entry point, one subcommand per job.

Each subcommand lives in its own module that defines

* ``HELP: str`` — one line for ``chip-vla --help``;
* ``add_arguments(parser: argparse.ArgumentParser) -> None``;
* ``run(args: argparse.Namespace) -> int`` — a few lines over a library function.

Modules are imported only when their subcommand runs, so ``chip-vla --help`` is fast and a
missing optional dependency only breaks the subcommand that needs it.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> module path. Keep sorted by pipeline stage.
COMMANDS: dict[str, str] = {
    "demo": "chip_vla.app.cli_pipeline",
    "compliance-demo": "chip_vla.app.cli_demo",
    # data
    "collect": "chip_vla.app.cli_collect",
    "ingest": "chip_vla.app.cli_ingest",
    "export": "chip_vla.app.cli_export",
    "inspect": "chip_vla.app.cli_inspect",
    "view": "chip_vla.app.cli_view",
    "teleop": "chip_vla.teleop.cli_teleop",
    # model
    "finetune": "chip_vla.app.cli_finetune",
    "export-onnx": "chip_vla.app.cli_export_onnx",
    # runtime
    "eval": "chip_vla.app.cli_eval",
    "rollout": "chip_vla.app.cli_rollout",
    "collab": "chip_vla.app.cli_collab",
    # robot / servers
    "sim-robot": "chip_vla.app.cli_sim_robot",
    "serve": "chip_vla.app.cli_serve",
    "keys": "chip_vla.app.cli_keys",
}

_HELP_FALLBACK = "(not available in this build)"


def _load(name: str):
    try:
        return importlib.import_module(COMMANDS[name])
    except ModuleNotFoundError as e:
        if e.name and COMMANDS[name].startswith(e.name):
            return None
        raise


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="chip-vla",
        description="chip_vla: record, fine-tune and run VLA policies on a compliant Unitree G1 (sim or robot).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, modpath in COMMANDS.items():
        if only is not None and name != only:
            # cheap placeholder so `--help` lists every command without importing it
            sub.add_parser(name, help=_summary(modpath), add_help=False)
            continue
        mod = _load(name)
        if mod is None:
            continue
        p = sub.add_parser(name, help=getattr(mod, "HELP", ""), description=getattr(mod, "HELP", ""),
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _summary(modpath: str) -> str:
    """First line of the module docstring, read without importing the module."""
    import importlib.util

    spec = importlib.util.find_spec(modpath)
    if spec is None or spec.origin is None:
        return _HELP_FALLBACK
    import ast

    try:
        with open(spec.origin, encoding="utf-8") as f:
            doc = ast.get_docstring(ast.parse(f.read())) or ""
    except OSError:
        return _HELP_FALLBACK
    return doc.strip().splitlines()[0] if doc.strip() else ""


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmd = next((a for a in argv if not a.startswith("-")), None)
    if cmd is not None and cmd in COMMANDS:
        if _load(cmd) is None:
            print(f"chip-vla: command {cmd!r} is not available in this build", file=sys.stderr)
            return 2
        parser = build_parser(only=cmd)
    else:
        parser = build_parser(only="")
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 0 if cmd is None else 2
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
