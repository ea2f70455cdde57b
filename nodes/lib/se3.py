"""SE(3) helpers on 4x4 homogeneous matrices (rotations through scipy)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation as RotationType


def _rotation() -> type[RotationType]:
    """scipy's Rotation, imported on first use: importing scipy.spatial costs about 1 s of
    CPU (`python -X importtime`), which `rvdslam check`/`nodes` must not pay."""
    from scipy.spatial.transform import Rotation

    return Rotation


def rotation_from_rotvec(w: np.ndarray | list[float]) -> np.ndarray:
    """3x3 rotation (or (N,3,3)) from a rotation vector [rad]."""
    return _rotation().from_rotvec(w).as_matrix()


def rotation_from_quat(q: np.ndarray | list[float]) -> np.ndarray:
    """3x3 rotation (or (N,3,3)) from a quaternion `qx qy qz qw` (normalised)."""
    return _rotation().from_quat(q).as_matrix()


def make(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """A 4x4 transform from a 3x3 rotation and a translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms, (4,4) or (N,4,4)."""
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def exp(xi: np.ndarray) -> np.ndarray:
    """Transform from a twist (vx vy vz wx wy wz), exact SE(3) exponential."""
    xi = np.asarray(xi, dtype=float)
    v, w = xi[:3], xi[3:]
    theta = float(np.linalg.norm(w))
    R = rotation_from_rotvec(w)
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if theta < 1e-9:
        V = np.eye(3) + 0.5 * W
    else:
        V = (
            np.eye(3)
            + (1 - np.cos(theta)) / theta**2 * W
            + (theta - np.sin(theta)) / theta**3 * (W @ W)
        )
    return make(R, V @ v)


def log(T: np.ndarray) -> np.ndarray:
    """Twist (vx vy vz wx wy wz) of a transform, inverse of `exp`."""
    w = _rotation().from_matrix(T[:3, :3]).as_rotvec()
    theta = float(np.linalg.norm(w))
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if theta < 1e-9:
        V_inv = np.eye(3) - 0.5 * W
    else:
        a = (1 - theta / 2 * np.cos(theta / 2) / np.sin(theta / 2)) / theta**2
        V_inv = np.eye(3) - 0.5 * W + a * (W @ W)
    return np.concatenate([V_inv @ T[:3, 3], w])


def rotation_angle(T: np.ndarray) -> float | np.ndarray:
    """Rotation angle [rad] of a transform or rotation, (4,4)/(3,3) or (N,4,4)/(N,3,3).

    The norm of the rotation's log (scipy), exact near 0 where arccos((tr R - 1) / 2) loses
    half the digits.
    """
    R = np.asarray(T, dtype=float)[..., :3, :3]
    angles = np.linalg.norm(_rotation().from_matrix(R.reshape(-1, 3, 3)).as_rotvec(), axis=-1)
    return float(angles[0]) if R.ndim == 2 else angles.reshape(R.shape[:-2])


def to_tum(T: np.ndarray) -> np.ndarray:
    """`tx ty tz qx qy qz qw` of a transform."""
    return np.concatenate([T[:3, 3], _rotation().from_matrix(T[:3, :3]).as_quat()])


def from_tum(v: np.ndarray) -> np.ndarray:
    """Transform from `tx ty tz qx qy qz qw` (the quaternion is normalised)."""
    v = np.asarray(v, dtype=float)
    return make(rotation_from_quat(v[3:7]), v[:3])
