"""World-frame squeeze axes: re-expressed in the measured hand frames they point along the commanded world axis
(the controller's ``n = R_hand_w @ axis``), per hand; the --set overrides of the evaluation runner."""

from __future__ import annotations

import mujoco
import numpy as np

from chip_vla.rotations import quat_to_matrix
from chip_vla.runtime.control.controller import ControllerConfig, ImpedanceConfig, ModelBasedController
from chip_vla.runtime.control.global_tracking import GlobalTrackingController
from chip_vla.runtime.g1 import build_model
from chip_vla.runtime.sim.multi import MultiControlLoop, MultiG1Sim
from chip_vla.tasks.collab.evaluate import config_with
from chip_vla.tasks.collab.planner import plan_grasp
from chip_vla.tasks.collab.trial import CollabConfig, CollabWorld, placements


def test_world_axes_land_on_the_world_axis_in_each_measured_hand_frame():
    world = CollabWorld(CollabConfig(object="box35", start_back_m=0.0), g1=build_model())
    plan = plan_grasp(world.scene.obj, world.cfg.grasp_config())
    sim = MultiG1Sim(world.model, placements(plan, 0.0))
    ccfg = ControllerConfig(impedance=ImpedanceConfig(unidirectional=True, axis=(1.0, 0.0, 0.0)))
    ctrls = [GlobalTrackingController(ModelBasedController(world.g1, ccfg)) for _ in range(2)]
    MultiControlLoop(sim, ctrls, world.g1).reset()
    rng = np.random.default_rng(0)
    for i in range(len(ctrls)):
        pr = sim.proprio(i)
        pr.q[15:29] += rng.uniform(-0.3, 0.3, 14)  # arms away from the keyframe (joint order: legs 12, waist 3)
        sim.d.qpos[sim.slots[i].joint_qpos] = pr.q
    mujoco.mj_forward(sim.m, sim.d)
    for i, c in enumerate(ctrls):
        pr = sim.proprio(i)
        axis_w = rng.normal(size=(2, 3))
        axis_w /= np.linalg.norm(axis_w, axis=1, keepdims=True)
        ax = c.hand_frame_axes(axis_w, quat_to_matrix(pr.base_quat), pr)
        _, rot = sim.three_point_w(i)
        for k in range(2):
            assert np.allclose(rot[1 + k] @ ax[k], axis_w[k], atol=1e-9)
        assert not np.allclose(ax[0], ax[1])  # per hand: the two hands' frames differ


def test_config_with_sets_top_level_and_nested_fields():
    cfg = config_with(CollabConfig(), ["squeeze_axis=world", "geometry.comfort_reach=0.45", "script.lift_m=0.13",
                                       "base_assist=hold", "assist_release_ramp_s=2"])
    assert cfg.squeeze_axis == "world" and cfg.base_assist == "hold" and cfg.assist_release_ramp_s == 2
    assert cfg.geometry.comfort_reach == 0.45 and cfg.script.lift_m == 0.13
    assert cfg.script.hold_s == CollabConfig().script.hold_s  # the rest unchanged
