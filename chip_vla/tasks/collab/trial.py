"""One collaborative-grasp trial: seeded object pose, the plan, two G1s under global 3-point tracking, verdict.

Success: the object's centre at least ``lift_success_m`` above its resting height for the whole ``hold_s``
window (lifted >= 10 cm and held 5 s); with transport also moved >= ``moved_min_m`` and placed (resting on
the destination pedestal, hands off). Failure modes (first cause wins): ``fell`` (a pelvis below 0.45 m or
tilted > 60 deg), ``knee_collision`` (a leg or the pelvis touched the object before the lift), ``pushed_away``
(the object moved > ``pushed_m`` sideways or tipped > 30 deg before it was lifted, or fell to the floor),
``slipped`` (otherwise: not held up through the window), ``not_placed`` (transport: held, not placed).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from chip_vla.runtime.control.controller import ControllerConfig, ImpedanceConfig, ModelBasedController
from chip_vla.runtime.control.global_tracking import (
    GlobalCommand,
    GlobalTrackingConfig,
    GlobalTrackingController,
    PoseNoiseConfig,
)
from chip_vla.runtime.g1 import G1Model, G1ModelConfig, build_model
from chip_vla.runtime.sim.multi import MultiControlLoop, MultiG1Sim, RobotPlacement, build_multi_spec
from chip_vla.runtime.sim.physics import BaseAssistConfig
from chip_vla.tasks.collab.objects import OBJECT_BODY, PEDESTAL_BODY, CollabObject, CollabScene, get_object
from chip_vla.tasks.collab.planner import GraspConfig, GraspPlan, RobotGeometry, plan_grasp
from chip_vla.tasks.collab.script import ScriptConfig, Timeline, robot_timeline
from chip_vla.tasks.results import EpisodeResult

LEG_WORDS = ("hip", "knee", "ankle", "pelvis")
PALM_AXIS = np.array([0.0, 1.0, 0.0])  # hand-frame palm normal (box_lift's unidirectional axis)
# The script commands level wrists (hand x = the robot's forward, :func:`robot_timeline`), so the squeeze is
# along hand x: the unidirectional compliance acts there and the weight (vertical) and sideways slips meet
# the stiff directions. (An axis 45 deg off this makes the squeeze half stiff: K_xx = (k + k_max) / 2.)
PUSH_AXIS = np.array([1.0, 0.0, 0.0])


@dataclass(frozen=True)
class CollabConfig:
    """One evaluation setting of the collaborative grasp."""

    object: str = "box35"
    compliance: float = 0.04  # 1/k of all four hands [m/N]; 0 = stiff
    start_back_m: float = 0.30  # robots start this far behind their planned stance (they walk in) [m]
    pose_jitter_m: float = 0.03  # seeded object position variation, uniform +- [m]
    yaw_jitter_rad: float = 0.10  # seeded object yaw variation, uniform +- [rad]
    unidirectional: bool = True  # compliant along the palm normal only (the paper's real robot)
    # "world": the compliant axis of each hand is its planned contact normal in the world frame (re-expressed in the
    # measured hand frame every step); "hand": hand x (PUSH_AXIS), so a hand's orientation error tilts it
    squeeze_axis: str = "hand"
    comfort_reach: float = 0.46  # GlobalTrackingConfig.comfort_reach: wrists beyond it pull the robot (walk) [m]
    walk_deadband_m: float = 0.04  # GlobalTrackingConfig.deadband_m: root errors below it are not walked [m]
    path_root_offset: bool = False  # GlobalTrackingConfig.path_root_offset (the 3.9 cm root-vs-path offset fix)
    cross_stiffness: float = 0.0  # ImpedanceConfig.cross_stiffness: across the squeeze axis [N/m] (0: k_max)
    hand_max_force: float = 40.0  # the wrist spring's force bound (ImpedanceConfig.max_force) [N]
    hand_k_rot: float = 25.0  # wrist rotational stiffness (ImpedanceConfig.k_rot) [N m/rad]
    base_assist: str = "walk"  # the sim's base assist (BaseAssistConfig.mode): walking needs it (docs/tasks.md), reported
    assist_release_ramp_s: float = 0.0  # 'walk': the band softens over this long after its release (0: off at once)
    # > 0: the script waits at the end of the approach (hands out at the pre-grasp points) until neither robot's base
    # assist has been on for stand_calm_s, at most this long [s]: the band's release then happens before the touch
    stand_gate_s: float = 0.0
    stand_calm_s: float = 1.0
    noise: PoseNoiseConfig = field(default_factory=PoseNoiseConfig)
    script: ScriptConfig = field(default_factory=ScriptConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)
    geometry: RobotGeometry = field(default_factory=RobotGeometry)  # the planner's robot model (stance, reach)
    lift_success_m: float = 0.10
    pushed_m: float = 0.08
    moved_min_m: float = 0.5
    dest_gap_m: float = 0.0  # transport: the destination pedestal top this far below the start's [m]

    def grasp_config(self) -> GraspConfig:
        from dataclasses import replace

        return replace(self.grasp, compliance=self.compliance)


def seeded_object(cfg: CollabConfig, seed: int) -> CollabObject:
    rng = np.random.default_rng(seed)
    dx, dy = rng.uniform(-cfg.pose_jitter_m, cfg.pose_jitter_m, 2)
    return get_object(cfg.object).with_pose((dx, dy), float(rng.uniform(-cfg.yaw_jitter_rad, cfg.yaw_jitter_rad)))


def placements(plan: GraspPlan, back: float) -> list[RobotPlacement]:
    out = []
    for r in plan.robots:
        fwd = np.array([np.cos(r.yaw), np.sin(r.yaw)])
        xy = r.pelvis_xy - back * fwd
        out.append(RobotPlacement((float(xy[0]), float(xy[1])), float(r.yaw)))
    return out


class CollabWorld:
    """The compiled two-robot scene of one object (reused across trials: poses are set per trial)."""

    def __init__(self, cfg: CollabConfig, g1: G1Model | None = None):
        self.cfg = cfg
        obj = get_object(cfg.object).with_pose((0.0, 0.0), 0.0)
        plan = plan_grasp(obj, cfg.grasp_config(), cfg.geometry)
        self.scene = CollabScene(obj, transport_m=cfg.script.transport_m)
        self.model = build_multi_spec(placements(plan, cfg.start_back_m), G1ModelConfig(), self.scene).compile()
        self.g1 = g1 or build_model()
        m = self.model
        self.obj_body = m.body(OBJECT_BODY).id
        self.obj_qpos = int(m.jnt_qposadr[m.body_jntadr[self.obj_body]])
        self.ped_bodies = [b for b in range(m.nbody) if m.body(b).name.startswith(PEDESTAL_BODY)]
        self.ped_pos0 = {b: m.body_pos[b].copy() for b in self.ped_bodies}


def _tilt(R: np.ndarray) -> float:
    return float(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))


def run_collab_trial(world: CollabWorld, seed: int, episode_ix: int = 0, video: str | None = None,
                     time_limit_s: float | None = None, trace: list | None = None) -> tuple[EpisodeResult, dict]:
    """One seeded trial; returns the episode result and the per-hand contact forces (4 hands).

    ``trace``: a list that receives one dict per control step (time, phase, object pose, per-hand contact force,
    measured and commanded wrist positions, world frame) for diagnosis."""
    t_wall = time.perf_counter()
    cfg, m = world.cfg, world.model
    obj = seeded_object(cfg, seed)
    plan = plan_grasp(obj, cfg.grasp_config(), cfg.geometry)  # UngraspableError before any simulation
    for b in world.ped_bodies:  # move the pedestal(s) with the object
        m.body_pos[b] = world.ped_pos0[b] + np.array([obj.pos[0], obj.pos[1], 0.0])
    pls = placements(plan, cfg.start_back_m)
    sim = MultiG1Sim(m, pls, assist=BaseAssistConfig(mode=cfg.base_assist), assist_release_ramp_s=cfg.assist_release_ramp_s)
    q = sim.home_qpos.copy()
    q[world.obj_qpos:world.obj_qpos + 3] = obj.pos
    q[world.obj_qpos + 3:world.obj_qpos + 7] = [np.cos(obj.yaw / 2), 0.0, 0.0, np.sin(obj.yaw / 2)]
    sim.home_qpos = q
    imp = ImpedanceConfig(unidirectional=cfg.unidirectional, axis=tuple(PUSH_AXIS), max_force=cfg.hand_max_force,
                          k_rot=cfg.hand_k_rot, cross_stiffness=cfg.cross_stiffness)
    ccfg = ControllerConfig(impedance=imp)
    gcfgs = [GlobalTrackingConfig(noise=PoseNoiseConfig(**{**cfg.noise.describe(), "seed": seed * 2 + i}),
                                  comfort_reach=cfg.comfort_reach, deadband_m=cfg.walk_deadband_m,
                                  path_root_offset=cfg.path_root_offset)
             for i in range(2)]
    ctrls = [GlobalTrackingController(ModelBasedController(world.g1, ccfg), gcfgs[i]) for i in range(2)]
    loop = MultiControlLoop(sim, ctrls, world.g1)
    loop.reset()
    # settle the object on its support before anything moves
    timelines: list[Timeline] = []
    for i, c in enumerate(ctrls):
        pr = sim.proprio(i)
        start = c.hold_command(pr).targets
        timelines.append(robot_timeline(start, (pr.base_pos.copy(), pls[i].yaw), plan.robots[i], cfg.compliance,
                                        cfg.script, PALM_AXIS, place_drop_m=cfg.dest_gap_m))
    end = max(t.end for t in timelines)
    t_gate = max(k.t for tl in timelines for k in tl.keys if k.phase == "approach")
    gate_done = cfg.stand_gate_s <= 0
    calm = waited = 0.0  # the script's clock is t - waited
    squeeze_axes = [r.normals.copy() if cfg.unidirectional and cfg.squeeze_axis == "world" else None
                    for r in plan.robots]
    limit = end + 1.0 + max(cfg.stand_gate_s, 0.0) if time_limit_s is None else time_limit_s
    d = sim.d
    hand_bodies = [{s.wrist_bodies[0]} for s in sim.slots] + [{s.wrist_bodies[1]} for s in sim.slots]
    hand_bodies = [hand_bodies[0], hand_bodies[2], hand_bodies[1], hand_bodies[3]]  # r0 L, r0 R, r1 L, r1 R
    leg_bodies = set()
    for s in sim.slots:
        leg_bodies |= {b for b in s.bodies if any(w in m.body(b).name for w in LEG_WORDS)}
    obj_set = {world.obj_body}
    z0 = float(d.xpos[world.obj_body][2])
    xy0 = d.xpos[world.obj_body][:2].copy()
    preview = gcfgs[0].preview_s
    peak = np.zeros(4)
    fsum, fcount = np.zeros(4), np.zeros(4)
    knee_t = None
    fell_t = None
    pushed = None
    hold_ok, hold_steps, lifted_ever = True, 0, False
    held_s = 0.0  # how long into the hold window the object stayed lifted [s]
    renderer = writer = None
    if video:
        from chip_vla.runtime.sim.render import Mp4Writer

        renderer = mujoco.Renderer(m, 360, 480)
        writer = Mp4Writer(video, fps=10.0)
    n = int(round(limit / loop.control_dt))
    phase = "settle"
    progress = 0.0
    sum_reward = 0.0
    assist_s = 0.0  # simulated time the base assist of either robot was engaged [s]
    try:
        for step in range(n):
            t = step * loop.control_dt
            t_script = t - waited
            if not gate_done and t_script >= t_gate:
                calm = 0.0 if any(sim.assist_active) else calm + loop.control_dt
                if calm >= cfg.stand_calm_s or waited >= cfg.stand_gate_s:
                    gate_done = True
                else:
                    waited += loop.control_dt
                    t_script = t - waited
            cmds = []
            for tl in timelines:
                g, phase, comp = tl.at(t_script)
                gp, _, _ = tl.at(t_script + preview)
                cmds.append(GlobalCommand(g, np.full(2, comp), np.zeros(2), gp, squeeze_axes[len(cmds)]))
            loop.step([lambda c, p, cm=cm: c.step_global(cm, p) for cm in cmds])
            assist_s += loop.control_dt * float(any(sim.assist_active))
            zc = float(d.xpos[world.obj_body][2])
            rise = zc - z0
            fk = np.zeros(4)
            for k in range(4):
                f = sim.contact_force(hand_bodies[k], obj_set)
                fk[k] = f
                peak[k] = max(peak[k], f)
                if f > 0.1:
                    fsum[k] += f
                    fcount[k] += 1
            before_lift = phase in ("settle", "walk", "approach", "touch", "grasp")
            if knee_t is None and before_lift and sim.contact_force(leg_bodies, obj_set) > 0.5:
                knee_t = t
            for s in sim.slots:
                if fell_t is None and (d.xpos[s.root_body][2] < 0.45 or _tilt(d.xmat[s.root_body].reshape(3, 3))
                                       > np.deg2rad(60)):
                    fell_t = t
            moved = float(np.linalg.norm(d.xpos[world.obj_body][:2] - xy0))
            lifted_ever |= rise >= cfg.lift_success_m
            # pushed away: displaced / tipped before the lift, or knocked off without ever being lifted (an object
            # that was lifted and then dropped slipped)
            if pushed is None and not lifted_ever and (
                    (before_lift and (moved > cfg.pushed_m or _tilt(d.xmat[world.obj_body].reshape(3, 3)) > 0.5))
                    or zc < 0.5 * obj.centre_height):
                pushed = t
            if phase == "hold":
                hold_steps += 1
                hold_ok &= rise >= cfg.lift_success_m
                held_s += loop.control_dt * float(hold_ok)
            progress = max(progress, 0.5 * float(np.clip(rise / cfg.lift_success_m, 0, 1)))
            sum_reward += progress
            if trace is not None:
                f6 = np.zeros(6)
                touching = {}
                for kc in range(d.ncon):
                    con = d.contact[kc]
                    b1, b2 = m.geom_bodyid[con.geom1], m.geom_bodyid[con.geom2]
                    if world.obj_body in (b1, b2):
                        other = m.body(b2 if b1 == world.obj_body else b1).name
                        mujoco.mj_contactForce(m, d, kc, f6)
                        touching[other] = touching.get(other, 0.0) + abs(f6[0])
                trace.append({"touching": touching, "t": t, "phase": phase, "obj_pos": d.xpos[world.obj_body].copy(),
                              "obj_R": d.xmat[world.obj_body].reshape(3, 3).copy(), "force": fk,
                              "wrist_w": np.concatenate([sim.three_point_w(i)[0][1:3] for i in range(2)]),
                              "wrist_R": np.concatenate([sim.three_point_w(i)[1][1:3] for i in range(2)]),
                              "wrist_cmd": np.concatenate([c.targets.wrist_pos for c in cmds]),
                              "pelvis": np.stack([d.xpos[s.root_body].copy() for s in sim.slots]),
                              "pelvis_R": np.stack([d.xmat[s.root_body].reshape(3, 3).copy() for s in sim.slots]),
                              "stepping": [bool(c.diag.planner.stepping) for c in ctrls], "assist": list(sim.assist_active),
                              "base_cmd": [(c.last_base.vx, c.last_base.vy, c.last_base.yaw_rate, c.last_base.height)
                                           for c in ctrls],
                              "q": np.stack([sim.proprio(i).q for i in range(2)]),
                              "q_ref": np.stack([c.local.diag.q_ref.copy() for c in ctrls]),
                              "saturated": np.stack([c.local.diag.saturated.copy() for c in ctrls]),
                              "tgt_r": np.concatenate([c.local.diag.wrist_target_r for c in ctrls]),
                              "ikref_r": np.stack([c.local.ik.pose_r(c.local.ik.site[n])[0] for c in ctrls
                                                   for n in ("left_wrist", "right_wrist")]),
                              "meas_r": np.concatenate([(sim.three_point_w(i)[0][1:3] - d.xpos[s.root_body])
                                                        @ d.xmat[s.root_body].reshape(3, 3)
                                                        for i, s in enumerate(sim.slots)])})
            if writer is not None and step % 10 == 0:
                renderer.update_scene(d, camera="scene")
                writer.write(renderer.render())
            if fell_t is not None:
                break
    finally:
        if writer is not None:
            writer.close()
        if renderer is not None:
            renderer.close()
    held = hold_ok and hold_steps > 0 and fell_t is None
    moved_final = float(np.linalg.norm(d.xpos[world.obj_body][:2] - xy0))
    placed = True
    if cfg.script.transport_m > 0:
        v = float(np.linalg.norm(d.cvel[world.obj_body][3:]))
        rest = obj.centre_height - cfg.dest_gap_m
        hands_off = all(sim.contact_force(h, obj_set) < 0.5 for h in hand_bodies)
        placed = moved_final >= cfg.moved_min_m and abs(float(d.xpos[world.obj_body][2]) - rest) < 0.03 \
            and v < 0.1 and hands_off
    success = held and placed
    if held:
        progress = max(progress, 0.75 if cfg.script.transport_m > 0 else 1.0)
    if success:
        progress = 1.0
    mode = None
    if not success:
        if fell_t is not None:
            mode = "fell"
        elif knee_t is not None:
            mode = "knee_collision"
        elif pushed is not None:
            mode = "pushed_away"
        elif not held:
            mode = "slipped"
        else:
            mode = "not_placed"
    reason = None if success else (f"knee/leg touched the object at t={knee_t:.2f} s" if mode == "knee_collision"
                                   else f"max rise {progress:.2f}")
    mean = np.where(fcount > 0, fsum / np.maximum(fcount, 1), 0.0)
    res = EpisodeResult(
        episode_ix=episode_ix, seed=seed, success=bool(success), sum_reward=float(sum_reward),
        max_reward=float(progress), time_s=float(d.time), failure_mode=mode, reason=reason,
        peak_contact_force_n=(float(max(peak[0], peak[2])), float(max(peak[1], peak[3]))),
        mean_contact_force_n=(float(max(mean[0], mean[2])), float(max(mean[1], mean[3]))),
        base_assist_active_s=float(assist_s),
        layout={"object": obj.name, "object_xy": list(obj.pos[:2]), "object_yaw": obj.yaw, "mass_kg": obj.mass,
                "plan": plan.summary(), "start_back_m": cfg.start_back_m, "moved_m": moved_final,
                "knee_contact_t": knee_t, "lifted_ever": lifted_ever,
                "held_s": held_s},
        wall_s=time.perf_counter() - t_wall, video=video)
    hands = {"peak_n": peak.round(3).tolist(), "mean_n": mean.round(3).tolist(),
             "order": ["r0_left", "r0_right", "r1_left", "r1_right"]}
    return res, hands
