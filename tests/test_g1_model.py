"""The simulated G1 is built from mjlab's asset zoo: sites, actuators, gains, keyframes, cameras."""

import mujoco
import numpy as np
import pytest

from chip_vla.layout import JOINT_NAMES
from chip_vla.runtime.g1 import G1ModelError, StereoCameraConfig, build_model, keyframe_qpos, mjlab_g1


@pytest.fixture(scope="module")
def g1():
    return build_model()


def test_actuators_and_gains_match_mjlab(g1):
    m = g1.model
    assert m.nu == 29
    assert [m.actuator(i).name for i in range(m.nu)] == [j.removesuffix("_joint") for j in JOINT_NAMES]
    g = mjlab_g1()
    # armature-derived gains: kp = armature * (2 pi 10)^2, effort limits per motor family
    knee = g1.motors[JOINT_NAMES.index("left_knee_joint")]
    assert knee.kp == pytest.approx(g.STIFFNESS_7520_22)
    assert knee.effort_limit == 139.0
    wrist = g1.motors[JOINT_NAMES.index("right_wrist_pitch_joint")]
    assert wrist.effort_limit == 5.0 and wrist.armature == pytest.approx(g.ARMATURE_4010)
    for i, mot in enumerate(g1.motors):
        assert mot.kp == pytest.approx(mot.armature * g.NATURAL_FREQ**2)
        assert m.dof_armature[g1.joint_dof[i]] == pytest.approx(mot.armature)
        assert m.actuator_forcerange[i, 1] == pytest.approx(mot.effort_limit)


def test_three_point_sites_are_sonic_offsets(g1):
    m = g1.model
    d = mujoco.MjData(m)
    d.qpos[:] = g1.home_qpos
    mujoco.mj_kinematics(m, d)
    for name, body, off in (("head", "torso_link", (0, 0, 0.35)), ("left_wrist", "left_wrist_yaw_link", (0.18, -0.025, 0)),
                            ("right_wrist", "right_wrist_yaw_link", (0.18, 0.025, 0))):
        b = m.body(body).id
        expect = d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.array(off)
        np.testing.assert_allclose(d.site_xpos[g1.site(name)], expect, atol=1e-9)
    with pytest.raises(G1ModelError, match="sites are: head, left_wrist, right_wrist"):
        g1.site("hed")
    with pytest.raises(G1ModelError, match="joints are:"):
        g1.joint_index("left_knee")


def test_keyframes_and_cameras(g1):
    q = keyframe_qpos("knees_bent")
    assert q[JOINT_NAMES.index("left_knee_joint") + 7] == pytest.approx(0.669)
    assert keyframe_qpos("home")[2] == pytest.approx(0.783675)
    with pytest.raises(G1ModelError, match="keyframes are: home, knees_bent"):
        keyframe_qpos("crouch")
    m = g1.model
    names = [m.camera(i).name for i in range(m.ncam)]
    assert {"left", "right", "scene"} <= set(names)
    d = mujoco.MjData(m)
    d.qpos[:] = g1.home_qpos
    mujoco.mj_forward(m, d)
    lc, rc = d.cam_xpos[m.camera("left").id], d.cam_xpos[m.camera("right").id]
    assert np.linalg.norm(lc - rc) == pytest.approx(0.075, abs=1e-9)
    # pitched down: the optical axis (-z of the camera frame) points below the horizontal
    axis = -d.cam_xmat[m.camera("left").id].reshape(3, 3)[:, 2]
    assert axis[2] < -0.5 and axis[0] > 0.3
    intr = StereoCameraConfig().intrinsics()
    assert intr["fx"] == pytest.approx(64.0)  # 128 px, 90 deg vertical fov


def test_robot_does_not_self_collide_but_touches_world(g1):
    m = g1.model
    robot = [i for i in range(m.ngeom) if m.geom(i).name.endswith("_collision")
             and (m.geom_contype[i] or m.geom_conaffinity[i])]
    feet = [m.geom(i).name for i in robot if "foot" in m.geom(i).name]
    # "outline" foot collision: the two outer sole capsules of each foot
    assert sorted(feet) == ["left_foot2_collision", "left_foot6_collision", "right_foot2_collision",
                            "right_foot6_collision"]
    for i in robot:
        assert (m.geom_contype[i] & m.geom_conaffinity[i]) == 0
        assert (m.geom_contype[i] & m.geom_conaffinity[m.geom("floor").id]) != 0
