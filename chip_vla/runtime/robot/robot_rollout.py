"""The rollout runner on a robot over DDS (the real G1, or ``chip-vla sim-robot`` on ``lo``).

:class:`RobotSession` gives :class:`~chip_vla.runtime.rollout.PolicyRunner` what it needs from a
``TaskEnv`` — ``steps``, ``render_stereo()``, ``loop.controller``, ``spec``, ``grasp_state()``,
``sim.pelvis_height()`` — backed by a :class:`~chip_vla.runtime.robot.robot_dds.DDSRobot`, the same local
controller as in sim (:class:`~chip_vla.runtime.robot.robot_dds.RobotControlLoop`, paced to 100 Hz) and a
camera :class:`~chip_vla.runtime.robot.cameras.FrameSource`. So the identical runner code (chunks every
``n_action_steps``, hold on failure, compliance override) drives sim and robot.

The observation is built as in sim: joints (29) from ``rt/lowstate``, the measured 3-point poses
in the root frame (27) by forward kinematics of the controller's state model, and the grasp state
(2) — no hand sensor on the G1 here: 1 while the commanded closure is > 0.5. There is no success
evaluator on a robot: :func:`run_robot_rollout` runs for ``duration_s`` (or until an e-stop /
watchdog trip) and reports the runner's and the backend's counters.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chip_vla.constants import FPS
from chip_vla.rotations import matrix_to_rot6d
from chip_vla.runtime.control.stepping import run_policy_step
from chip_vla.runtime.control.types import ControlInput
from chip_vla.runtime.observation import Observation
from chip_vla.runtime.robot.cameras import CameraError, FrameSource


@dataclass
class RobotRolloutResult:
    steps: int  # policy steps (20 Hz) executed
    duration_s: float  # wall time of the rollout [s]
    ended_by: str  # "duration" | "estop" | "damping" (watchdog) | "error: ..."
    policy: dict = field(default_factory=dict)  # the runner's counters (queries, failures)
    policy_latency_ms: dict = field(default_factory=dict)
    robot: dict = field(default_factory=dict)  # the DDS backend's counters and mode log
    late_control_steps: int = 0  # control steps that missed their 10 ms tick


class _Pelvis:
    def __init__(self, session: RobotSession) -> None:
        self._s = session

    def pelvis_height(self) -> float:
        pr = self._s.robot.proprio()
        return float(pr.base_pos[2]) if pr is not None else 0.74


class RobotSession:
    """A task's instruction and defaults + the robot, its controller loop and cameras (see module doc)."""

    def __init__(self, robot, controller, camera: FrameSource, spec, camera_timeout_s: float = 0.5) -> None:
        from chip_vla.runtime.robot.control_loop import RobotControlLoop

        self.robot = robot
        self.loop = RobotControlLoop(robot, controller)
        self.camera = camera
        self.spec = spec
        self.camera_timeout_s = camera_timeout_s
        self.sim = _Pelvis(self)
        self.steps = 0
        self._prev: ControlInput | None = None
        self._closure = np.zeros(2)
        g1 = controller.g1
        self._sites = [g1.site(n) for n in ("head", "left_wrist", "right_wrist")]

    def reset(self, timeout_s: float = 10.0):
        """Wait for the robot's state, reset the controller; returns the first observation."""
        self.loop.reset(timeout_s)
        self.steps = 0
        self._prev = None
        return self.observation()

    # ------------------------------------------------------------------ what the runner uses
    def render_stereo(self) -> dict[str, np.ndarray]:
        frame = self.camera.read(self.camera_timeout_s)
        if frame is None:
            raise CameraError(f"no camera frame within {self.camera_timeout_s} s")
        return {"left": frame.left, "right": frame.right}

    def grasp_state(self) -> np.ndarray:
        return (self._closure > 0.5).astype(float)

    def observation(self) -> Observation:
        st = self.loop.controller.state  # updated from the newest proprio by the controller's last step/reset
        R0, p0 = st.root_rot_w, st.root_pos_w
        poses = []
        for sid in self._sites:
            p, R = st.site_pose_w(sid)
            poses.append(np.concatenate([R0.T @ (p - p0), matrix_to_rot6d(R0.T @ R)]))
        pr = self.robot.proprio()
        state = np.concatenate([pr.q, *poses, self.grasp_state()])
        return Observation(state=state, time_s=self.steps / FPS, instruction=self.spec.instruction)

    # ------------------------------------------------------------------ stepping
    def step(self, action: np.ndarray) -> None:
        """One 20 Hz action: 5 paced control steps, targets interpolated from the previous action."""
        cmd = ControlInput.from_action(np.asarray(action, np.float64))
        prev = self._prev or cmd
        for _ in run_policy_step(self.loop, prev, cmd):
            pass
        self._prev = cmd
        self._closure = np.asarray(cmd.hands, float)
        self.steps += 1


def open_camera(spec: str, size: int = 128, auth: Any = None) -> FrameSource:
    """A camera source from a CLI spec: ``fake`` (deterministic test frames), ``opencv:DEVICE`` (a
    side-by-side stereo UVC device, e.g. ``opencv:0``), or ``tcp://host:port`` (a ZmqFramePublisher stream;
    ``auth``: its CURVE client keys, :class:`~chip_vla.runtime.serving.auth.AuthConfig`)."""
    from chip_vla.runtime.robot.cameras import FakeFrameSource, OpenCVFrameSource, ZmqFrameSource

    if spec == "fake":
        return FakeFrameSource(size, size)
    if spec.startswith("opencv:"):
        dev = spec.removeprefix("opencv:")
        return OpenCVFrameSource(int(dev) if dev.isdigit() else dev)
    if spec.startswith("tcp://"):
        return ZmqFrameSource(spec, auth=auth)
    raise CameraError(f"camera {spec!r}: expected 'fake', 'opencv:DEVICE' or 'tcp://host:port'")


def run_robot_rollout(session: RobotSession, runner, duration_s: float, seed: int = 0,
                      progress: bool = False) -> RobotRolloutResult:
    """Drive ``session`` with ``runner`` (a PolicyRunner) for ``duration_s`` of wall time."""
    obs = session.reset()
    runner.reset(session, seed)
    t0 = time.monotonic()
    ended = "duration"
    n = int(round(duration_s * FPS))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc="robot rollout", unit="step")
    try:
        for _ in range(n):
            mode = session.robot.mode
            if mode in ("estop", "damping"):
                ended = mode
                break
            session.step(runner.select_action(obs))
            obs = session.observation()
            if bar is not None:
                bar.update(1)
    except Exception as e:  # noqa: BLE001 - report; the backend's thread keeps the motors in damping
        ended = f"error: {type(e).__name__}: {e}"
    finally:
        if bar is not None:
            bar.close()
    st = session.robot.stats
    robot = {k: getattr(st, k) for k in ("ticks", "published", "overruns", "states_ok", "states_rejected", "q_clamped_ticks",
                                         "torque_clamped_ticks", "mode_log") if hasattr(st, k)}
    return RobotRolloutResult(steps=session.steps, duration_s=round(time.monotonic() - t0, 3), ended_by=ended,
                              policy=runner.stats, policy_latency_ms=runner.latency, robot=_plain(robot),
                              late_control_steps=session.loop.late_steps)


def _plain(d: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, (list, tuple)):
            out[k] = [list(x) if isinstance(x, tuple) else x for x in v][-20:]
        elif isinstance(v, dict):
            out[k] = dict(v)
        else:
            out[k] = v
    return out
