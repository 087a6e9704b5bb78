"""The CLI modules as separate processes: ``sim-robot`` (the loopback robot) driven over DDS by the backend here,
and ``serve --stub`` answered by the client."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# the subcommand modules, run the way chip_vla.app.cli runs them (cli.py registers them by name)
RUNNER = ("import argparse, importlib, sys; m = importlib.import_module(sys.argv[1]); "
          "p = argparse.ArgumentParser(); m.add_arguments(p); sys.exit(m.run(p.parse_args(sys.argv[2:])))")


def spawn(module: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", RUNNER, module, *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def test_sim_robot_process_over_dds():
    pytest.importorskip("unitree_sdk2py")
    from chip_vla.runtime.control.types import MotorCommand
    from chip_vla.runtime.robot.robot_dds import DDSRobot, RobotConfig

    domain = 60 + os.getpid() % 50
    proc = spawn("chip_vla.app.cli_sim_robot", "--domain", str(domain), "--duration", "4")
    robot = DDSRobot(RobotConfig(domain_id=domain)).start()
    try:
        assert "sim-robot: G1 on DDS domain" in proc.stdout.readline()
        pr = robot.wait_for_state(timeout_s=60.0)
        cmd = MotorCommand(pr.q.copy(), np.zeros(29), np.full(29, 30.0), np.full(29, 1.5), np.zeros(29))
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            robot.apply(cmd)
            time.sleep(0.01)
        out, _ = proc.communicate(timeout=60)
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["cmds_applied"] > 20 and summary["cmds_rejected"] == {}
        assert summary["assists"]["base_assist"] == "hold"
        assert robot.stats.states_ok > 20 and robot.stats.states_rejected == {}
    finally:
        robot.stop()
        if proc.poll() is None:
            proc.kill()


def test_serve_stub_process():
    import socket

    from chip_vla.runtime.serving.policy_client import PolicyClient
    from chip_vla.runtime.serving.policy_server import StubPolicy

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = spawn("chip_vla.app.cli_serve", "--stub", "--host", "127.0.0.1", "--port", str(port))
    client = PolicyClient(f"tcp://127.0.0.1:{port}", timeout_s=20.0)
    try:
        assert proc.stdout.readline().startswith("serving StubPolicy on tcp://127.0.0.1:")
        obs = {"images": np.zeros((2, 3, 96, 96), np.uint8), "state": np.linspace(0, 1, 58, dtype=np.float32),
               "instruction": "x"}
        np.testing.assert_array_equal(client.predict(obs), StubPolicy().predict_action_chunk(obs)[0])
    finally:
        client.close()
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    assert "served 2 requests (0 errors)" in out  # info (the client fetches the schema) + predict


def test_serve_needs_a_checkpoint():
    proc = spawn("chip_vla.app.cli_serve", "--port", "0")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "give --checkpoint" in out
