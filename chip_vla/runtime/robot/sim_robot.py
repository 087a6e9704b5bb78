"""The loopback robot: the MuJoCo G1 (:class:`~chip_vla.runtime.sim.physics.G1Sim`) behind DDS, like unitree_mujoco.

It reads ``rt/lowcmd``, checks each sample (CRC, 29 enabled motors, finite values, ``mode_machine``),
applies the newest valid one as the motors' PD + feed-forward law ``tau = kp (q_des - q) + kd (dq_des -
dq) + tau_ff`` (the sim's motor channels; ``kd`` integrated implicitly), steps physics in real time
and publishes ``rt/lowstate``: the pelvis IMU (quaternion wxyz, body-frame gyro, accelerometer from
the finite-differenced pelvis velocity, rpy), motor ``q``, ``dq``, ``ddq``, ``tau_est`` (actuator force),
``mode_machine``, ``tick`` [ms] and Unitree's CRC. Base position / velocity go out on
``rt/sportmodestate`` (``SportModeState_``, as unitree_mujoco's high state). A stale command
(older than ``command_timeout_s``) or none yet is replaced by damping, as a motor driver with no
command stream would do.

The base assist of :class:`~chip_vla.runtime.sim.physics.G1Sim` (default ``hold``: the "elastic band" that
holds the pelvis, as unitree_mujoco's sims do) is a named sim shortcut and is reported in
:attr:`SimRobot.assists`. Fault injection for tests: ``corrupt_state_crc`` sends every state with a
wrong CRC.

Library use (what ``chip-vla rollout --robot dds`` would do): ``handle = start_sim_robot(cfg)``
runs it in a thread; ``handle.stop()``; ``handle.robot.stats``. ``start_sim_robot(cfg, process=True)``
runs it in its own (spawned) process instead, as the real robot is another machine: its 500 Hz physics
then shares no interpreter lock with the backend, the controller and the runner of the caller (the
soak of ``bench/faults.py`` measures the difference); ``handle.stop()`` returns the child's stats.
"""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from chip_vla.layout import NUM_JOINTS
from chip_vla.runtime.control.types import MotorCommand
from chip_vla.runtime.g1 import G1Model
from chip_vla.runtime.robot import dds_messages as dm
from chip_vla.runtime.sim.physics import BaseAssistConfig, G1Sim

GRAVITY = 9.81


@dataclass(frozen=True)
class SimRobotConfig:
    """The loopback robot."""

    domain_id: int = 0  # DDS domain
    interface: str | None = "lo"
    lowcmd_topic: str = "rt/lowcmd"
    lowstate_topic: str = "rt/lowstate"
    odom_topic: str | None = "rt/sportmodestate"
    assist: str = "hold"  # base assist mode of G1Sim: off | walk | hold (reported)
    realtime: bool = True  # pace physics to the wall clock (False: as fast as possible)
    state_every: int = 1  # publish rt/lowstate every N physics steps (1 = 500 Hz at dt 0.002)
    odom_every: int = 10  # publish odometry every N physics steps
    command_timeout_s: float = 0.1  # older commands are replaced by damping [s]
    idle_kd: float = 2.0  # damping applied without a valid, fresh command [N m s/rad]
    mode_machine: int = 5  # the robot type id this "robot" reports (commands must echo it)
    corrupt_state_crc: bool = False  # fault injection: publish states with a wrong CRC
    drop_cmd_frac: float = 0.0  # fault injection: drop this share of the LowCmd samples received (DDS loss)
    drop_seed: int = 0  # seed of the drop draws

    def __post_init__(self) -> None:
        if self.assist not in ("off", "walk", "hold"):
            raise ValueError(f"SimRobotConfig.assist must be off, walk or hold, got {self.assist!r}")
        if self.state_every < 1 or self.odom_every < 1:
            raise ValueError("SimRobotConfig.state_every / odom_every must be >= 1")
        if not 0.0 <= self.drop_cmd_frac < 1.0:
            raise ValueError(f"SimRobotConfig.drop_cmd_frac must be in [0, 1), got {self.drop_cmd_frac}")


@dataclass
class SimRobotStats:
    steps: int = 0
    cmds_received: int = 0
    cmds_dropped: int = 0  # dropped by the drop_cmd_frac fault injection (not counted as received)
    cmds_applied: int = 0
    cmds_rejected: dict[str, int] = field(default_factory=dict)  # reason (first words) -> count
    last_reject: str | None = None
    states_published: int = 0
    damped_steps: int = 0  # steps run in damping for lack of a fresh valid command
    wall_s: float = 0.0
    cpu_s: float = 0.0  # CPU time of the process that ran it over the run (a thread: the whole process's) [s]
    late_steps: int = 0  # realtime: steps that started after their deadline

    @property
    def realtime_factor(self) -> float:
        return 0.0 if self.wall_s <= 0 else self.steps * 0.002 / self.wall_s


class SimRobot:
    """G1Sim + DDS endpoints; :meth:`step_once` is one physics step (testable without threads)."""

    def __init__(self, g1: G1Model, config: SimRobotConfig | None = None, transport=None) -> None:
        self.cfg = config or SimRobotConfig()
        self.g1 = g1
        self.sim = G1Sim(g1, BaseAssistConfig(mode=self.cfg.assist))
        self.dt = float(g1.model.opt.timestep)
        self.stats = SimRobotStats()
        self.transport = transport or _SimDdsTransport(self.cfg)
        self._cmd: MotorCommand | None = None
        self._cmd_t = -1e9
        self.last_applied: MotorCommand | None = None
        self._state = dm.new_lowstate()
        self._prev_linvel = np.zeros(3)
        self._prev_dq = np.zeros(NUM_JOINTS)
        self._damping = MotorCommand.damping(np.zeros(NUM_JOINTS), self.cfg.idle_kd)
        self._drop_rng = np.random.default_rng(self.cfg.drop_seed)
        self.sim.set_assist_target(self.sim.d.qpos[0:3].copy(), 0.0, False)

    @property
    def assists(self) -> dict[str, str | bool]:
        return self.sim.assists

    # ------------------------------------------------------------------ one step
    def _poll_commands(self) -> None:
        now = self.sim.time
        for data in self.transport.poll_cmd():
            if self.cfg.drop_cmd_frac > 0 and self._drop_rng.random() < self.cfg.drop_cmd_frac:
                self.stats.cmds_dropped += 1
                continue
            self.stats.cmds_received += 1
            try:
                rec = dm.lowcmd_from_wire(data)
                errors = dm.lowcmd_errors(rec, mode_machine=self.cfg.mode_machine)
            except dm.MessageError as e:
                errors = [str(e)]
            if errors:
                key = errors[0].split(":")[0]
                self.stats.cmds_rejected[key] = self.stats.cmds_rejected.get(key, 0) + 1
                self.stats.last_reject = "; ".join(errors)
                continue
            m = rec["motor_cmd"][:NUM_JOINTS]
            self._cmd = MotorCommand(q=m["q"].astype(float), dq=m["dq"].astype(float), kp=m["kp"].astype(float),
                                     kd=m["kd"].astype(float), tau=m["tau"].astype(float))
            self._cmd_t = now
            self.stats.cmds_applied += 1

    def step_once(self) -> None:
        self._poll_commands()
        d = self.sim.d
        fresh = self._cmd is not None and self.sim.time - self._cmd_t <= self.cfg.command_timeout_s
        if fresh:
            cmd = self._cmd
        else:
            self._damping.q[:] = d.qpos[self.g1.joint_qpos]
            cmd = self._damping
            self.stats.damped_steps += 1
        self.sim.apply(cmd)
        self.last_applied = cmd
        self.sim.step(1)
        self.stats.steps += 1
        if self.stats.steps % self.cfg.state_every == 0:
            self.transport.write_state(self._encode_state())
            self.stats.states_published += 1
        if self.cfg.odom_topic and self.stats.steps % self.cfg.odom_every == 0:
            self.transport.write_odom(dm.odom_to_wire(d.qpos[0:3], d.qvel[0:3], d.qpos[3:7]))

    def _encode_state(self) -> bytes:
        d, g1 = self.sim.d, self.g1
        s = self._state
        s["mode_machine"] = self.cfg.mode_machine
        s["tick"] = int(round(self.sim.time * 1000)) & 0xFFFFFFFF
        quat = d.qpos[3:7]
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, quat)
        R = R.reshape(3, 3)
        linvel = d.qvel[0:3]
        acc_w = (linvel - self._prev_linvel) / self.dt
        self._prev_linvel = linvel.copy()
        imu = s["imu_state"]
        imu["quaternion"] = quat
        imu["gyroscope"] = d.qvel[3:6]  # free-joint angular velocity: body frame
        imu["accelerometer"] = R.T @ (acc_w + np.array([0.0, 0.0, GRAVITY]))
        imu["rpy"] = _rpy(R)
        ms = s["motor_state"]
        dq = d.qvel[g1.joint_dof]
        ms["mode"][:NUM_JOINTS] = 1
        ms["q"][:NUM_JOINTS] = d.qpos[g1.joint_qpos]
        ms["dq"][:NUM_JOINTS] = dq
        ms["ddq"][:NUM_JOINTS] = (dq - self._prev_dq) / self.dt
        ms["tau_est"][:NUM_JOINTS] = d.actuator_force
        self._prev_dq = dq.copy()
        wire = dm.lowstate_to_wire(s)
        if self.cfg.corrupt_state_crc:
            wire = wire[:-4] + bytes(b ^ 0xFF for b in wire[-4:])
        return wire

    # ------------------------------------------------------------------ real-time loop
    def run(self, stop: threading.Event, duration_s: float | None = None) -> SimRobotStats:
        t0, c0 = time.monotonic(), time.process_time()
        next_t = t0
        while not stop.is_set():
            if duration_s is not None and self.stats.steps * self.dt >= duration_s:
                break
            self.step_once()
            if self.cfg.realtime:
                next_t += self.dt
                delay = next_t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    self.stats.late_steps += 1
                    if delay < -0.05:  # too far behind: stop catching up, run slower than real time
                        next_t = time.monotonic()
        self.stats.wall_s = time.monotonic() - t0
        self.stats.cpu_s = time.process_time() - c0
        return self.stats


def _rpy(R: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (ZYX) of a rotation matrix."""
    return np.array([np.arctan2(R[2, 1], R[2, 2]), -np.arcsin(np.clip(R[2, 0], -1, 1)), np.arctan2(R[1, 0], R[0, 0])])


class _SimDdsTransport:
    def __init__(self, cfg: SimRobotConfig) -> None:
        from unitree_sdk2py.idl.unitree_go.msg.dds_ import SportModeState_
        from unitree_sdk2py.idl.unitree_hg.msg.dds_ import LowCmd_, LowState_

        from chip_vla.runtime.robot.dds_io import DdsDomain

        self.dds = DdsDomain(cfg.domain_id, cfg.interface)
        self._cmd = self.dds.reader(cfg.lowcmd_topic, LowCmd_, depth=16)
        self._state = self.dds.writer(cfg.lowstate_topic, LowState_)
        self._odom = self.dds.writer(cfg.odom_topic, SportModeState_) if cfg.odom_topic else None

    def poll_cmd(self) -> list[bytes]:
        return self._cmd.take()

    def write_state(self, data: bytes) -> None:
        self._state.write(data)

    def write_odom(self, data: bytes) -> None:
        if self._odom is not None:
            self._odom.write(data)


@dataclass
class SimRobotHandle:
    """A loopback robot running in a background thread."""

    robot: SimRobot
    thread: threading.Thread
    stop_event: threading.Event

    @property
    def assists(self) -> dict[str, str | bool]:
        return self.robot.assists

    def stop(self) -> SimRobotStats:
        self.stop_event.set()
        self.thread.join(timeout=5.0)
        return self.robot.stats


class SimRobotProcessHandle:
    """A loopback robot running in its own spawned process (:func:`start_sim_robot` with ``process=True``)."""

    def __init__(self, config: SimRobotConfig, duration_s: float | None, ready_timeout_s: float = 120.0) -> None:
        ctx = mp.get_context("spawn")
        self.stop_event = ctx.Event()
        self._conn, child = ctx.Pipe(duplex=False)
        self.process = ctx.Process(target=_run_sim_robot_process, args=(config, duration_s, self.stop_event, child),
                                   name="sim-robot", daemon=True)
        self.process.start()
        child.close()
        if not self._conn.poll(ready_timeout_s):
            self.process.kill()
            raise RuntimeError(f"the loopback robot process did not start within {ready_timeout_s:.0f} s")
        kind, payload = self._conn.recv()
        if kind != "ready":
            self.process.join(timeout=5.0)
            raise RuntimeError(f"the loopback robot process failed to start: {payload}")
        self.assists: dict[str, str | bool] = payload
        self._stats: SimRobotStats | None = None

    def stop(self) -> SimRobotStats:
        if self._stats is None:
            self.stop_event.set()
            self._stats = self._conn.recv() if self._conn.poll(10.0) else SimRobotStats()
            self.process.join(timeout=5.0)
            if self.process.is_alive():
                self.process.kill()
        return self._stats


def _run_sim_robot_process(config: SimRobotConfig, duration_s: float | None, stop, conn) -> None:
    try:
        from chip_vla.runtime.g1 import build_model

        robot = SimRobot(build_model(), config)
    except Exception as e:  # reported to the parent, which raises
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ready", dict(robot.assists)))
    stats = robot.run(stop, duration_s)
    conn.send(stats)


def start_sim_robot(config: SimRobotConfig | None = None, g1: G1Model | None = None,
                    duration_s: float | None = None, process: bool = False) -> SimRobotHandle | SimRobotProcessHandle:
    """Build (unless given) the G1 model and run the loopback robot in a daemon thread.

    process: run it in its own spawned process instead (builds its own model; ``g1`` must be None).
    """
    if process:
        if g1 is not None:
            raise ValueError("start_sim_robot(process=True) builds the model in the child process: pass g1=None")
        return SimRobotProcessHandle(config or SimRobotConfig(), duration_s)
    if g1 is None:
        from chip_vla.runtime.g1 import build_model

        g1 = build_model()
    robot = SimRobot(g1, config)
    stop = threading.Event()
    thread = threading.Thread(target=robot.run, args=(stop, duration_s), name="sim-robot", daemon=True)
    thread.start()
    return SimRobotHandle(robot, thread, stop)
