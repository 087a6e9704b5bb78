"""Task specifications: the schema of ``chip_vla/tasks/specs/<id>.toml`` as frozen dataclasses.

A task file has a header (``id``, ``kind``, ``instruction``, ``time_limit_s``, ``base_assist``), the
operator's default compliance per hand, controller options, the grasp model, and one table each for
the scene (fixed values and seeded randomisation ranges ``[min, max]``), the success thresholds and
the scripted teleoperator. ``kind`` picks the registered :class:`~chip_vla.tasks.kind.TaskKind` (scene builder,
expert, success predicate); several files may share a kind (variants such as a heavy box). Units are SI, lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from chip_vla.layout import COMPLIANCE_MAX, COMPLIANCE_MIN
from chip_vla.tasks.schema import Range

_C = {"min": COMPLIANCE_MIN, "max": COMPLIANCE_MAX}
_POS = {"min": 0.0}


# ----------------------------------------------------------------------------- shared tables
@dataclass(frozen=True)
class HandsSpec:
    """A per-hand value: compliance 1/k [m/N] in [0, 0.05]."""

    left: float = field(metadata=_C)
    right: float = field(metadata=_C)


@dataclass(frozen=True)
class ControllerSpec:
    """Options of the compliant controller for this task (the same for the expert and a policy)."""

    unidirectional: bool = False  # compliant only along `axis` of the hand frame, stiff across
    axis: tuple[float, float, float] = (0.0, 1.0, 0.0)  # hand-frame axis (y: the palm normal of the G1)


@dataclass(frozen=True)
class GraspSpec:
    """The grasp assist: a weld made when a closing hand touches a handle, broken above a force."""

    assist: bool = True  # the switch; off: nothing is ever welded (reported in eval output)
    close_threshold: float = field(default=0.5, metadata={"min": 0.0, "max": 1.0})  # closure that grasps
    touch_distance_m: float = field(default=0.02, metadata=_POS)  # hand-geom to handle distance that counts
    break_force_n: float = field(default=60.0, metadata={"min": 0.1})  # force through the weld that breaks it
    break_hold_s: float = field(default=0.03, metadata={"min": 0.0})  # ... when sustained this long (not an impact)
    timeconst_s: float = field(default=0.02, metadata={"min": 0.002})  # weld softness (solref time constant)


@dataclass(frozen=True)
class InkSpec:
    """Ink cells in seeded random strokes on a board surface."""

    cell_size_m: float = field(default=0.025, metadata={"min": 0.005})
    force_threshold_n: float = field(default=1.0, metadata=_POS)  # wiper normal force that erases
    strokes: Range = field(default=Range(3, 5), metadata={"min": 1, "int": True})  # strokes per board
    stroke_cells: Range = field(default=Range(4, 8), metadata={"min": 1, "int": True})  # cells per stroke
    region_m: tuple[float, float] = (0.30, 0.20)  # text region (u along board width, v along its height)
    region_center_m: tuple[float, float] = (0.0, 0.0)  # region centre in board surface coords (u, v)
    region_jitter_m: Range = field(default=Range(-0.02, 0.02))  # seeded shift of the region in u and v


@dataclass(frozen=True)
class WiperSpec:
    """A wiper: a pad (the erasing face) under a handle."""

    pad_size_m: tuple[float, float, float] = (0.09, 0.05, 0.025)  # full sizes: length, width, thickness
    handle_size_m: tuple[float, float, float] = (0.03, 0.03, 0.07)
    mass_kg: Range = field(default=Range(0.08, 0.12), metadata={"min": 0.01})
    friction: float = field(default=0.4, metadata=_POS)  # pad-board sliding friction


@dataclass(frozen=True, kw_only=True)
class TaskSpec:
    """Header shared by every task kind."""

    id: str
    kind: str  # a registered task kind (chip_vla.tasks.kind); validated by the loader
    instruction: str
    time_limit_s: float = field(default=120.0, metadata={"min": 1.0})
    base_assist: str = field(default="off", metadata={"choices": ("off", "walk", "hold")})
    base_assist_timeconst_s: float = field(default=0.04, metadata={"min": 0.005})  # softness of the band
    compliance: HandsSpec  # what a good operator sets (the default of the expert)
    controller: ControllerSpec = field(default_factory=ControllerSpec)
    grasp: GraspSpec = field(default_factory=GraspSpec)
    file: str = ""  # where it was loaded from (filled by the loader)


# ----------------------------------------------------------------------------- wipe_whiteboard
@dataclass(frozen=True)
class WipeWhiteboardScene:
    board_size_m: tuple[float, float] = (1.2, 0.8)  # width (y), height (z)
    board_bottom_m: float = 0.70  # lower edge above the floor
    board_x_m: float = 1.45  # world x of the board surface; the robot faces +x
    start_back_m: Range = field(default=Range(0.5, 1.0), metadata=_POS)  # start distance behind the work spot
    start_lateral_m: Range = Range(-0.05, 0.05)
    ledge_depth_m: float = 0.10  # depth of the ledge at the board's bottom and of the wiper's tray
    tray_height_m: float = 0.85  # top of the short tray on the board that holds the wiper
    tray_half_width_m: float = 0.08
    wiper_y_m: Range = Range(-0.28, -0.22)  # wiper position on the tray (world y)
    wiper: WiperSpec = field(default_factory=WiperSpec)
    ink: InkSpec = field(default_factory=InkSpec)


@dataclass(frozen=True)
class WipeExpertSpec:
    work_distance_m: float = 0.42  # pelvis to board surface while wiping
    walk_speed_mps: float = 0.25
    press_depth_m: float = 0.06  # target behind the surface while wiping (force ~ depth / (1/k))
    stroke_speed_mps: float = 0.12
    timing_jitter: float = 0.1  # seeded relative variation of phase durations
    path_jitter_m: float = 0.008  # seeded offsets of waypoints


@dataclass(frozen=True, kw_only=True)
class WipeWhiteboardSpec(TaskSpec):
    scene: WipeWhiteboardScene
    expert: WipeExpertSpec = field(default_factory=WipeExpertSpec)


# ----------------------------------------------------------------------------- hold_and_wipe
@dataclass(frozen=True)
class HoldAndWipeScene:
    board_size_m: tuple[float, float, float] = (0.25, 0.35, 0.012)  # depth (x), width (y), thickness
    board_mass_kg: Range = field(default=Range(0.3, 0.5), metadata={"min": 0.01})
    handle_size_m: tuple[float, float, float] = (0.06, 0.03, 0.03)  # on the board's left edge
    hold_pos_m: tuple[float, float, float] = (0.32, 0.20, 0.02)  # left wrist in the root frame at reset
    hold_jitter_m: Range = Range(-0.01, 0.01)  # seeded shift of the hold pose (each axis)
    board_tilt_rad: Range = Range(0.25, 0.40)  # board surface tilted toward the head cameras
    wiper: WiperSpec = field(default_factory=WiperSpec)
    ink: InkSpec = field(default_factory=InkSpec)


@dataclass(frozen=True)
class HoldWipeExpertSpec:
    press_depth_m: float = 0.05
    stroke_speed_mps: float = 0.10
    timing_jitter: float = 0.1
    path_jitter_m: float = 0.006


@dataclass(frozen=True, kw_only=True)
class HoldAndWipeSpec(TaskSpec):
    scene: HoldAndWipeScene
    expert: HoldWipeExpertSpec = field(default_factory=HoldWipeExpertSpec)


# ----------------------------------------------------------------------------- box_lift
@dataclass(frozen=True)
class BoxLiftScene:
    box_size_m: Range = field(default=Range(0.20, 0.30), metadata={"min": 0.05})  # each side, seeded
    box_mass_kg: Range = field(default=Range(0.3, 1.0), metadata={"min": 0.01})
    box_friction: float = field(default=1.0, metadata=_POS)
    box_rear_x_m: Range = Range(0.265, 0.285)  # world x of the box near face (clear of the squatting knees)
    stand_height_m: Range = field(default=Range(0.25, 0.35), metadata=_POS)  # top of the stand
    stand_half_m: float = 0.07  # half side of the stand's square top (smaller than the box)
    table_height_m: Range = field(default=Range(0.50, 0.55), metadata=_POS)
    table_center_m: tuple[float, float] = (-0.05, 0.48)  # world xy: 90 deg to the robot's left
    table_half_m: tuple[float, float] = (0.20, 0.20)  # half sizes x, y of the table top
    mass_colour_range_kg: tuple[float, float] = (0.2, 2.0)  # light (pale) .. heavy (dark red)


@dataclass(frozen=True)
class BoxLiftSuccess:
    height_tol_m: float = 0.02  # box bottom within this of the table top
    edge_margin_m: float = 0.0  # box centre at least this far inside the table top
    max_speed_mps: float = 0.05  # "resting"
    release_s: float = 0.5  # no hand contact for this long
    lift_m: float = 0.03  # counts as lifted off the stand


@dataclass(frozen=True)
class BoxExpertSpec:
    squeeze_m: float = 0.10  # wrist targets inside each box side (squeeze force ~ depth / (1/k))
    # operator's rule by eye: 1/k = compliance_mass / mass (a heavier box needs a stiffer hand), clipped
    compliance_mass: float = field(default=0.01, metadata=_POS)  # [kg m/N]
    compliance_clip: tuple[float, float] = (0.002, 0.05)  # [m/N]
    grasp_below_top_m: float = 0.035  # wrist sites this far below the box top
    grasp_x_ahead_m: float = 0.05  # wrist sites this far ahead of the box centre (clipped to the reach)
    lean_rad: float = 0.30  # forward torso pitch (waist) while reaching down to the box
    carry_clearance_m: float = 0.08  # box bottom above the table top while carrying
    carry_bottom_min_m: float = 0.60  # and above this (the knees swing when stepping)
    # 'waist': turn the upper body 90 deg (waist yaw, feet planted, no base assist needed);
    # 'step': turn the whole body with the planner's stepping gait (needs base_assist = 'walk')
    turn_mode: str = field(default="waist", metadata={"choices": ("waist", "step")})
    turn_time_s: float = field(default=3.0, metadata={"min": 0.5})  # waist turn duration
    place_reach_m: float = 0.06  # reach this much further over the table before lowering
    carry_frame: str = field(default="root", metadata={"choices": ("root", "path")})  # 'step': wrist targets frame
    turn_rate_rps: float = 0.5  # 'step': yaw rate
    squat_height_m: float = 0.50
    timing_jitter: float = 0.1
    path_jitter_m: float = 0.008


@dataclass(frozen=True, kw_only=True)
class BoxLiftSpec(TaskSpec):
    scene: BoxLiftScene
    success: BoxLiftSuccess = field(default_factory=BoxLiftSuccess)
    expert: BoxExpertSpec = field(default_factory=BoxExpertSpec)
