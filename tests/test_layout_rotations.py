"""The shared layouts and rotation conventions (rows vs columns is the classic silent bug)."""

import numpy as np
import pytest

from chip_vla import layout
from chip_vla.rotations import (
    RotationError,
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    matrix_to_quat,
    matrix_to_rot6d,
    quat_to_matrix,
    rot6d_to_matrix,
)


def test_layout_sizes_and_names():
    assert len(layout.ACTION_NAMES) == layout.ACTION_DIM == 35
    assert len(layout.STATE_NAMES) == layout.STATE_DIM == 58
    assert layout.ACTION["left.compliance"] == slice(27, 28)
    assert layout.ACTION["base.height"] == slice(34, 35)
    assert layout.STATE["right.grasp"] == slice(57, 58)
    assert layout.ACTION_NAMES[18] == "right_wrist.pos.x"
    assert layout.pose_slice("right_wrist") == slice(18, 27)
    with pytest.raises(KeyError, match="points are: head, left_wrist, right_wrist"):
        layout.pose_slice("hed")


def test_rot6d_is_first_two_rows_hand_computed():
    # 90 deg about z: x -> y.  R = [[0,-1,0],[1,0,0],[0,0,1]]; rows (0,-1,0),(1,0,0)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(matrix_to_rot6d(R), [0, -1, 0, 1, 0, 0])
    np.testing.assert_allclose(rot6d_to_matrix(np.array([0, -1, 0, 1, 0, 0.0])), R, atol=1e-12)
    # columns would give the inverse rotation: make sure we are not doing that
    assert not np.allclose(matrix_to_rot6d(R), R[:, :2].T.reshape(6))


def test_rot6d_gram_schmidt_and_errors():
    rng = np.random.default_rng(0)
    R = axis_angle_to_matrix(rng.normal(size=(20, 3)))
    x = matrix_to_rot6d(R) + 0.05 * rng.normal(size=(20, 6))
    Rd = rot6d_to_matrix(x)
    np.testing.assert_allclose(Rd @ np.swapaxes(Rd, -1, -2), np.broadcast_to(np.eye(3), Rd.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(Rd), 1.0, atol=1e-9)
    with pytest.raises(RotationError, match="parallel"):
        rot6d_to_matrix(np.array([1, 0, 0, 2, 0, 0.0]))


def test_quat_axis_angle_round_trips():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(50, 3))
    v *= (rng.uniform(0.01, 3.1, size=50) / np.linalg.norm(v, axis=1))[:, None]
    R = axis_angle_to_matrix(v)
    np.testing.assert_allclose(matrix_to_axis_angle(R), v, atol=1e-7)
    np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-9)
    # hand-computed: 90 deg about x, wxyz = (cos45, sin45, 0, 0)
    q = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0])
    np.testing.assert_allclose(quat_to_matrix(q), [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)


def _rot6d_array_path(x):
    """The batched numpy path of rot6d_to_matrix, forced (more rows than the scalar path takes)."""
    from chip_vla import rotations

    x = np.asarray(x, float)
    pad = np.tile(np.array([1.0, 0, 0, 0, 1, 0]), (rotations._SMALL // 6 + 1, 1))
    return rot6d_to_matrix(np.concatenate([x.reshape(-1, 6), pad]), strict=False)[: x.size // 6]


def test_rot6d_scalar_path_is_bit_identical_to_the_array_path():
    """The control loop decodes 3 rows per step through Python floats: the same bits as numpy's path
    (a changed last bit would change every chaotic closed-loop trajectory)."""
    rng = np.random.default_rng(3)
    for k in range(3000):
        x = rng.normal(size=(3, 6)) * 10.0 ** rng.uniform(-6, 6)
        if k % 3 == 0:  # near-parallel rows
            x[:, 3:] = x[:, :3] * rng.uniform(0.5, 2) + rng.normal(size=(3, 3)) * 10.0 ** rng.uniform(-12, -2)
        np.testing.assert_array_equal(rot6d_to_matrix(x, strict=False), _rot6d_array_path(x))
    # undecodable rows: the scalar path hands over to the array path (identity when not strict, else raises)
    bad = np.array([[0.0] * 6, [1.0, 0, 0, 2, 0, 0], [np.nan, 0, 0, 0, 1, 0]])
    np.testing.assert_array_equal(rot6d_to_matrix(bad, strict=False), np.broadcast_to(np.eye(3), (3, 3, 3)))
    with pytest.raises(RotationError, match="cannot be decoded"):
        rot6d_to_matrix(bad[1])
