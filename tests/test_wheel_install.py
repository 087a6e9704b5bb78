"""A non-editable install has everything: the built wheel, in a fresh venv, runs an expert trial of box_lift.

Offline: the wheel is built without build isolation and installed with ``--no-deps``; the fresh venv sees
the project venv's site-packages (the dependencies) through a ``.pth`` line, but not the source tree.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(300)
def test_built_wheel_runs_an_expert_trial(tmp_path):
    wheels = tmp_path / "wheels"
    env = {**os.environ, "PIP_NO_INDEX": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    env.pop("PYTHONPATH", None)
    env.pop("CHIP_VLA_TASKS_DIR", None)
    src = tmp_path / "src"  # a copy: the build must not leave build/ or *.egg-info in the checkout
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    shutil.copytree(ROOT / "chip_vla", src / "chip_vla", ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w",
                    str(wheels), str(src)], check=True, env=env, cwd=tmp_path, timeout=240)
    wheel = next(wheels.glob("chip_vla-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=60)
    site = Path(subprocess.check_output([str(venv / "bin" / "python"), "-c",
                                         "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True).strip())
    (site / "project_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "-q",
                    "--no-deps", str(wheel)], check=True, env=env, timeout=120)
    out = tmp_path / "eval"
    r = subprocess.run([str(venv / "bin" / "chip-vla"), "eval", "--policy", "expert", "--task", "box_lift",
                        "--trials", "1", "--no-progress", "--out", str(out)],
                       env=env, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    where = subprocess.check_output([str(venv / "bin" / "python"), "-c", "import chip_vla; print(chip_vla.__file__)"],
                                    cwd=tmp_path, env=env, text=True)
    assert str(site) in where and str(ROOT) not in where  # the installed copy ran, not the source tree
    info = json.loads((out / "eval_info.json").read_text())
    assert info["task"] == "box_lift" and len(info["per_episode"]) == 1
