"""What a teleop session is configured with and what it reports (:class:`~chip_vla.teleop.session.TeleopSession`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from chip_vla.teleop.operator import TeleopConfig
from chip_vla.teleop.stream import StreamConfig


class KeySource(Protocol):
    def read(self, timeout_s: float = 0.0) -> list[str]: ...


@dataclass(frozen=True)
class SessionConfig:
    """One teleop session."""

    task_id: str  # a task id (chip_vla/tasks/specs/<id>.toml)
    # --- scenes and episodes
    seed: int = 0  # episode seeds are seed + attempt (the recorder's attempt counter)
    time_limit_s: float | None = None  # override the task's episode time limit [s]
    max_episodes: int | None = None  # end the session after this many saved episodes
    max_session_s: float | None = None  # end the session after this much simulated time [s]
    # --- recording
    record_dir: Path | None = None  # LeRobot v3.0 dataset to record into; None: practice only
    append: bool = False  # add episodes to an existing dataset of the same task in record_dir
    image_size: tuple[int, int] = (128, 128)  # (H, W) of the recorded head-camera images [px]
    preview: bool = True  # write an mp4 per recorded episode
    preview_dir: Path | None = None  # where the mp4s go; None: "<record_dir>.preview" beside the dataset
    preview_every: int = 2  # one preview frame every this many 20 Hz steps
    rrd: Path | None = None  # also log the session to this rerun .rrd file
    # --- loop
    realtime: bool = True  # pace ticks to 20 Hz of wall time (False: as fast as the sim runs)
    status: bool = True  # write the status line to the output
    teleop: TeleopConfig = field(default_factory=TeleopConfig)  # key step sizes and limits
    stream: StreamConfig | None = None  # VR / external stream; None: keyboard only

    def __post_init__(self) -> None:
        if len(self.image_size) != 2 or min(self.image_size) < 32 or any(v % 2 for v in self.image_size):
            raise ValueError(f"SessionConfig.image_size must be (H, W), even, >= 32 px, got {self.image_size}")
        if self.preview_every < 1:
            raise ValueError(f"SessionConfig.preview_every must be >= 1, got {self.preview_every}")
        if self.append and self.record_dir is None:
            raise ValueError("SessionConfig.append needs record_dir (--append goes with --record DIR)")

    @property
    def preview_root(self) -> Path | None:
        if self.record_dir is None or not self.preview:
            return None
        rd = Path(self.record_dir)
        return Path(self.preview_dir) if self.preview_dir is not None else rd.with_name(rd.name + ".preview")


@dataclass(frozen=True)
class SessionSummary:
    """What a session did."""

    episodes_saved: int
    episodes_successful: int
    episodes_discarded: int
    ticks: int
    sim_time_s: float
    late_ticks: int  # realtime ticks that overran their 50 ms (the sim was slower than real time)
    unknown_keys: int
    stream_valid: int
    stream_errors: int
    record_dir: str | None
    previews: tuple[str, ...] = ()
