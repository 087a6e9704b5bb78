"""Scripted teleoperator of ``wipe_whiteboard``: walk up, grasp the wiper from its tray, wipe, step closer when needed.

The wiping itself is :class:`~chip_vla.tasks.expert_wipe.WipingExpert`'s (raster strokes pressed compliantly).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from chip_vla.tasks import props
from chip_vla.tasks.expert_base import DT
from chip_vla.tasks.expert_wipe import (
    MAX_LEAN_RAD,
    MAX_PAD_OFFSET_M,
    MAX_STEPS,
    MIN_STANCE_M,
    SHOULDER_ABOVE_WAIST_M,
    STEP_MAX_M,
    STEP_MIN_M,
    STEP_OVERSHOOT_M,
    WIPE_STANCE_M,
    WipingExpert,
)


class WipeWhiteboardExpert(WipingExpert):
    def bring_within_reach(self, uv: np.ndarray, height: float) -> Iterator[None]:
        """Step (planner + base assist 'walk') toward the farthest of the cells ``uv`` when its pressed wrist
        target lies beyond the right arm's reach sphere: the gait's stance is only good to ~5-10 cm, and an
        operator steps closer rather than wiping at arm's length. Lifts the pad off first and presses it in
        again after (the compliance it had is restored); at most :data:`MAX_STEPS` per episode."""
        if self.n_steps >= MAX_STEPS:
            return
        excess = max((self.reach_excess(c, height) for c in uv), key=lambda e: float(np.linalg.norm(e)))
        Rr = self.root_pose()[1]
        step = (Rr @ excess)[:2]
        n = float(np.linalg.norm(step))
        if n < STEP_MIN_M:
            return
        step *= min(n + STEP_OVERSHOOT_M, STEP_MAX_M) / n
        sc = self.spec.scene
        root_x = float(self.env.d.xpos[self.env.g1.root_body][0])
        step[0] = min(step[0], sc.board_x_m - MIN_STANCE_M - root_x)
        if float(np.linalg.norm(step)) < STEP_MIN_M:
            return
        self.n_steps += 1
        phase, comp = self.phase, float(self.comp[self.hand])
        pressing = comp > 0.0
        if pressing:
            yield from self.lift_off(max(-height, 0.0), self.T(0.6))
        self.phase = "step"
        # back the pad off the board by the step toward it (plus a margin), then carry it with the path frame
        _, R = self.board_frame()
        back = self.wrist_in(self.hand, "world") + R[:, 2] * (0.04 + max(step[0], 0.0))
        yield from self.move(self.T(0.8), {self.hand: (back, "world")})
        self.hold_in("path")
        goal = self.path_pose()[0][:2] + step
        yield from self.walk_to(goal, 0.10)
        self.hold_in("world")
        # back to hovering 3 cm over where the pad is, stiff
        yield from self.move(self.T(0.8), {self.hand: (self.site_for_pad(self.pad_target_w(self.pad_uv(), 0.03)),
                                                       "world")})
        self.stiffen()
        self.phase = phase
        if pressing:
            self.comp[self.hand] = comp
            yield from self.press_in(self.pad_uv(), max(-height, 0.0), self.T(0.6))

    def grasp_wiper(self) -> Iterator[None]:
        """Stiff right hand over the handle (fist along it, from above), close, wait for the weld."""
        env = self.env
        d = env.d
        cap_g = props.geom_id(env.m, "right_hand_collision")
        handle = d.geom_xpos[self.handle_g].copy()

        def site_for_capsule_at(p):
            return p + (d.site_xpos[self.site] - d.geom_xpos[cap_g])

        self.phase = "reach"
        self.set_wrist_rot(1, props.palm_flat_rotation(env.m, "right"), "world")
        above = handle + np.array([-0.04, 0.0, 0.12])
        yield from self.move(self.T(1.5), {1: (site_for_capsule_at(above), "world")})
        top = env.m.geom_size[self.handle_g][1]  # handle half height (its local y is world up)
        grasp_at = handle + np.array([-0.03, 0.0, top + 0.025])
        for _ in range(2):  # re-aim with the capsule offset of the current hand pose
            yield from self.move(self.T(0.8), {1: (site_for_capsule_at(grasp_at), "world")})
        self.phase = "grasp"
        self.close[1] = 1.0
        for _ in range(int(2.0 / DT)):
            if env.grasp.holding(1) == "wiper":
                break
            yield
        yield from self.wait(self.T(0.3))
        # keep the hand's world orientation of the grasp: the pad then faces the board as on the tray
        self.set_wrist_rot(1, d.site_xmat[self.site].reshape(3, 3).copy(), "world")
        self.capture_tool()

    def walk_to(self, goal_xy: np.ndarray, speed: float, tol: float = 0.02) -> Iterator[None]:
        """Walk (planner + base assist 'walk') until the planner's path (between the feet: it does not sway with
        the gait, and settles onto the measured feet) is within ``tol`` of ``goal_xy`` (world) in x and within
        ``1.5 tol`` laterally; the gait drifts sideways, so the lateral error is closed too."""
        env = self.env
        t_end = env.time_s + 30.0
        while env.time_s < t_end:
            p, R = self.path_pose()
            gap = R[:2, :2].T @ (np.asarray(goal_xy, float) - p[:2])  # root frame
            if abs(gap[0]) < tol and abs(gap[1]) < 1.5 * tol:
                break
            self.base.vx = float(np.sign(gap[0]) * np.clip(1.5 * abs(gap[0]), 0.08, speed)) if abs(gap[0]) >= tol else 0.0
            self.base.vy = float(np.sign(gap[1]) * np.clip(1.5 * abs(gap[1]), 0.05, 0.08)) if abs(gap[1]) >= tol else 0.0
            yield
        self.base.vx = self.base.vy = 0.0
        yield from self.wait(self.T(3.0))  # the base assist lets go 1.5 s after the motion; the stance settles

    def script(self) -> Iterator[None]:
        self.setup_geometry()
        self.n_steps = 0
        env, ex, sc = self.env, self.spec.expert, self.spec.scene
        self.comp[:] = [self.spec.compliance.left, 0.0]
        # walk up to the board: closed loop on the pelvis x (planner + base assist 'walk')
        self.phase = "walk"
        # the work spot: in front of the board's centre, work_distance_m back from it
        work = np.array([sc.board_x_m - ex.work_distance_m, 0.0]) + self.jitter(2)
        yield from self.walk_to(work, ex.walk_speed_mps)
        # the feet land a little short of the plan and the path settles onto them: re-walk once if still off
        err = self.path_pose()[0][:2] - work
        if abs(err[0]) > 0.03 or abs(err[1]) > 0.045:
            yield from self.walk_to(work, 0.15)
        # the stance is only as precise as the gait: lean the torso toward the board by what is left (the
        # controller's reach envelope follows the shoulders), as an operator leans in instead of re-stepping
        dist = sc.board_x_m - float(env.d.xpos[env.g1.root_body][0])
        lean = float(np.clip((dist - WIPE_STANCE_M) / SHOULDER_ABOVE_WAIST_M, 0.0, MAX_LEAN_RAD))
        if lean > 0.02:
            self.phase = "lean"
            yield from self.move(self.T(1.0), head=self.lean(lean))
        self.phase = "reach"
        handle = env.d.geom_xpos[self.handle_g].copy()
        self.set_wrist_rot(1, props.palm_flat_rotation(env.m, "right"), "world")
        yield from self.move(self.T(1.5), {1: (handle + np.array([-0.15, 0.0, 0.15]), "world")})
        for _ in range(3):  # a good grasp holds the pad next to the fist; otherwise open and retry
            yield from self.grasp_wiper()
            if env.grasp.holding(1) == "wiper" and np.linalg.norm(self.pad_in_site) < MAX_PAD_OFFSET_M:
                break
            self.phase = "regrasp"
            self.close[1] = 0.0
            self.stiffen()
            yield from self.move(self.T(1.0), {1: (self.wrist_in(1, "world") + np.array([-0.05, 0.0, 0.08]), "world")})
        self.phase = "lift"
        lift = self.wrist_in(1, "world") + np.array([-0.03, 0.0, 0.10])
        yield from self.move(self.T(1.0), {1: (lift, "world")})
        yield from self.wipe(ex.press_depth_m, ex.stroke_speed_mps)
        self.phase = "done"
        self.comp[1] = 0.0
        while True:
            yield
