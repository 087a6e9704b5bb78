"""Global 3-point tracking: world -> root conversion on hand-computed poses, walk-vs-reach, NaN hold."""

from __future__ import annotations

import numpy as np
import pytest

from chip_vla.rotations import yaw_matrix
from chip_vla.runtime.control.global_tracking import (
    GlobalCommand,
    GlobalTargets,
    GlobalTrackingConfig,
    GlobalTrackingController,
    PoseEstimator,
    PoseNoiseConfig,
    world_to_root,
)
from chip_vla.runtime.control.types import CommandError, MotorCommand, Proprio, ThreePoint


def test_world_to_root_by_hand():
    # root at (1, 2, 0.7) turned +90 deg about z: world +x is root -y, world +y is root +x
    base, R = np.array([1.0, 2.0, 0.7]), yaw_matrix(np.pi / 2)
    p_r, R_r = world_to_root(np.array([[1.0, 3.0, 0.7], [2.0, 2.0, 1.0]]), np.stack([R, np.eye(3)]), base, R)
    assert np.allclose(p_r, [[1.0, 0.0, 0.0], [0.0, -1.0, 0.3]])
    assert np.allclose(R_r[0], np.eye(3))  # a target oriented like the root is the identity in the root frame
    assert np.allclose(R_r[1], yaw_matrix(-np.pi / 2))


class _FakeLocal:
    """A LocalController stand-in that records the root-frame command it receives."""

    control_dt = 0.01
    diag = None

    def __init__(self):
        self.last = None
        self.path = (np.zeros(2), 0.0)

    def reset(self, proprio):
        pass

    def step(self, cmd, proprio):
        self.last = cmd
        return MotorCommand.zeros()

    def current_targets(self):
        return ThreePoint(np.array([[0.0, 0, 0.394], [0.22, 0.2, -0.15], [0.22, -0.2, -0.15]]),
                          np.tile(np.eye(3), (3, 1, 1)))

    def reach_spheres(self):
        return np.zeros((2, 3)), 0.5

    def path_pose(self):
        return self.path


def _proprio(xy=(0.0, 0.0), yaw=0.0) -> Proprio:
    return Proprio(q=np.zeros(29), dq=np.zeros(29), base_pos=np.array([xy[0], xy[1], 0.76]),
                   base_quat=np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]), base_linvel=np.zeros(3),
                   base_angvel=np.zeros(3))


def _cmd(head_xy, yaw=0.0, wrists=None) -> GlobalCommand:
    R = yaw_matrix(yaw)
    head = np.array([*head_xy, 0.76]) + R @ np.array([-0.004, 0.0, 0.394])
    w = np.array([[0.2, 0.2, 0.6], [0.2, -0.2, 0.6]]) if wrists is None else wrists
    return GlobalCommand(GlobalTargets(head, R, w), np.full(2, 0.04), np.zeros(2))


def test_targets_reach_the_local_controller_in_the_root_frame_and_small_moves_are_reached():
    local = _FakeLocal()
    g = GlobalTrackingController(local)
    pr = _proprio((1.0, 0.0), np.pi / 2)
    local.path = (np.array([1.0, 0.0]), np.pi / 2)
    g.reset(pr)
    cmd = _cmd((1.0, 0.0), np.pi / 2, wrists=np.array([[0.8, 0.3, 0.66], [1.2, 0.3, 0.66]]))
    g.step_global(cmd, pr)
    t = local.last.targets
    assert np.allclose(t.pos[1], [0.3, 0.2, -0.1]) and np.allclose(t.pos[2], [0.3, -0.2, -0.1])
    assert np.allclose(t.pos[0], [-0.004, 0.0, 0.394]) and np.allclose(t.rot[0], np.eye(3))
    assert np.allclose(local.last.compliance, 0.04)
    assert local.last.base.vx == local.last.base.vy == local.last.base.yaw_rate == 0.0  # reached, not walked


def test_a_head_target_ahead_walks_forward_and_a_turned_one_turns():
    local = _FakeLocal()
    g = GlobalTrackingController(local, GlobalTrackingConfig())
    pr = _proprio()
    g.reset(pr)
    g.step_global(_cmd((0.5, 0.0)), pr)
    b = local.last.base
    assert b.vx > 0.05 and abs(b.vy) < 1e-9 and b.yaw_rate == 0.0
    g.step_global(_cmd((0.0, 0.0), yaw=0.5), pr)
    assert local.last.base.yaw_rate > 0.0 and local.last.base.vx == 0.0


def test_the_preview_decides_before_the_target_moves():
    local = _FakeLocal()
    g = GlobalTrackingController(local)
    pr = _proprio()
    g.reset(pr)
    cmd = _cmd((0.0, 0.0))
    cmd.preview = _cmd((0.3, 0.0)).targets
    g.step_global(cmd, pr)
    assert local.last.base.vx > 0.05


def test_nan_world_targets_hold_the_last_valid_ones():
    local = _FakeLocal()
    g = GlobalTrackingController(local)
    pr = _proprio()
    g.reset(pr)
    with pytest.raises(CommandError, match="first global command"):
        bad = _cmd((0.0, 0.0))
        bad.targets.wrist_pos[0, 0] = np.nan
        g.step_global(bad, pr)
    g.step_global(_cmd((0.0, 0.0)), pr)
    held = local.last.targets.pos.copy()
    bad = _cmd((0.0, 0.0), wrists=np.array([[0.3, 0.2, 0.7], [np.nan, -0.2, 0.6]]))
    g.step_global(bad, pr)
    assert np.allclose(local.last.targets.pos, held) and g.warnings


def test_pose_noise_is_seeded_and_zero_by_default():
    pr = _proprio((0.3, 0.1), 0.2)
    p, R = PoseEstimator(PoseNoiseConfig(), 0.01).estimate(pr)
    assert np.allclose(p, pr.base_pos) and np.allclose(R, yaw_matrix(0.2))
    noisy = [PoseEstimator(PoseNoiseConfig(pos_noise_m=0.02, seed=3), 0.01).estimate(pr)[0] for _ in range(2)]
    assert np.allclose(noisy[0], noisy[1]) and not np.allclose(noisy[0], pr.base_pos)
