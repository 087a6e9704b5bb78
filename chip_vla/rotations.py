"""Rotation conversions used by every layer (numpy, batched over leading axes).

Conventions
-----------
* ``rot6d`` is the first two **rows** of the rotation matrix, ``(r00 r01 r02 r10 r11 r12)``,
  as Isaac-GR00T and pytorch3d's ``matrix_to_rotation_6d`` define it. Decoding
  (:func:`rot6d_to_matrix`) is Gram–Schmidt on those rows; the third row is their cross product.
* Quaternions are ``(w, x, y, z)`` (MuJoCo's order), unit norm.
* Axis-angle is a 3-vector ``angle * axis``.
"""

from __future__ import annotations

import math

import numpy as np

from chip_vla.errors import ChipVlaError

_EPS = 1e-9


class RotationError(ChipVlaError, ValueError):
    """A rotation that cannot be decoded (degenerate rot6d, zero quaternion, ...)."""


def matrix_to_rot6d(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6): the first two rows."""
    R = np.asarray(R, dtype=np.float64)
    return R[..., :2, :].reshape(*R.shape[:-2], 6)


def rot6d_to_matrix(x: np.ndarray, *, strict: bool = True) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram–Schmidt on the two rows.

    strict: raise :class:`RotationError` when a row has near-zero norm or the two rows are
        near-parallel (the 6D vector carries no rotation); otherwise return identity there.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1] != 6:
        raise RotationError(f"rot6d needs 6 values in the last axis, got shape {x.shape}")
    if x.size <= _SMALL:  # the control loop decodes 3 rows per step: scalar arithmetic, same bits
        R = _rot6d_rows(x.reshape(-1, 6).tolist(), strict)
        if R is not None:
            return R.reshape(*x.shape[:-1], 3, 3)
    a1, a2 = x[..., 0:3], x[..., 3:6]
    n1 = np.linalg.norm(a1, axis=-1, keepdims=True)
    b1 = a1 / np.maximum(n1, _EPS)
    a2p = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    n2 = np.linalg.norm(a2p, axis=-1, keepdims=True)
    bad = (n1[..., 0] < 1e-6) | (n2[..., 0] < 1e-6) | ~np.all(np.isfinite(x), axis=-1)
    if strict and np.any(bad):
        raise RotationError(
            "rot6d cannot be decoded: a row is zero, non-finite, or the two rows are parallel "
            f"(got {x[bad][:1].tolist()}); expected two non-parallel 3-vectors (first two rows of R)"
        )
    b2 = a2p / np.maximum(n2, _EPS)
    b3 = np.cross(b1, b2)
    R = np.stack([b1, b2, b3], axis=-2)
    if np.any(bad):
        R[bad] = np.eye(3)
    return R


_SMALL = 48  # up to 8 rot6d rows go through the scalar path


def _rot6d_rows(rows: list[list[float]], strict: bool) -> np.ndarray | None:
    """Gram–Schmidt on a few rows in Python floats, operation for operation as the array path (so the
    result is bit-identical: the array path's norms and dot products are sequential sums of 3 terms).

    Returns None for a row that cannot be decoded, so the array path raises or fills identity.
    """
    out = []
    for a1x, a1y, a1z, a2x, a2y, a2z in rows:
        n1 = math.sqrt(a1x * a1x + a1y * a1y + a1z * a1z)
        m1 = n1 if n1 > _EPS else _EPS
        b1x, b1y, b1z = a1x / m1, a1y / m1, a1z / m1
        s = b1x * a2x + b1y * a2y + b1z * a2z
        px, py, pz = a2x - s * b1x, a2y - s * b1y, a2z - s * b1z
        n2 = math.sqrt(px * px + py * py + pz * pz)
        if not (n1 >= 1e-6 and n2 >= 1e-6) or not math.isfinite(a1x + a1y + a1z + a2x + a2y + a2z):
            return None
        m2 = n2 if n2 > _EPS else _EPS
        b2x, b2y, b2z = px / m2, py / m2, pz / m2
        out.append((b1x, b1y, b1z, b2x, b2y, b2z,
                    b1y * b2z - b1z * b2y, b1z * b2x - b1x * b2z, b1x * b2y - b1y * b2x))
    return np.array(out, dtype=np.float64)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) wxyz -> (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < _EPS):
        raise RotationError("zero quaternion cannot be decoded; expected a unit (w, x, y, z)")
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) wxyz with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):
        t = np.trace(m)
        if t > 0:
            s = np.sqrt(t + 1.0) * 2
            out[i] = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
            out[i] = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif m[1, 1] > m[2, 2]:
            s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
            out[i] = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        else:
            s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
            out[i] = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    out[out[:, 0] < 0] *= -1
    return out.reshape(*R.shape[:-2], 4)


def axis_angle_to_matrix(v: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vector -> (..., 3, 3) (Rodrigues)."""
    v = np.asarray(v, dtype=np.float64)
    th = np.linalg.norm(v, axis=-1, keepdims=True)
    k = v / np.maximum(th, _EPS)
    kx, ky, kz = np.moveaxis(k, -1, 0)
    z = np.zeros_like(kx)
    K = np.stack([np.stack([z, -kz, ky], -1), np.stack([kz, z, -kx], -1), np.stack([-ky, kx, z], -1)], -2)
    th = th[..., None]
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) rotation vector, angle in [0, pi]."""
    R = np.asarray(R, dtype=np.float64)
    c = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    th = np.arccos(c)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.sin(th)
    small = s < 1e-6
    out = np.where(small[..., None], 0.5 * w, w * (th / np.where(small, 1.0, 2 * s))[..., None])
    # near pi: axis from the diagonal
    near_pi = small & (th > 3.0)
    if np.any(near_pi):
        Rp = R[near_pi]
        axes = np.sqrt(np.clip((np.diagonal(Rp, axis1=-2, axis2=-1) + 1) / 2, 0, 1))
        for i, m in enumerate(Rp):
            j = int(np.argmax(axes[i]))
            a = m[:, j] + np.eye(3)[j]
            axes[i] = a / np.linalg.norm(a)
        out[near_pi] = axes * th[near_pi][..., None]
    return out


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angle [rad] between rotations (..., 3, 3)."""
    Rr = np.swapaxes(R_a, -1, -2) @ R_b
    c = np.clip((np.trace(Rr, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    return np.arccos(c)


def yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
