"""The teleop loop: a task's sim stepped at 20 Hz with the operator's command, episodes recorded as keyed.

Each :meth:`TeleopSession.tick` (one 20 Hz step):

1. reads the keys pressed since the last tick and applies them (operator commands change the
   :class:`~chip_vla.teleop.operator.OperatorState`; session commands start / stop / discard an
   episode, reset the scene, show help, quit; an unknown key is reported and ignored);
2. drains the stream, if any: a new valid message sets targets / compliance / base, a held fresh one
   keeps steering the base toward its facing, a stale stream zeroes the base velocities;
3. records the frame (the observation the action is chosen from, the action, contact forces,
   assists — what ``chip-vla collect`` records) when an episode is being recorded;
4. steps the :class:`~chip_vla.tasks.env.TaskEnv` with the 35-float action;
5. ends the episode when the task ends it (success, failure, time limit): it is saved with the
   evaluator's verdict and the next scene is set up;
6. writes the status line (targets, 1/k per hand, closure, contact force, task progress, base).

Starting an episode resets the scene to the recorder's next seed (``seed + attempt``), so every
recorded episode starts from its seeded layout. Stopping saves it (success = the evaluator's
verdict so far); discarding drops it; quitting discards an episode in progress.
:meth:`TeleopSession.run` repeats ticks, paced to real time unless ``realtime=False``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import numpy as np

from chip_vla.constants import FPS
from chip_vla.data.source import EpisodeResult, EpisodeSpec, Frame
from chip_vla.teleop.episodes import EpisodeBook
from chip_vla.teleop.errors import UnknownKeyError
from chip_vla.teleop.keymap import KeyMap, default_keymap
from chip_vla.teleop.operator import OperatorState
from chip_vla.teleop.session_config import KeySource, SessionConfig, SessionSummary
from chip_vla.teleop.stream import StreamInput, message_to_command

if TYPE_CHECKING:
    from chip_vla.data.recorder import DatasetRecorder
    from chip_vla.tasks.env import StepResult

_SESSION_COMMANDS = ("episode_toggle", "episode_discard", "reset_scene", "help", "quit")


class TeleopSession:
    """See module doc. ``keys``: a key source (a :class:`~chip_vla.teleop.keyboard.TerminalKeys`);
    ``out``: where the status line and messages go."""

    def __init__(self, config: SessionConfig, keys: KeySource | None = None, out: TextIO | None = None,
                 keymap: KeyMap | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.keys = keys
        self.out = out if out is not None else sys.stdout
        self.keymap = keymap or default_keymap()
        self.clock = clock
        self.env = None
        self.book: EpisodeBook | None = None
        self.stream: StreamInput | None = None
        self.operator: OperatorState | None = None
        self.messages: list[str] = []  # every event message, in order
        self.last_message = ""
        self._quit = False
        self._rrd = None
        self._stream_active = False
        self._stream_valid_seen = self._stream_errors_seen = 0
        self._stream_counts = (0, 0)  # (valid, errors) of the stream once it is closed
        self.ticks = self.late_ticks = self.unknown_keys = 0
        self.sim_time_s = 0.0
        self.progress = 0.0
        self._episode_t0 = 0.0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Open the recording (refusing a folder that holds another dataset), build the sim, the stream."""
        from chip_vla.runtime.g1 import G1ModelConfig, StereoCameraConfig
        from chip_vla.tasks import load_task
        from chip_vla.tasks.env import TaskEnv

        cfg = self.config
        task = load_task(cfg.task_id)
        if cfg.time_limit_s is not None:
            task = dataclasses.replace(task, time_limit_s=float(cfg.time_limit_s))
        self.task = task
        recorder = None
        if cfg.record_dir is not None:
            from chip_vla.teleop.recording import open_recorder

            recorder = open_recorder(cfg.record_dir, task.id, task.instruction, cfg.image_size,
                                     append=cfg.append, seed=cfg.seed)
        self.book = EpisodeBook(recorder, cfg.preview_root, cfg.preview_every, cfg.seed)
        h, w = cfg.image_size
        self.env = TaskEnv(task, G1ModelConfig(cameras=StereoCameraConfig(width=w, height=h)),
                           render=cfg.record_dir is not None or cfg.rrd is not None)
        if cfg.stream is not None:
            self.stream = StreamInput(cfg.stream)
        if cfg.rrd is not None:
            from chip_vla.teleop.preview import RerunLog

            self._rrd = RerunLog(Path(cfg.rrd))
        self._reset_scene()
        self._say(f"{task.id}: {task.instruction!r} — press enter to start an episode, ? for keys, esc to quit"
                  + (f"; recording into {recorder.root}" if recorder else " (not recording)"))

    def close(self) -> None:
        """Discard an episode in progress; write the dataset's stats; close sim, stream and previews."""
        if self.book is not None:
            msg = self.book.close()
            if msg:
                self._say(msg)
        if self._rrd is not None:
            self._rrd.close()
            self._rrd = None
        if self.stream is not None:
            self._stream_counts = (self.stream.valid, self.stream.errors)
            self.stream.close()
            self.stream = None
        if self.env is not None:
            self.env.close()
            self.env = None
        if self.config.status and self.out.isatty():
            self.out.write("\n")
            self.out.flush()

    def run(self) -> SessionSummary:
        """Tick until quit (key, ``max_episodes``, ``max_session_s``) or Ctrl-C; paced to 20 Hz if realtime."""
        if self.env is None:
            self.start()
        dt = 1.0 / FPS
        try:
            next_t = self.clock()
            while self.tick():
                if not self.config.realtime:
                    continue
                next_t += dt
                delay = next_t - self.clock()
                if delay > 0:
                    time.sleep(delay)
                else:
                    self.late_ticks += 1
                    if delay < -dt:  # do not try to catch up a backlog
                        next_t = self.clock()
        except KeyboardInterrupt:
            self._say("interrupted (Ctrl-C)")
        finally:
            self.close()
        return self.summary()

    @property
    def episode(self) -> EpisodeSpec | None:
        """The episode in progress (None between episodes)."""
        return self.book.current if self.book is not None else None

    @property
    def recorder(self) -> DatasetRecorder | None:
        """The dataset recorder (None in a practice session)."""
        return self.book.recorder if self.book is not None else None

    def summary(self) -> SessionSummary:
        b = self.book
        return SessionSummary(episodes_saved=b.saved, episodes_successful=b.successes,
                              episodes_discarded=b.discarded, ticks=self.ticks, sim_time_s=round(self.sim_time_s, 3),
                              late_ticks=self.late_ticks, unknown_keys=self.unknown_keys,
                              stream_valid=self.stream.valid if self.stream else self._stream_counts[0],
                              stream_errors=self.stream.errors if self.stream else self._stream_counts[1],
                              record_dir=str(self.config.record_dir) if self.config.record_dir else None,
                              previews=tuple(b.previews))

    # ------------------------------------------------------------------ one step
    def tick(self) -> bool:
        """One 20 Hz step (module doc); False once the session should end."""
        if self.env is None:
            self.start()
        if self._quit:
            return False
        for key in self.keys.read(0.0) if self.keys is not None else []:
            self.handle_key(key)
            if self._quit:
                return False
        self._apply_stream()
        env, op = self.env, self.operator
        action = op.to_action()
        obs = self.obs
        if self.book.recording:
            assists = np.array([float(env.sim.assist_active), float(any(h is not None for h in env.grasp.state.held))])
            self.book.add_frame(Frame(left=obs.images["left"], right=obs.images["right"], state=obs.state,
                                      action=action, contact_force=env.last_contact, assists=assists))
        if self._rrd is not None:
            self._rrd.log(self.sim_time_s, obs.images, action, obs.state, env.last_contact,
                          self.episode.index if self.episode else None)
        res = env.step(action)
        self.ticks += 1
        self.sim_time_s += 1.0 / FPS
        self.progress = float(res.reward)
        self.obs = res.obs
        if self.book.recording:
            self.book.add_preview(env, res.obs.images, self.status_line())
        if res.done:
            self._task_ended(res)
        self._status()
        cfg = self.config
        if cfg.max_episodes is not None and self.book.saved >= cfg.max_episodes:
            self._say(f"{self.book.saved} episode(s) saved: max_episodes reached")
            self._quit = True
        if cfg.max_session_s is not None and self.sim_time_s >= cfg.max_session_s - 1e-9:
            self._say(f"{self.sim_time_s:.1f} s simulated: max_session_s reached")
            self._quit = True
        return not self._quit

    # ------------------------------------------------------------------ keys
    def handle_key(self, key: str) -> None:
        """Apply one key (unknown keys are reported and ignored)."""
        try:
            b = self.keymap.lookup(key)
        except UnknownKeyError as e:
            self.unknown_keys += 1
            self._say(str(e))
            return
        if b.command not in _SESSION_COMMANDS:
            self.last_message = self.operator.apply(b)
            return
        if b.command == "episode_toggle":
            if self.episode is not None:
                self._end("operator")
            else:
                self._begin()
        elif b.command == "episode_discard":
            if self.episode is None:
                self._say("no episode in progress to discard")
            else:
                self._say(self.book.discard("discarded by the operator"))
                self._reset_scene()
        elif b.command == "reset_scene":
            if self.episode is not None:
                self._say("an episode is in progress: stop (enter) or discard (backspace) it before a scene reset")
            else:
                self._reset_scene()
                self._say(f"scene reset (seed {self.scene_seed})")
        elif b.command == "help":
            self._say("keys:\n" + self.keymap.describe())
        elif b.command == "quit":
            self._say("quit")
            self._quit = True

    # ------------------------------------------------------------------ stream
    def _apply_stream(self) -> None:
        s = self.stream
        if s is None:
            return
        s.poll(0.0)
        if s.errors > self._stream_errors_seen:
            self._stream_errors_seen = s.errors
            self._say(s.last_error or "stream message dropped")
        new = s.valid > self._stream_valid_seen
        self._stream_valid_seen = s.valid
        if s.last is None:
            return
        if s.fresh:
            R = self.env.d.xmat[self.env.g1.root_body].reshape(3, 3)
            yaw = math.atan2(R[1, 0], R[0, 0])
            cmd = message_to_command(s.last, yaw, self.operator.targets, s.config)
            if new:
                self.operator.set_from_stream(cmd)
            else:  # held message: keep steering the base toward its facing
                self.operator.set_from_stream(dataclasses.replace(cmd, targets=None, compliance=None))
            if not self._stream_active:
                self._say(f"stream active ({s.config.endpoint})")
            self._stream_active = True
        elif self._stream_active:
            self.operator.stop_base()
            self._stream_active = False
            self._say(f"stream stale (no valid message for {s.config.timeout_s} s): base stopped, targets held")

    # ------------------------------------------------------------------ episodes
    def _reset_scene(self, seed: int | None = None) -> None:
        """Reset the sim to ``seed`` (default: the next episode's seed) and hold its start pose."""
        self.scene_seed = int(self.book.next_spec().seed if seed is None else seed)
        self.obs = self.env.reset(self.scene_seed)
        self.operator = OperatorState.from_env(self.env, self.config.teleop)
        self.progress = 0.0

    def _begin(self) -> None:
        spec = self.book.next_spec()
        self._reset_scene(int(spec.seed))
        self._episode_t0 = self.sim_time_s
        self.book.begin(spec)
        self._say(f"episode {spec.index} started (seed {spec.seed})" + ("" if self.recorder else ", not recording"))

    def _end(self, ended_by: str, success: bool | None = None, failure_mode: str | None = None,
             reason: str | None = None) -> None:
        env = self.env
        ok = bool(env.last_verdict.success if success is None else success)
        if not ok and failure_mode is None and ended_by == "operator":
            failure_mode = "stopped"
        info = {"failure_mode": None if ok else failure_mode, "reason": reason, "time_s": round(env.time_s, 3),
                "seed": self.episode.seed, "policy": "teleop", "ended_by": ended_by,
                "input": "stream" if self.stream is not None else "keyboard",
                "peak_contact_force_n": [float(v) for v in env.contact_peak]}
        self._say(self.book.end(EpisodeResult(success=ok, instruction=self.task.instruction, info=info)))
        self._reset_scene()

    def _task_ended(self, res: StepResult) -> None:
        if self.episode is not None:
            self._end("task", success=res.success, failure_mode=None if res.success else res.failure_mode,
                      reason=res.reason)
        else:  # practice between episodes: start over
            self._say(f"practice scene ended ({'success' if res.success else res.failure_mode}); scene reset")
            self._reset_scene()

    # ------------------------------------------------------------------ status
    def status_line(self) -> str:
        op, env = self.operator, self.env
        p = op.targets.pos
        rec = (f"REC ep {self.episode.index}" if self.recorder else f"EP {self.episode.index}") \
            if self.episode is not None else "idle"
        f = env.last_contact
        t_ep = self.sim_time_s - self._episode_t0 if self.episode is not None else 0.0
        parts = [f"{rec} {t_ep:5.1f}s", f"sel {op.selected_name}",
                 "L ({:+.2f} {:+.2f} {:+.2f}) R ({:+.2f} {:+.2f} {:+.2f})".format(*p[1], *p[2]),
                 f"1/k L {op.compliance[0]:.3f} R {op.compliance[1]:.3f}",
                 f"grip L {op.hands[0]:.2f} R {op.hands[1]:.2f}",
                 f"F L {f[0]:4.1f} R {f[1]:4.1f} N", f"progress {100 * self.progress:3.0f}%",
                 f"base {op.base.vx:+.1f} {op.base.vy:+.1f} {op.base.yaw_rate:+.1f} h {op.base.height:.2f}"]
        if self.stream is not None:
            parts.append("stream " + ("on" if self._stream_active else "off"))
        if self.last_message:
            parts.append(self.last_message)
        return " | ".join(parts)

    def _status(self) -> None:
        if not self.config.status:
            return
        if self.out.isatty():
            self.out.write("\r\x1b[2K" + self.status_line()[:400])
            self.out.flush()
        elif self.ticks % FPS == 0:
            self.out.write(self.status_line() + "\n")

    def _say(self, msg: str) -> None:
        self.messages.append(msg)
        self.last_message = msg.splitlines()[0]
        if self.config.status:
            self.out.write(("\r\x1b[2K" if self.out.isatty() else "") + msg + "\n")
            self.out.flush()

