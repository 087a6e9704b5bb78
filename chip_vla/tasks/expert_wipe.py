"""Scripted teleoperators of the wiping tasks: raster strokes over the remaining ink, pressed compliantly.

Both experts wipe the same way (:meth:`WipingExpert.wipe`): rows across the remaining ink cells in
the board's surface coordinates, the pad pressed ``press_depth_m`` behind the surface (the contact
force is about depth / (1/k) plus the share of the tool's weight along the normal) with the wiping
hand at 1/k 0.05, passes repeated over the cells still left. The pad's target is closed-loop on the
privileged board pose (the small board moves with the holding hand) and on the pad's measured
tangential error (an operator watching the pad corrects the sag of a compliant hand).

``wipe_whiteboard``: walk up (planner + base assist 'walk'), stand, reach the wiper's handle with a
stiff right hand (1/k 0), close the hand (the grasp assist welds it), lift it off the ledge, switch to
1/k 0.05 and wipe. ``hold_and_wipe``: the board (left hand, 1/k 0.001) and the wiper (right hand) are in
hand at reset; hover stiff, switch to 0.05, wipe.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from chip_vla.tasks import props
from chip_vla.tasks.expert_base import DT, ScriptedExpert

WIPE_COMPLIANCE = 0.05
HOVER_COMPLIANCE = 0.0  # moving the tool between strokes (0.01 measured worse on seeds 1 and 18)
PRESS_FORCE_N = 2.5  # contact force the expert aims for while wiping (erasing needs > 1 N)
MAX_PAD_OFFSET_M = 0.12  # pad centre further than this from the wrist site: the grasp slipped, retry
PRESS_GAIN = 0.004  # [m/N] per action: deeper target when the pad presses too lightly
ROW_OVERLAP = 0.7  # row spacing = overlap * pad width


class WipingExpert(ScriptedExpert):
    """Shared wiping strokes (right hand holds the wiper)."""

    hand = 1

    def setup_geometry(self) -> None:
        env = self.env
        m = env.m
        self.board_b = env.g1.body("board")
        self.surface_g = props.geom_id(m, "board_surface")
        self.pad_g = props.geom_id(m, "wiper_pad")
        self.handle_g = props.geom_id(m, "wiper_handle")
        self.site = env.g1.site("right_wrist")
        self.pad_half = m.geom_size[self.pad_g].copy()
        self.surf_half_t = float(m.geom_size[self.surface_g][2])

    # ------------------------------------------------------------------ geometry (world frame)
    def board_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """Surface origin (board centre on its surface) and axes (u, v, n) as columns."""
        d = self.env.d
        R = d.geom_xmat[self.surface_g].reshape(3, 3)
        return d.geom_xpos[self.surface_g] + R[:, 2] * self.surf_half_t, R

    def pad_target_w(self, uv: np.ndarray, height: float) -> np.ndarray:
        """Where the pad centre should be: above surface point ``uv`` by ``height`` (< 0: pressed in)."""
        o, R = self.board_frame()
        return o + R[:, 0] * uv[0] + R[:, 1] * uv[1] + R[:, 2] * (self.pad_half[2] + height)

    def pad_uv(self) -> np.ndarray:
        o, R = self.board_frame()
        return (R.T @ (self.env.d.geom_xpos[self.pad_g] - o))[:2]

    def capture_tool(self) -> None:
        """Remember where the pad sits in the wrist-site frame (fixed while the weld holds)."""
        d = self.env.d
        R = d.site_xmat[self.site].reshape(3, 3)
        self.pad_in_site = R.T @ (d.geom_xpos[self.pad_g] - d.site_xpos[self.site])

    def site_for_pad(self, pad_w: np.ndarray) -> np.ndarray:
        """Wrist-site target that puts the pad at ``pad_w`` with the hand at its *commanded* orientation."""
        w = self.wrists[self.hand]
        R_des = self.convert_rot(w.rot, w.rot_frame, "world")
        return pad_w - R_des @ self.pad_in_site

    def remaining_uv(self) -> np.ndarray:
        ink = self.env.ink
        o, R = self.board_frame()
        return (ink.cell_positions_w() - o) @ R[:, :2]

    # ------------------------------------------------------------------ strokes
    def plan_rows(self, uv: np.ndarray) -> list[tuple[float, float, float]]:
        """Rows (u, v_from, v_to) covering the cells ``uv``; the pad's long side (local x) runs along v."""
        half_w = self.pad_half[1]  # pad width (local y) lies along u
        half_l = self.pad_half[0]
        step = 2 * half_w * ROW_OVERLAP
        rows = []
        u = float(uv[:, 0].min()) + 0.3 * half_w
        while u <= uv[:, 0].max() + 0.3 * half_w + 1e-9:
            sel = uv[np.abs(uv[:, 0] - u) <= half_w * 0.95]
            if len(sel):
                lo, hi = float(sel[:, 1].min()) + 0.6 * half_l, float(sel[:, 1].max()) - 0.6 * half_l
                if lo > hi:
                    lo = hi = 0.5 * (lo + hi)
                rows.append((u, lo, hi))
            u += step
        for i in range(1, len(rows), 2):  # boustrophedon
            u, a, b = rows[i]
            rows[i] = (u, b, a)
        return rows

    def track_pad(self, uv: np.ndarray, height: float, gain: float) -> None:
        """Set the wiping wrist's world target so the pad goes to (uv, height).

        ``gain`` integrates the pad's measured tangential error (the sag of a compliant hand, the tool's
        weight); while hovering (``height`` >= 0) the error along the normal is integrated as well, so a
        stiff hand does not drag the pad over the board.
        """
        o, R = self.board_frame()
        pad = R.T @ (self.env.d.geom_xpos[self.pad_g] - o)
        err = np.array([uv[0] - pad[0], uv[1] - pad[1], 0.0])
        if height >= 0.0:
            err[2] = (self.pad_half[2] + height) - pad[2]
            self.press = 0.0
        else:  # pressing: regulate the pad's contact force (the operator feels/sees the wiper bite)
            f = self.env.ink.last_force_n
            self.press = float(np.clip(self.press + PRESS_GAIN * (PRESS_FORCE_N - f), -0.03, 0.10))
            height -= self.press
        g = np.array([gain, gain, max(gain, 0.05) if height >= 0.0 else 0.0])
        self.sag = np.clip(self.sag + g * np.clip(err, -0.05, 0.05), -0.12, 0.12)
        goal = self.site_for_pad(self.pad_target_w(uv, height) + R @ self.sag)
        self.set_wrist(self.hand, goal, "world")

    def stiffen(self, compliance: float | None = None) -> None:
        """Switch the wiping hand to ``compliance`` (default :data:`HOVER_COMPLIANCE`) at its measured pose:
        no jump toward a stale target."""
        d = self.env.d
        self.set_wrist(self.hand, d.site_xpos[self.site].copy(), "world")
        self.comp[self.hand] = HOVER_COMPLIANCE if compliance is None else compliance
        self.sag = np.zeros(3)
        self.press = 0.0

    def lift_off(self, depth: float, seconds: float) -> Iterator[None]:
        """Compliant, from pressed to hovering 3 cm over where the pad is, then stiffen."""
        uv = self.pad_uv()
        n = max(1, int(round(seconds / DT)))
        for i in range(1, n + 1):
            self.track_pad(uv, -depth + (depth + 0.03) * i / n, 0.0)
            yield
        yield from self.wait(0.3)
        self.stiffen()

    def glide(self, uv_from: np.ndarray, uv_to: np.ndarray, height: float, speed: float,
              gain: float) -> Iterator[None]:
        n = max(1, int(np.ceil(np.linalg.norm(uv_to - uv_from) / (speed * DT))))
        for i in range(1, n + 1):
            s = i / n
            self.track_pad((1 - s) * uv_from + s * uv_to, height, gain)
            yield

    def scrub(self, depth: float, speed: float) -> Iterator[None]:
        """Spot-clean: press the pad's centre onto each remaining cell and rub along v."""
        for cell in self.remaining_uv()[np.argsort(self.remaining_uv()[:, 1])]:
            if self.env.ink.n_left == 0:
                return
            here = self.pad_uv()
            yield from self.glide(here, cell, -depth, speed, 0.02)
            for dv in (0.025, -0.025, 0.0):
                yield from self.glide(self.pad_uv(), cell + np.array([0.0, dv]), -depth, speed * 0.6, 0.02)

    def wipe(self, depth: float, speed: float, raster_passes: int = 2) -> Iterator[None]:
        """Raster passes over the ink, then spot-cleaning of what is left, until no ink is left."""
        self.sag = np.zeros(3)
        self.press = 0.0
        n_pass = 0
        while True:
            uv = self.remaining_uv()
            if len(uv) == 0:
                return
            n_pass += 1
            if n_pass > raster_passes:
                self.phase = "scrub"
                self.comp[self.hand] = WIPE_COMPLIANCE
                yield from self.scrub(depth * (1.0 + 0.2 * (n_pass - raster_passes)), speed)
                continue
            rows = self.plan_rows(uv)
            u0, a0, _ = rows[0]
            start = np.array([u0, a0]) + self.jitter(2)
            # hover over the first row stiff, then switch to compliant and press in
            self.phase = "approach"
            self.stiffen()
            yield from self.glide(self.pad_uv(), start, 0.03, speed * 1.5, 0.0)
            self.phase = "wipe"
            self.comp[self.hand] = WIPE_COMPLIANCE
            n = int(round(self.T(0.6) / DT))
            for i in range(1, n + 1):
                self.track_pad(start, 0.03 + (-depth - 0.03) * i / n, 0.0)
                yield
            here = start
            for u, a, b in rows:
                row_a, row_b = np.array([u, a]), np.array([u, b])
                yield from self.glide(here, row_a, -depth, speed, 0.02)
                yield from self.glide(row_a, row_b, -depth, speed, 0.02)
                here = row_b
                if self.env.ink.n_left == 0:
                    return
            # lift off before the next pass
            yield from self.lift_off(depth, self.T(0.6))


class HoldAndWipeExpert(WipingExpert):
    def script(self) -> Iterator[None]:
        self.setup_geometry()
        self.capture_tool()
        ex = self.spec.expert
        self.close[:] = 1.0
        self.comp[:] = [self.spec.compliance.left, 0.0]
        # the left wrist stays where it held the board at reset (root frame, stiff)
        self.phase = "hold"
        yield from self.wait(self.T(0.5))
        yield from self.wipe(ex.press_depth_m, ex.stroke_speed_mps)
        self.phase = "done"
        self.comp[1] = 0.0
        while True:
            yield


class WipeWhiteboardExpert(WipingExpert):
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

    def walk_to_x(self, x_goal: float, speed: float, tol: float = 0.02) -> Iterator[None]:
        """Walk forward/backward (planner + base assist 'walk') until the pelvis x is within ``tol``."""
        env = self.env
        t_end = env.time_s + 30.0
        while env.time_s < t_end:
            gap = x_goal - env.d.xpos[env.g1.root_body][0]
            if abs(gap) < tol:
                break
            self.base.vx = float(np.sign(gap) * np.clip(1.5 * abs(gap), 0.08, speed))
            yield
        self.base.vx = 0.0
        yield from self.wait(self.T(3.0))  # the base assist lets go 1.5 s after the motion; the stance settles

    def script(self) -> Iterator[None]:
        self.setup_geometry()
        env, ex, sc = self.env, self.spec.expert, self.spec.scene
        self.comp[:] = [self.spec.compliance.left, 0.0]
        # walk up to the board: closed loop on the pelvis x (planner + base assist 'walk')
        self.phase = "walk"
        work_x = sc.board_x_m - ex.work_distance_m + self.jitter(1)[0]
        yield from self.walk_to_x(work_x, ex.walk_speed_mps)
        # the stance may shift when the base assist lets go: re-walk (aiming off by the shift) until close
        goal = work_x
        for _ in range(1):
            err = env.d.xpos[env.g1.root_body][0] - work_x
            if abs(err) <= 0.03:
                break
            goal -= err
            yield from self.walk_to_x(goal, 0.15)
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
