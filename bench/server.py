"""Benchmark of the robot transport (issue 7, "Must show"): policy server round trip, DDS command rate, watchdog.

Prints a table, then ends with ONE JSON line (the last line of stdout):

* ``server_roundtrip_ms_p50`` / ``_p99``: ``chip-vla serve --stub`` in its own process on 127.0.0.1,
  requests of the real size (2 x 3 x 96 x 96 uint8 images, 58 state floats, an instruction) answered
  with a (16, 35) chunk: serialisation + ZMQ + schema checks, no model (target p50 <= 5 ms). With
  ``--checkpoint runs/NAME`` the same for that model (``server_roundtrip_model_ms_*``: inference included).
* ``dds_cmd_rate_hz``: ``rt/lowcmd`` samples per second received by another process over DDS on ``lo``
  from :class:`~chip_vla.runtime.robot.robot_dds.DDSRobot`'s 500 Hz publisher (target 500 +- 5 %), while
  this process also feeds it commands at 100 Hz; the receiving process publishes ``rt/lowstate`` at
  500 Hz (a minimal loopback robot, no physics).
  ``--controller`` feeds it from the model-based controller (100 Hz, same process) instead.
* ``watchdog_latency_ms``: the commands stop (the next 100 Hz command is due and does not come);
  time until the receiving process sees the first damping ``LowCmd`` (kp = 0), worst of ``--trials``
  (default timeout 100 ms: target <= 100). ``watchdog_latency_from_last_cmd_ms`` counts from the last
  command instead (>= the 100 ms timeout by construction).

Timestamps of both processes are ``time.monotonic()`` (one system clock). The machine's load
average is printed with the figures: on 2 shared cores they are noisy.

Usage: ``python bench/server.py [--requests 300] [--seconds 3] [--trials 5] [--checkpoint runs/NAME]``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

TARGETS = {"server_roundtrip_ms_p50": ("<=", 5.0), "dds_cmd_rate_hz": ("within", (475.0, 525.0)),
           "watchdog_latency_ms": ("<=", 100.0)}
RUNNER = ("import argparse, importlib, sys; m = importlib.import_module(sys.argv[1]); "
          "p = argparse.ArgumentParser(); m.add_arguments(p); sys.exit(m.run(p.parse_args(sys.argv[2:])))")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ----------------------------------------------------------------------------- policy server
def roundtrip(args_extra: list[str], n: int, image_size: int = 96) -> list[float]:
    from chip_vla.runtime.serving.policy_client import PolicyClient

    port = free_port()
    proc = subprocess.Popen([sys.executable, "-c", RUNNER, "chip_vla.app.cli_serve", "--host", "127.0.0.1",
                             "--port", str(port), *args_extra], cwd=REPO, stdout=subprocess.PIPE, text=True)
    client = PolicyClient(f"tcp://127.0.0.1:{port}", timeout_s=60.0)
    try:
        proc.stdout.readline()
        schema = client.info()
        rng = np.random.default_rng(0)
        obs = {"images": rng.integers(0, 256, (len(schema.cameras), 3, schema.image_size, schema.image_size),
                                      dtype=np.uint8),
               "state": rng.normal(size=schema.state_dim).astype(np.float32),
               "instruction": schema.instructions[0] if schema.instructions else "wipe the board"}
        for _ in range(5):
            client.predict(obs)
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            client.predict(obs)
            times.append(1e3 * (time.perf_counter() - t0))
        return times
    finally:
        client.close()
        proc.terminate()
        proc.wait(timeout=20)


# ----------------------------------------------------------------------------- DDS receiver process
def receiver(domain: int, seconds: float) -> None:
    """Publish a constant rt/lowstate at 500 Hz; record (arrival time, max kp) of every rt/lowcmd; print JSON."""
    from unitree_sdk2py.idl.unitree_hg.msg.dds_ import LowCmd_, LowState_

    from chip_vla.runtime.robot import dds_messages as dm
    from chip_vla.runtime.robot.dds_io import DdsDomain

    dds = DdsDomain(domain)
    reader = dds.reader("rt/lowcmd", LowCmd_, depth=4000)
    writer = dds.writer("rt/lowstate", LowState_)
    st = dm.new_lowstate()
    st["mode_machine"] = 5
    wire = dm.lowstate_to_wire(st)
    print("ready", flush=True)
    t_end = time.monotonic() + seconds
    arrivals: list[tuple[float, float]] = []
    next_t = time.monotonic()
    while time.monotonic() < t_end:
        writer.write(wire)
        now = time.monotonic()
        for data in reader.take(256):
            rec = dm.lowcmd_from_wire(data)
            arrivals.append((now, float(rec["motor_cmd"]["kp"][:29].max()) if dm.crc_ok(rec) else -1.0))
        next_t += 0.002
        d = next_t - time.monotonic()
        if d > 0:
            time.sleep(d)
    print(json.dumps(arrivals), flush=True)


def dds_bench(seconds: float, trials: int, controller: bool = False) -> dict:
    from chip_vla.runtime.control.types import BaseCommand, ControlInput, MotorCommand
    from chip_vla.runtime.robot.control_loop import RobotControlLoop
    from chip_vla.runtime.robot.robot_dds import DDSRobot, RobotConfig

    domain = 200 + os.getpid() % 30
    total = 2.0 + seconds + trials * 0.6 + 2.0 + (40.0 if controller else 0.0)
    proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--_receiver", str(domain), str(total)],
                            cwd=REPO, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    g1 = None
    if controller:  # build the model before the publisher starts (compiling it holds the GIL for seconds)
        from chip_vla.runtime.g1 import build_model

        g1 = build_model()
    robot = DDSRobot(RobotConfig(domain_id=domain)).start()
    pr = robot.wait_for_state(30.0)
    cmd = MotorCommand(pr.q.copy(), np.zeros(29), np.full(29, 20.0), np.full(29, 1.0), np.zeros(29))

    loop = hold = None
    if controller:  # the model-based controller in this process at 100 Hz (GIL contention with the publisher)
        from chip_vla.runtime.control.controller import ModelBasedController

        loop = RobotControlLoop(robot, ModelBasedController(g1))
        pr = loop.reset()
        hold = ControlInput(targets=loop.controller.current_targets(), compliance=np.zeros(2), hands=np.zeros(2),
                            base=BaseCommand(height=0.76))

    def feed(duration: float) -> float:
        t_end, last = time.monotonic() + duration, 0.0
        while time.monotonic() < t_end:
            if loop is not None:
                loop.step(hold)  # paced to 100 Hz
            else:
                robot.apply(cmd)
                time.sleep(0.01)
            last = robot.watchdog.last_command_t  # when the newest command reached the backend (monotonic)
        return last

    feed(1.0)  # discovery settles
    w0 = time.monotonic()
    feed(seconds)
    w1 = time.monotonic()
    stops = []
    for _ in range(trials):
        robot.rearm()
        last = feed(0.2)
        stops.append(last)
        time.sleep(0.35)
    publisher_hz = robot.tick_rate_hz()
    robot.stop()
    out, _ = proc.communicate(timeout=total + 30)
    arrivals = json.loads(out.strip().splitlines()[-1])
    t = np.array([a[0] for a in arrivals])
    kp = np.array([a[1] for a in arrivals])
    in_window = (t >= w0) & (t < w1)
    rate = float(in_window.sum() / (w1 - w0))
    lat_stop, lat_last = [], []
    for last in stops:
        damp = t[(t > last) & (kp == 0.0)]
        if len(damp):
            lat_last.append(1e3 * (damp[0] - last))
            lat_stop.append(1e3 * (damp[0] - (last + 0.01)))
    return {"dds_cmd_rate_hz": rate, "dds_publisher_tick_hz": publisher_hz, "bad_crc_received": int((kp < 0).sum()),
            "watchdog_latency_ms": max(lat_stop) if lat_stop else float("nan"),
            "watchdog_latency_from_last_cmd_ms": max(lat_last) if lat_last else float("nan"),
            "watchdog_trials": len(lat_stop), "watchdog_latency_ms_each": [round(x, 1) for x in lat_stop], "publisher_late_ticks": robot.stats.overruns,
            "publisher_lost_ticks": robot.stats.lost_ticks}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=300)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--controller", action="store_true",
                    help="feed rt/lowcmd from the model-based controller (100 Hz, same process) instead of a constant")
    ap.add_argument("--_receiver", nargs=2, metavar=("DOMAIN", "SECONDS"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a._receiver:
        receiver(int(a._receiver[0]), float(a._receiver[1]))
        return 0
    load0 = os.getloadavg()
    res: dict = {}
    rt = roundtrip(["--stub"], a.requests)
    res["server_roundtrip_ms_p50"] = float(np.percentile(rt, 50))
    res["server_roundtrip_ms_p99"] = float(np.percentile(rt, 99))
    if a.checkpoint:
        rt = roundtrip(["--checkpoint", a.checkpoint], max(20, a.requests // 10))
        res["server_roundtrip_model_ms_p50"] = float(np.percentile(rt, 50))
        res["server_roundtrip_model_ms_p99"] = float(np.percentile(rt, 99))
    res.update(dds_bench(a.seconds, a.trials, a.controller))
    res["dds_fed_by"] = "model-based controller, 100 Hz" if a.controller else "constant command, 100 Hz"
    res["loadavg_1m_start"], res["loadavg_1m_end"] = round(load0[0], 2), round(os.getloadavg()[0], 2)
    res["cpus"] = os.cpu_count()
    print(f"{'figure':40s} {'value':>12s}  target")
    for k, v in res.items():
        tgt = TARGETS.get(k)
        t = "" if tgt is None else (f"{tgt[0]} {tgt[1]}" if tgt[0] != "within" else f"in [{tgt[1][0]}, {tgt[1][1]}]")
        print(f"{k:40s} {v:12.3f}  {t}" if isinstance(v, float) else f"{k:40s} {v!s:>12s}  {t}")
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in res.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
