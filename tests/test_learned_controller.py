"""The learned (ONNX) CHIP/SONIC controller: joint orders, scales, observation wiring, bad models.

The wiring test exports a linear ONNX "policy" whose 29 outputs are chosen observation entries
(selected through the offsets documented in docs/robot.md, written out here independently), so
every expected joint target is computed from the physical inputs by hand: a wrong joint order,
point order, quaternion convention, compliance scale, gravity sign, history direction or action
scale changes the targets. Two negative controls run the same model with a wrong scale and a
wrong joint order and must mismatch.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from chip_vla.layout import JOINT_NAMES
from chip_vla.runtime.control.learned_controller import (
    DampingController,
    LearnedController,
    LearnedControllerConfig,
    OnnxLayoutError,
    load_learned_controller,
)
from chip_vla.runtime.control.sonic_layout import ISAACLAB_JOINT_NAMES, order_maps, sonic_gains
from chip_vla.runtime.control.types import BaseCommand, ControlInput, Proprio, ThreePoint

# SONIC's published arrays (gear_sonic G1 config: G1_ISAACLAB_TO_MUJOCO_DOF / G1_MUJOCO_TO_ISAACLAB_DOF)
SONIC_I2M = [0, 3, 6, 9, 13, 17, 1, 4, 7, 10, 14, 18, 2, 5, 8, 11, 15, 19, 21, 23, 25, 27, 12, 16, 20, 22, 24, 26, 28]
SONIC_M2I = [0, 6, 12, 1, 7, 13, 2, 8, 14, 3, 9, 15, 22, 4, 10, 16, 23, 5, 11, 17, 24, 18, 25, 19, 26, 20, 27, 21, 28]
# docs/robot.md observation offsets
OFF = dict(pos=0, quat=9, comp=21, base=23, angvel=27, jpos=57, jvel=347, act=637, grav=927, total=957)
W = 2 * math.pi * 10


def test_joint_order_maps_match_sonic():
    i2m, m2i = order_maps()
    assert i2m.tolist() == SONIC_I2M and m2i.tolist() == SONIC_M2I
    assert ISAACLAB_JOINT_NAMES[1] == "right_hip_pitch_joint" and ISAACLAB_JOINT_NAMES[2] == "waist_yaw_joint"
    vals_m = np.arange(29.0)
    np.testing.assert_array_equal(vals_m[m2i][i2m], vals_m)  # inverse permutations


def test_action_scale_and_gains_hand_computed():
    g = sonic_gains()
    j = JOINT_NAMES.index
    assert g.action_scale[j("left_hip_pitch_joint")] == pytest.approx(0.25 * 139 / (0.025101925 * W**2))
    assert g.action_scale[j("right_hip_yaw_joint")] == pytest.approx(0.25 * 88 / (0.010177520 * W**2))
    assert g.action_scale[j("left_ankle_roll_joint")] == pytest.approx(0.25 * 50 / (2 * 0.003609725 * W**2))
    assert g.action_scale[j("right_wrist_yaw_joint")] == pytest.approx(0.25 * 5 / (0.00425 * W**2))
    assert g.kp[j("left_elbow_joint")] == pytest.approx(0.003609725 * W**2)
    assert g.kd[j("waist_pitch_joint")] == pytest.approx(2 * 2 * 2 * 0.003609725 * W)


# ----------------------------------------------------------------------------- the wiring model
IL = {n.removesuffix("_joint"): i for i, n in enumerate(ISAACLAB_JOINT_NAMES)}
LEGS = [f"{s}_{j}" for s in ("left", "right") for j in ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch",
                                                        "ankle_roll")]
ARM = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_roll", "wrist_pitch", "wrist_yaw")


def selection_rows() -> dict[int, tuple[int, float]]:
    """IsaacLab action index -> (observation index, weight): a = weight * obs[index]."""
    s = sonic_gains().action_scale
    mj = JOINT_NAMES.index
    latest = 9  # newest frame of a 10-frame history (oldest first)
    rows = {}
    for name in LEGS:  # a = q_rel / scale  ->  target = default + q_rel = measured q
        k = IL[name]
        rows[k] = (OFF["jpos"] + 29 * latest + k, 1.0 / s[mj(name + "_joint")])
    rows[IL["waist_yaw"]] = (OFF["comp"] + 0, 1.0)  # left compliance obs
    rows[IL["waist_roll"]] = (OFF["comp"] + 1, 1.0)  # right compliance obs
    rows[IL["waist_pitch"]] = (OFF["base"] + 3, 1.0)  # height command
    left = [OFF["pos"] + 0, OFF["pos"] + 1, OFF["pos"] + 2] + [OFF["quat"] + i for i in range(4)]
    for a, o in zip(ARM, left, strict=True):  # left wrist pos xyz, left wrist quat wxyz
        rows[IL[f"left_{a}"]] = (o, 1.0)
    right = [OFF["pos"] + 8,  # head z
             OFF["grav"] + 3 * latest + 0, OFF["grav"] + 3 * latest + 1, OFF["grav"] + 3 * latest + 2,
             OFF["angvel"] + 3 * latest + 2,  # yaw rate
             OFF["jpos"] + 29 * 8 + IL["left_hip_pitch"],  # previous frame of left hip pitch
             OFF["act"] + 29 * latest + IL["left_shoulder_pitch"]]  # previous action of left shoulder pitch
    for a, o in zip(ARM, right, strict=True):
        rows[IL[f"right_{a}"]] = (o, 1.0)
    assert sorted(rows) == list(range(29))
    return rows


def export_linear(path, weight: np.ndarray, dynamic_features: bool = False) -> str:
    lin = torch.nn.Linear(weight.shape[1], weight.shape[0], bias=False)
    with torch.no_grad():
        lin.weight.copy_(torch.as_tensor(weight, dtype=torch.float32))
    axes = {"obs": {0: "batch", 1: "features"}} if dynamic_features else {"obs": {0: "batch"}}
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter (dynamo=False) is deprecated
        torch.onnx.export(lin, (torch.zeros(1, weight.shape[1]),), str(path), input_names=["obs"],
                          output_names=["action"], dynamic_axes={**axes, "action": {0: "batch"}}, dynamo=False)
    return str(path)


@pytest.fixture(scope="module")
def wiring_model(tmp_path_factory) -> str:
    W_ = np.zeros((29, OFF["total"]))
    for k, (o, w) in selection_rows().items():
        W_[k, o] = w
    return export_linear(tmp_path_factory.mktemp("onnx") / "wiring.onnx", W_)


def random_inputs(seed: int):
    rng = np.random.default_rng(seed)
    q = np.array([-0.3, 0.05, 0.02, 0.7, -0.35, 0.01] * 2 + [0.0] * 17) + rng.uniform(-0.1, 0.1, 29)
    base_R = Rotation.from_euler("xyz", [0.15, -0.2, 0.7])
    pr = Proprio(q=q, dq=rng.normal(size=29), base_pos=np.array([0, 0, 0.75]),
                 base_quat=base_R.as_quat(scalar_first=True), base_linvel=np.zeros(3),
                 base_angvel=rng.normal(size=3))
    rots = Rotation.random(3, random_state=seed).as_matrix()
    tp = ThreePoint(pos=rng.uniform(-0.4, 0.5, (3, 3)), rot=rots)  # rows: head, left_wrist, right_wrist
    cmd = ControlInput(targets=tp, compliance=np.array([0.012, 0.034]), hands=np.zeros(2),
                       base=BaseCommand(vx=0.1, vy=0.0, yaw_rate=0.2, height=0.71))
    return pr, cmd, base_R


def expected_targets(pr, pr_prev, cmd, base_R, prev_action_left_shoulder: float) -> dict[str, float]:
    g = sonic_gains()
    from chip_vla.runtime.control.sonic_layout import SONIC_DEFAULT_JOINT_POS as D

    mj = JOINT_NAMES.index
    t = {}
    for name in LEGS:
        t[name] = pr.q[mj(name + "_joint")]

    def lin(name: str, value: float) -> float:
        i = mj(name + "_joint")
        return D[i] + g.action_scale[i] * value

    t["waist_yaw"] = lin("waist_yaw", 10 * 0.012)
    t["waist_roll"] = lin("waist_roll", 10 * 0.034)
    t["waist_pitch"] = lin("waist_pitch", 0.71)
    lw_pos = cmd.targets.pos[1]
    lw_quat = Rotation.from_matrix(cmd.targets.rot[1]).as_quat(scalar_first=True)
    lw_quat = lw_quat if lw_quat[0] >= 0 else -lw_quat
    for a, v in zip(ARM, [*lw_pos, *lw_quat], strict=True):
        t[f"left_{a}"] = lin(f"left_{a}", v)
    grav = base_R.inv().apply([0.0, 0.0, -1.0])
    right = [cmd.targets.pos[0][2], *grav, pr.base_angvel[2], pr_prev.q[0] - D[0], prev_action_left_shoulder]
    for a, v in zip(ARM, right, strict=True):
        t[f"right_{a}"] = lin(f"right_{a}", v)
    return t


def as_array(t: dict[str, float]) -> np.ndarray:
    return np.array([t[n.removesuffix("_joint")] for n in JOINT_NAMES])


def run_two_steps(ctrl: LearnedController):
    pr0, _, _ = random_inputs(0)
    pr1, cmd1, R1 = random_inputs(1)
    pr2, cmd2, R2 = random_inputs(2)
    ctrl.reset(pr0)
    out1 = ctrl.step(cmd1, pr1)
    out2 = ctrl.step(cmd2, pr2)
    exp1 = as_array(expected_targets(pr1, pr0, cmd1, R1, 0.0))
    exp2 = as_array(expected_targets(pr2, pr1, cmd2, R2, cmd1.targets.pos[1][0]))  # a1[left_shoulder_pitch]
    return out1, out2, exp1, exp2


def test_observation_and_action_wiring(wiring_model):
    ctrl = LearnedController(wiring_model)
    out1, out2, exp1, exp2 = run_two_steps(ctrl)
    np.testing.assert_allclose(out1.q, exp1, atol=2e-5)
    np.testing.assert_allclose(out2.q, exp2, atol=2e-5)
    g = sonic_gains()
    np.testing.assert_allclose(out1.kp, g.kp)
    np.testing.assert_allclose(out1.kd, g.kd)
    np.testing.assert_array_equal(out1.dq, 0.0)
    np.testing.assert_array_equal(out1.tau, 0.0)
    assert ctrl.fault is None and ctrl.diag.obs.shape == (1, 957)


def test_wrong_scale_or_order_would_be_caught(wiring_model):
    wrong_scale = tuple(0.5 * sonic_gains().action_scale)
    out1, _, exp1, _ = run_two_steps(LearnedController(wiring_model, LearnedControllerConfig(action_scale=wrong_scale)))
    assert np.abs(out1.q - exp1).max() > 1e-2
    rotated = ISAACLAB_JOINT_NAMES[1:] + ISAACLAB_JOINT_NAMES[:1]
    out1, _, exp1, _ = run_two_steps(LearnedController(wiring_model,
                                                       LearnedControllerConfig(isaaclab_joint_names=rotated)))
    assert np.abs(out1.q - exp1).max() > 1e-2


def test_wrong_input_size_is_a_clear_error_and_damps(tmp_path):
    path = export_linear(tmp_path / "sonic_994.onnx", np.zeros((29, 994)))
    with pytest.raises(OnnxLayoutError, match=r"shape \['batch', 994\].*needs \(batch, 957\)") as e:
        LearnedController(path)
    assert "his_gravity_dir_10frame_step1" in str(e.value)  # the layout table is in the message
    ctrl = load_learned_controller(path, on_error="damp")
    assert isinstance(ctrl, DampingController) and "994" in ctrl.fault
    pr, cmd, _ = random_inputs(3)
    out = ctrl.step(cmd, pr)
    np.testing.assert_array_equal(out.kp, 0.0)
    np.testing.assert_allclose(out.kd, 2.0)
    np.testing.assert_allclose(out.q, pr.q)
    with pytest.raises(OnnxLayoutError, match=r"expected \(batch, 29\)"):
        LearnedController(export_linear(tmp_path / "out23.onnx", np.zeros((23, 957))))


def test_run_time_failure_latches_damping(tmp_path):
    path = export_linear(tmp_path / "dyn.onnx", np.zeros((29, 994)), dynamic_features=True)
    ctrl = LearnedController(path)  # width is symbolic: accepted at load, fails when it runs
    pr, cmd, _ = random_inputs(4)
    ctrl.reset(pr)
    out = ctrl.step(cmd, pr)
    assert ctrl.fault is not None and "957" in ctrl.fault and "damping" in ctrl.fault
    np.testing.assert_array_equal(out.kp, 0.0)
    np.testing.assert_array_equal(ctrl.step(cmd, pr).kp, 0.0)  # stays latched


def test_default_pose_policy_holds_in_the_sim(tmp_path):
    """A zero-action policy (= SONIC's default pose under PD) runs in SimControlLoop at 50 Hz without faults."""
    from chip_vla.runtime.g1 import build_model
    from chip_vla.runtime.sim.loop import SimControlLoop
    from chip_vla.runtime.sim.physics import BaseAssistConfig

    g1 = build_model()
    ctrl = LearnedController(export_linear(tmp_path / "zero.onnx", np.zeros((29, 957))), g1=g1)
    loop = SimControlLoop(g1, controller=ctrl, assist=BaseAssistConfig(mode="hold"))
    assert loop.substeps == 10  # 0.02 s policy period over 0.002 s physics
    loop.reset()
    # SimControlLoop engages the base assist from the model-based controller's planner output only
    loop.sim.set_assist_target(loop.sim.d.qpos[0:3].copy(), 0.0, False)
    cmd = ControlInput(targets=ctrl.current_targets(), compliance=np.zeros(2), hands=np.zeros(2))
    for _ in range(50):
        loop.step(cmd)
    q = loop.sim.proprio().q
    from chip_vla.runtime.control.sonic_layout import SONIC_DEFAULT_JOINT_POS

    assert ctrl.fault is None
    err = np.abs(q - np.array(SONIC_DEFAULT_JOINT_POS))
    # pure PD at SONIC's gains (no policy compensating gravity): the torso sags on the soft waist motors
    # (kp 28.5 N m/rad), but every joint stays near the default pose and the pelvis is held
    assert err.max() < 0.4, dict(zip(JOINT_NAMES, np.round(err, 3), strict=True))
    assert loop.sim.pelvis_height() > 0.6
