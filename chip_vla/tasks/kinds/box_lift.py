"""Kind ``box_lift``: squat, grasp a low box with both hands (friction only), lift, turn 90°, place it on a table."""

from __future__ import annotations

import math

import numpy as np

from chip_vla.tasks.contacts import Contacts
from chip_vla.tasks.expert_box import BoxLiftExpert
from chip_vla.tasks.kind import KindMonitor, TaskKind, register_kind
from chip_vla.tasks.props import geom_id
from chip_vla.tasks.scenes import BoxLiftScene
from chip_vla.tasks.spec import BoxLiftSpec
from chip_vla.tasks.success import BoxEvaluator

BOX_GRASP_FORCE_N = 1.0  # hand-on-box normal force that counts as "holding" in the state
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)


class _BoxMonitor(KindMonitor):
    def __init__(self, env) -> None:
        self.env = env
        self.box = env.g1.body("box")
        self.box_geom = geom_id(env.m, "box_geom")
        self.table = geom_id(env.m, "table_geom")
        self.floor = geom_id(env.m, "floor")
        self.hands = env.hand_link_bodies[0] | env.hand_link_bodies[1]
        self.corners = _CORNERS * (np.array(env.scene.layout.box_size) / 2)  # box frame [m]

    def observe(self, contacts: Contacts) -> dict:
        d, L = self.env.d, self.env.scene.layout
        Rb = d.xmat[self.box].reshape(3, 3)
        bottom = float((d.xpos[self.box][2] + self.corners @ Rb.T[:, 2]).min())
        v = d.cvel[self.box][3:]
        return dict(box_pos=tuple(d.xpos[self.box].tolist()), box_speed_mps=math.sqrt(float(v.dot(v))),  # = norm
                    box_bottom_z=bottom, box_on_table=contacts.geom_pair(self.box_geom, self.table),
                    box_on_floor=contacts.geom_pair(self.box_geom, self.floor),
                    box_hand_contact=contacts.body_geom_pair(self.hands, [self.box_geom]),
                    table_top_z=L.table_height, table_center=L.table_center, table_half=L.table_half,
                    stand_top_z=L.stand_height)

    def grasp_contact(self, hand_force_n: np.ndarray) -> np.ndarray:
        return (hand_force_n > BOX_GRASP_FORCE_N).astype(float)


class BoxLift(TaskKind):
    id = "box_lift"
    spec_type = BoxLiftSpec
    failure_modes = ("box_dropped", "grasp_failed", "timeout_not_placed")

    def make_scene(self, spec, seed):
        return BoxLiftScene(spec, seed)

    def make_expert(self, spec, compliance=None):
        return BoxLiftExpert(spec, compliance)

    def make_evaluator(self, spec):
        return BoxEvaluator(spec.time_limit_s, spec.success)

    def monitor(self, env):
        return _BoxMonitor(env)


register_kind(BoxLift())
