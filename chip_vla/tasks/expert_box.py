"""Scripted teleoperator of ``box_lift``: squat, squeeze the box between the palms, lift, turn left, place.

Compliance: the operator judges the mass by the box's colour (:func:`mass_from_colour` inverts the
scene's colour map) and sets both hands to ``1/k = compliance_mass / mass`` (clipped): the squeeze
force is the wrist targets' penetration into the box (``squeeze_m`` per side) times k, so a heavier
box gets a stiffer hand — "stiff just at the needed level". The controller is unidirectional for
this task (compliant along the palm normal, stiff across), so the box's weight does not sag the
hands. There is no weld: the box is held by friction alone; closure is commanded 1 while squeezing
only for the demonstrations' sake (the grasp assist is off).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from chip_vla.rotations import yaw_matrix
from chip_vla.runtime.control.locomotion import wrap, yaw_of
from chip_vla.tasks import props
from chip_vla.tasks.expert_base import ScriptedExpert, min_jerk
from chip_vla.tasks.scenes import mass_colour

TABLE_CLEARANCE_M = 0.07  # the left hand's approach stays this far inside the table's near edge [m]


def mass_from_colour(rgba, lo: float, hi: float) -> float:
    """Invert :func:`chip_vla.tasks.scenes.mass_colour` (red channel): the operator's estimate [kg]."""
    r_light, r_heavy = mass_colour(lo, lo, hi)[0], mass_colour(hi, lo, hi)[0]
    s = float(np.clip((r_light - rgba[0]) / (r_light - r_heavy), 0.0, 1.0))
    return lo + s * (hi - lo)


class BoxLiftExpert(ScriptedExpert):
    def box_compliance(self) -> float:
        L = self.env.scene.layout
        ex = self.spec.expert
        m_est = mass_from_colour(L.box_rgba, *self.spec.scene.mass_colour_range_kg)
        return float(np.clip(ex.compliance_mass / max(m_est, 1e-3), *ex.compliance_clip))

    def turn_waist(self, angle: float, seconds: float) -> Iterator[None]:
        """Turn the upper body by ``angle`` (waist yaw; head and wrist targets rotate about the root z axis)."""
        self.hold_in("root")
        w0 = [(w.pos.copy(), w.rot.copy()) for w in self.wrists]
        h0 = (self.head_pos_r.copy(), self.head_rot_r.copy())
        t0 = self.torso_yaw.copy()
        n = max(1, int(round(seconds / 0.05)))
        for i in range(1, n + 1):
            Rz = yaw_matrix(angle * min_jerk(i / n))
            for k, (p, R) in enumerate(w0):
                self.set_wrist(k, Rz @ p, "root")
                self.set_wrist_rot(k, Rz @ R, "root")
            self.head_pos_r, self.head_rot_r = Rz @ h0[0], Rz @ h0[1]
            self.torso_yaw = Rz @ t0
            yield

    def turn_steps(self, angle: float) -> Iterator[None]:
        """Turn the whole body by ``angle`` with the planner's stepping gait (needs base assist 'walk')."""
        ex, env = self.spec.expert, self.env
        self.hold_in(ex.carry_frame)
        yaw0 = yaw_of(self.root_pose()[1])
        goal = wrap(yaw0 + angle)
        while abs(wrap(goal - yaw_of(self.root_pose()[1]))) > 0.03 and env.time_s < env.spec.time_limit_s:
            err = wrap(goal - yaw_of(self.root_pose()[1]))
            self.base.yaw_rate = float(np.clip(3.0 * err, -ex.turn_rate_rps, ex.turn_rate_rps))
            if abs(self.base.yaw_rate) < 0.08:
                self.base.yaw_rate = 0.08 * np.sign(err)
            yield
        self.base.yaw_rate = 0.0

    def script(self) -> Iterator[None]:
        env, ex = self.env, self.spec.expert
        L = env.scene.layout
        sx, sy, sz = L.box_size
        bx, by = L.box_xy
        z_bottom0 = L.stand_height
        zc = z_bottom0 + sz / 2
        top = z_bottom0 + sz
        # grasp at the height of the centre of mass (within reach), as far forward as the arms reach
        gz = float(np.clip(zc, 0.40, top - ex.grasp_below_top_m)) + self.jitter(1)[0]
        gx = min(bx + ex.grasp_x_ahead_m, 0.48) + self.jitter(1)[0]
        squat = ex.squat_height_m
        c = self.box_compliance()
        self.torso_yaw = np.eye(3)
        self.comp[:] = c
        self.phase = "squat"
        yield from self.wait(self.T(0.5))
        yield from self.move(self.T(2.5), height=squat)
        yield from self.wait(self.T(1.0))
        # pre-grasp beside the box, then touch, then squeeze (targets inside the box)
        self.phase = "reach"
        for k, side in enumerate(("left", "right")):  # palms flat on the box sides, fingers forward
            self.set_wrist_rot(k, props.palm_flat_rotation(env.m, side), "world")
        out = sy / 2 + 0.08
        wide = sy / 2 + 0.12  # come from the side, clear of the box's near corners
        # ... but the left forearm must stay clear of the table's near edge (a wide box: it caught the corner)
        table_near_y = L.table_center[1] - L.table_half[1]
        wide_l = min(wide, max(table_near_y - TABLE_CLEARANCE_M - by, sy / 2 + 0.03))
        out_l = min(out, wide_l)
        yield from self.move(self.T(1.0), {0: (np.array([gx - 0.05, by + wide_l, gz + 0.05]), "world"),
                                           1: (np.array([gx - 0.05, by - wide, gz + 0.05]), "world")},
                             head=self.lean(ex.lean_rad))
        yield from self.move(self.T(1.0), {0: (np.array([gx, by + out_l, gz]), "world"),
                                           1: (np.array([gx, by - out, gz]), "world")})
        yield from self.move(self.T(1.0), {0: (np.array([gx, by + sy / 2 + 0.01, gz]), "world"),
                                           1: (np.array([gx, by - sy / 2 - 0.01, gz]), "world")})
        self.phase = "squeeze"
        self.close[:] = 1.0
        sq = sy / 2 - ex.squeeze_m
        yield from self.move(self.T(1.0), {0: (np.array([gx, by + sq, gz]), "world"),
                                           1: (np.array([gx, by - sq, gz]), "world")})
        yield from self.wait(self.T(0.5))
        # lift while standing up: the box bottom clears the table top while carrying
        self.phase = "lift"
        carry_bottom = max(L.table_height + ex.carry_clearance_m, ex.carry_bottom_min_m)
        carry_z = carry_bottom + (gz - z_bottom0)
        yield from self.move(self.T(3.0), {0: (np.array([gx - 0.05, by + sq, carry_z]), "world"),
                                           1: (np.array([gx - 0.05, by - sq, carry_z]), "world")}, height=0.76,
                             head=(self.head0_pos_r, self.head0_rot_r))
        yield from self.wait(self.T(0.5))
        # the box may hang tilted: raise until its lowest corner clears the table top
        for _ in range(int(4.0 / 0.05)):
            if env.task_state().box_bottom_z > carry_bottom:
                break
            for k in range(2):
                self.wrists[k].pos[2] = min(self.wrists[k].pos[2] + 0.05 * 0.05, 1.0)
            yield
        yield from self.wait(self.T(0.5))
        self.phase = "turn"
        if ex.turn_mode == "waist":
            yield from self.turn_waist(np.pi / 2, self.T(ex.turn_time_s))
        else:
            yield from self.turn_steps(np.pi / 2)
        yield from self.wait(self.T(1.0))
        # place: reach a little further over the table, then lower the whole body (the reach envelope of
        # the controller does not turn with the waist, so the arms alone cannot put the box down there)
        self.phase = "place"
        self.hold_in("root")
        fwd, side = self.torso_yaw[:, 0], self.torso_yaw[:, 1]  # torso axes in the root frame
        yield from self.move(self.T(1.0), {k: (self.wrists[k].pos + fwd * ex.place_reach_m, "root") for k in range(2)})
        while env.time_s < env.spec.time_limit_s and self.base.height > ex.squat_height_m:
            st = env.task_state()
            if st.box_on_table and st.box_bottom_z - L.table_height < 0.01:
                break
            self.base.height -= 0.05 * 0.05
            yield
        yield from self.wait(self.T(0.5))
        # release: soften, open the hands outward (as far as the envelope allows), pull them back, turn back
        self.phase = "release"
        self.close[:] = 0.0
        # open the hands outward at the holding stiffness (a soft palm-normal spring barely leaves the box and
        # the pull-back then dragged it off the table's edge), then soften
        goals = {k: (self.wrists[k].pos + (1 if k == 0 else -1) * side * (ex.squeeze_m + 0.07), "root")
                 for k in range(2)}
        yield from self.move(self.T(1.0), goals)
        self.comp[:] = 0.05
        goals = {k: (self.wrists[k].pos - fwd * 0.22 + np.array([0, 0, 0.12]), "root") for k in range(2)}
        yield from self.move(self.T(1.0), goals)
        # stand up before turning back: the hands then sweep over the placed box's top (seed 10: the left hand
        # caught its top corner on the way back and knocked it off the table)
        yield from self.move(self.T(1.0), height=0.76)
        yield from self.turn_waist(-np.pi / 2, self.T(2.0))
        self.phase = "done"
        while True:
            yield
