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

from chip_vla.runtime.locomotion import wrap, yaw_of
from chip_vla.tasks import props
from chip_vla.tasks.expert_base import ScriptedExpert
from chip_vla.tasks.scenes import mass_colour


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
        wide = max(sy / 2 + 0.15, 0.24)  # come from the side, clear of the box's near corners
        yield from self.move(self.T(1.0), {0: (np.array([gx - 0.05, by + wide, gz + 0.05]), "world"),
                                           1: (np.array([gx - 0.05, by - wide, gz + 0.05]), "world")},
                             head=self.lean(ex.lean_rad))
        yield from self.move(self.T(1.0), {0: (np.array([gx, by + out, gz]), "world"),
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
        for _ in range(int(2.0 / 0.05)):
            if env.task_state().box_bottom_z > carry_bottom:
                break
            for k in range(2):
                self.wrists[k].pos[2] = min(self.wrists[k].pos[2] + 0.05 * 0.05, 0.95)
            yield
        yield from self.wait(self.T(0.5))
        # carry in the root frame and turn 90 deg left (planner + base assist 'walk')
        self.phase = "turn"
        fr = ex.carry_frame  # 'root': with the pelvis; 'path': the planner's smooth path (not the sway)
        self.hold_in(fr)
        extra = ex.turn_squeeze_m - ex.squeeze_m  # hug tighter while the gait sways the body
        goals = {k: (self.wrists[k].pos + np.array([0.0, -extra if k == 0 else extra, 0.0]), fr) for k in range(2)}
        self.comp[:] = min(c, ex.turn_compliance)  # stiffer while the body moves under the box
        yield from self.move(self.T(0.5), goals)
        yaw0 = yaw_of(self.root_pose()[1])
        goal = wrap(yaw0 + np.pi / 2)
        while abs(wrap(goal - yaw_of(self.root_pose()[1]))) > 0.03 and env.time_s < env.spec.time_limit_s:
            err = wrap(goal - yaw_of(self.root_pose()[1]))
            self.base.yaw_rate = float(np.clip(3.0 * err, -ex.turn_rate_rps, ex.turn_rate_rps))
            if abs(self.base.yaw_rate) < 0.08:
                self.base.yaw_rate = 0.08 * np.sign(err)
            yield
        self.base.yaw_rate = 0.0
        yield from self.wait(self.T(2.0))
        # place: lower in the world frame until the box touches the table, then release and retract
        self.phase = "place"
        self.hold_in("world")
        for _ in range(int(6.0 / 0.05)):
            st = env.task_state()
            if st.box_on_table and st.box_bottom_z - L.table_height < 0.01:
                break
            for k in range(2):
                self.wrists[k].pos[2] -= 0.04 * 0.05
            yield
        yield from self.wait(self.T(0.5))
        self.phase = "release"
        self.close[:] = 0.0
        p, R = self.root_pose()
        side = R[:, 1]  # root y axis in the world
        goals = {k: (self.wrist_in(k, "world") + (1 if k == 0 else -1) * side * (ex.squeeze_m + 0.07), "world")
                 for k in range(2)}
        yield from self.move(self.T(1.0), goals)
        goals = {k: (self.wrist_in(k, "world") - R[:, 0] * 0.12 + np.array([0, 0, 0.05]), "world") for k in range(2)}
        yield from self.move(self.T(1.0), goals)
        self.phase = "done"
        while True:
            yield
