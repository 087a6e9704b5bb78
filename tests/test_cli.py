"""The chip-vla entry point lists every command and fails clearly on an unknown one."""

import subprocess
import sys

from chip_vla.app.cli import COMMANDS, main


def test_help_lists_commands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    for name in ("demo", "ingest", "finetune", "serve"):
        assert name in out


def test_unknown_command_is_an_error():
    r = subprocess.run([sys.executable, "-m", "chip_vla.app.cli", "fly"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "invalid choice" in r.stderr


def test_every_available_command_has_help():
    import importlib

    for name, mod in COMMANDS.items():
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError:
            continue
        assert m.HELP and callable(m.add_arguments) and callable(m.run), name
