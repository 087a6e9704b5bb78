"""Scripted teleoperators of the wiping tasks: raster strokes over the remaining ink, pressed compliantly.

Both experts wipe the same way (:meth:`WipingExpert.wipe`): rows across the remaining ink cells in
the board's surface coordinates, the pad pressed ``press_depth_m`` behind the surface (the contact
force is about depth / (1/k) plus the share of the tool's weight along the normal) with the wiping
hand at 1/k 0.05, then spot-cleaning of the cells still left at 1/k 0.02 (a stiffer hand follows the
pad's target). The pad force is regulated on its ~0.15 s average (an impact spike is not the pressing
force). The pad's target is closed-loop on the privileged board pose (the small board moves with the
holding hand) and on the pad's measured tangential error (an operator watching the pad corrects the
sag of a compliant hand).

``wipe_whiteboard``: walk up (planner + base assist 'walk'), stand, reach the wiper's handle with a
stiff right hand (1/k 0), close the hand (the grasp assist welds it), lift it off the ledge, switch to
1/k 0.05 and wipe; step closer (planner + base assist 'walk') when a remaining cell is out of reach.
``hold_and_wipe``: the board (left hand, 1/k 0.001) and the wiper (right hand) are in hand at reset;
hover stiff, switch to 0.05, wipe.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from chip_vla.tasks import props
from chip_vla.tasks.expert_base import DT, ScriptedExpert

WIPE_COMPLIANCE = 0.05
SCRUB_COMPLIANCE = 0.02  # spot-cleaning the last cells: a stiffer hand follows the pad target (see docs/tasks.md)
HOVER_COMPLIANCE = 0.0  # moving the tool between strokes (0.01 measured worse on seeds 1 and 18)
PRESS_FORCE_N = 2.5  # contact force the expert aims for while wiping (erasing needs > 1 N)
MAX_PAD_OFFSET_M = 0.12  # pad centre further than this from the wrist site: the grasp slipped, retry
PRESS_GAIN = 0.004  # [m/N] per action: deeper target when the pad presses too lightly
PRESS_FILTER = 0.3  # the force the regulation reacts to: exponential average over ~3 actions (0.15 s) ...
PRESS_ERR_MAX_N = 5.0  # ... and an error bounded to +-5 N (a 10 ms impact spike is not the pressing force)
ROW_OVERLAP = 0.7  # row spacing = overlap * pad width
WIPE_STANCE_M = 0.32  # pelvis-to-board distance the wiping reach is laid out for (leaning makes up the rest)
SHOULDER_ABOVE_WAIST_M = 0.25  # a torso lean of a [rad] moves the shoulders ~ a * this toward the board
MAX_LEAN_RAD = 0.30
REACH_MARGIN_M = 0.03  # keep the pressed wrist target this far inside the controller's reach sphere
STEP_MIN_M = 0.015  # wipe_whiteboard: step closer when a remaining cell's pressed target is this far out of reach
STEP_MAX_M = 0.12  # ... by at most this much per step
STEP_OVERSHOOT_M = 0.02  # ... aiming this much past the reach sphere's edge (the gait lands short)
MAX_STEPS = 3  # re-positioning steps per episode
MIN_STANCE_M = 0.30  # never step the pelvis closer than this to the board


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

    def reach_excess(self, uv: np.ndarray, height: float) -> np.ndarray:
        """How far (root-frame vector, [m]) the wrist target for the pad at ``uv`` lies beyond the reach
        sphere of the controller (less :data:`REACH_MARGIN_M`); zero when within reach."""
        centres, radius = self.env.loop.controller.reach_spheres()
        shoulder = centres[1]  # root frame
        _, R = self.board_frame()
        deeper = self.press if height < 0.0 else 0.0  # as track_pad: the force regulation's depth and the sag
        site_r = self.convert(self.site_for_pad(self.pad_target_w(uv, height - max(deeper, 0.0) - 0.02) + R @ self.sag),
                              "world", "root")
        v = site_r - shoulder
        n = float(np.linalg.norm(v))
        lim = radius - REACH_MARGIN_M
        return v * ((n - lim) / n) if n > lim else np.zeros(3)

    def bring_within_reach(self, uv: np.ndarray, height: float) -> Iterator[None]:
        """Hook: make the cells ``uv`` (N, 2) reachable (the held board of ``hold_and_wipe`` can be moved)."""
        return
        yield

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
            self.f_avg = 0.0
        else:  # pressing: regulate the pad's contact force (the operator feels/sees the wiper bite)
            self.f_avg += PRESS_FILTER * (self.env.ink.last_force_n - self.f_avg)
            err_f = float(np.clip(PRESS_FORCE_N - self.f_avg, -PRESS_ERR_MAX_N, PRESS_ERR_MAX_N))
            self.press = float(np.clip(self.press + PRESS_GAIN * err_f, -0.03, 0.10))
            height -= self.press
        g = np.array([gain, gain, max(gain, 0.05) if height >= 0.0 else 0.0])
        diag = self.env.loop.controller.diag
        if diag is not None and diag.target_clipped[1 + self.hand]:
            g[:] = 0.0  # the target is at the reach envelope: integrating the error would only wind up
        self.sag = np.clip(self.sag + g * np.clip(err, -0.05, 0.05), -0.12, 0.12)
        if height >= 0.0:  # hovering stiff: back off from the board, never push the target into it
            self.sag[2] = max(self.sag[2], 0.0)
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
        self.f_avg = 0.0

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

    def press_in(self, uv: np.ndarray, depth: float, seconds: float) -> Iterator[None]:
        """From hovering 3 cm over ``uv`` to pressed ``depth`` behind the surface, gradually: a target that jumps
        drives the arm through the reference's feed-forward, however soft the spring (the hand hits the board)."""
        n = max(1, int(round(seconds / DT)))
        for i in range(1, n + 1):
            self.track_pad(uv, 0.03 + (-depth - 0.03) * i / n, 0.0)
            yield

    def scrub(self, depth: float, speed: float) -> Iterator[None]:
        """Spot-clean: press the pad's centre onto each remaining cell and rub along v."""
        if self.env.ink.last_force_n < 0.5:  # hovering (after a lift-off): press in where the pad is first
            yield from self.press_in(self.pad_uv(), depth, self.T(0.6))
        for cell in self.remaining_uv()[np.argsort(self.remaining_uv()[:, 1])]:
            if self.env.ink.n_left == 0:
                return
            yield from self.bring_within_reach(cell[None], -depth)
            here = self.pad_uv()
            yield from self.glide(here, cell, -depth, speed, 0.02)
            for dv in (0.025, -0.025, 0.0):
                yield from self.glide(self.pad_uv(), cell + np.array([0.0, dv]), -depth, speed * 0.6, 0.02)

    def wipe(self, depth: float, speed: float, raster_passes: int = 2) -> Iterator[None]:
        """Raster passes over the ink, then spot-cleaning of what is left, until no ink is left."""
        self.sag = np.zeros(3)
        self.press = 0.0
        self.f_avg = 0.0
        n_pass = 0
        while True:
            uv = self.remaining_uv()
            if len(uv) == 0:
                return
            n_pass += 1
            if n_pass > raster_passes:
                self.phase = "scrub"
                self.comp[self.hand] = SCRUB_COMPLIANCE
                yield from self.scrub(depth * (1.0 + 0.2 * (n_pass - raster_passes)), speed)
                continue
            yield from self.bring_within_reach(uv, -depth)
            uv = self.remaining_uv()
            rows = self.plan_rows(uv)
            u0, a0, _ = rows[0]
            start = np.array([u0, a0]) + self.jitter(2)
            # hover over the first row stiff, then switch to compliant and press in
            self.phase = "approach"
            self.stiffen()
            yield from self.glide(self.pad_uv(), start, 0.03, speed * 1.5, 0.0)
            self.phase = "wipe"
            self.comp[self.hand] = WIPE_COMPLIANCE
            yield from self.press_in(start, depth, self.T(0.6))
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
    MAX_BOARD_SHIFT_M = 0.10  # how far the holding hand may bring the board toward the wiping hand

    def bring_within_reach(self, uv: np.ndarray, height: float) -> Iterator[None]:
        """Bring the board toward the wiping hand until the farthest of the cells ``uv`` is within its reach:
        the holding hand (stiff) moves the board, as an operator holds the board out to the wiper."""
        excess = max((self.reach_excess(c, height) for c in uv), key=lambda e: float(np.linalg.norm(e)))
        if float(np.linalg.norm(excess)) < 0.005:
            return
        left = self.wrist_in(0, "root")
        shift = left - excess - self.hold0_r
        n = float(np.linalg.norm(shift))
        if n > self.MAX_BOARD_SHIFT_M:
            shift *= self.MAX_BOARD_SHIFT_M / n
        phase, self.phase = self.phase, "bring"
        yield from self.move(self.T(1.0), {0: (self.hold0_r + shift, "root")})
        yield from self.wait(0.3)
        self.phase = phase

    def script(self) -> Iterator[None]:
        self.setup_geometry()
        self.capture_tool()
        ex = self.spec.expert
        self.close[:] = 1.0
        self.comp[:] = [self.spec.compliance.left, 0.0]
        # the left wrist stays where it held the board at reset (root frame, stiff), unless the far cells
        # are out of the right arm's reach (then it brings the board closer: bring_within_reach)
        self.hold0_r = self.wrist_in(0, "root")
        self.phase = "hold"
        yield from self.wait(self.T(0.5))
        yield from self.wipe(ex.press_depth_m, ex.stroke_speed_mps)
        self.phase = "done"
        self.comp[1] = 0.0
        while True:
            yield
