"""SE(3), quaternions and Euler angles, vectorised over leading dimensions.

Conventions (docs/design.md): ``T_a_b`` maps points from frame b to frame a; quaternions name their order
(``quat_wxyz``); Euler angles are roll-pitch-yaw about fixed x-y-z (R = Rz(yaw) Ry(pitch) Rx(roll)).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

#: camera optical frame (x right, y down, z forward) expressed in the body FLU frame
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def quat_wxyz_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions w, x, y, z -> (..., 3, 3) rotation matrices."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) quaternions w, x, y, z with w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    q = np.empty((m.shape[0], 4))
    tr = np.trace(m, axis1=1, axis2=2)
    for i in range(m.shape[0]):  # Shepperd's method: branch on the largest diagonal term
        r = m[i]
        if tr[i] > 0:
            s = 2.0 * np.sqrt(tr[i] + 1.0)
            q[i] = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
            s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
            q[i] = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
        elif r[1, 1] > r[2, 2]:
            s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
            q[i] = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
            q[i] = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(R.shape[:-2] + (4,))


def euler_to_matrix(roll_rad: ArrayLike, pitch_rad: ArrayLike, yaw_rad: ArrayLike) -> np.ndarray:
    """Roll, pitch, yaw (same shape ...) -> (..., 3, 3), R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (np.asarray(a, dtype=np.float64) for a in (roll_rad, pitch_rad, yaw_rad))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty(np.broadcast(r, p, y).shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def matrix_to_euler(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) roll, pitch, yaw in radians (inverse of ``euler_to_matrix``)."""
    R = np.asarray(R, dtype=np.float64)
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def yaw_of(T_world_body: np.ndarray) -> float:
    """The heading (rad, ENU, from +x towards +y) of a (4, 4) pose or (3, 3) rotation: atan2(R[1,0], R[0,0])."""
    return math.atan2(float(T_world_body[1, 0]), float(T_world_body[0, 0]))


def quat_wxyz_to_euler(quat_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) -> (..., 3) roll, pitch, yaw; the closed forms of §4.3 eqs. 6-8."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))  # eq. 6
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))  # eq. 7
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))  # eq. 8
    return np.stack([roll, pitch, yaw], axis=-1)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two (3,) vectors; ~10x faster than ``np.cross`` for single vectors (hot loops)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def wrap_angle(angle_rad: np.ndarray | float, *, include_pi: bool = False) -> np.ndarray | float:
    """Wrap to [-pi, pi); ``include_pi``: to (-pi, pi] instead, +pi stays +pi (the fusion filter's angles and
    innovations, docs/fusion.md)."""
    if include_pi:  # no asarray: a scalar stays a Python scalar in the filter's per-sample updates
        return math.pi - (math.pi - angle_rad) % (2.0 * math.pi)
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation and (..., 3) translation -> (..., 4, 4) homogeneous transform."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    T = np.zeros(np.broadcast_shapes(R.shape[:-2], t.shape[:-1]) + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms."""
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Apply (4, 4) ``T_a_b`` to (..., 3) points in frame b, giving points in frame a."""
    return np.asarray(points_b) @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    """(..., 3) vectors ENU -> NED (x_n = y_e, y_n = x_e, z_n = -z_e)."""
    v = np.asarray(v_enu, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    """(..., 3) vectors NED -> ENU (the map is its own inverse)."""
    return enu_to_ned(v_ned)


class CellLattice:
    """Cell geometry shared by 2-D grids: row = y index, column = x index, square cells of ``resolution_m``,
    ``origin_xy_m`` the world (x, y) of the outer corner of cell [0, 0]. Subclasses give ``_cells_shape``."""

    origin_xy_m: tuple[float, float]
    resolution_m: float

    def _cells_shape(self) -> tuple[int, int]:
        raise NotImplementedError

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(W,) world x and (H,) world y of the cell centres, metres."""
        h, w = self._cells_shape()
        x = self.origin_xy_m[0] + (np.arange(w) + 0.5) * self.resolution_m
        y = self.origin_xy_m[1] + (np.arange(h) + 0.5) * self.resolution_m
        return x, y

    def index_of(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) world x, y -> (N, 2) int (row, col); may lie outside the grid."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        col = np.floor((xy[:, 0] - self.origin_xy_m[0]) / self.resolution_m).astype(np.int64)
        row = np.floor((xy[:, 1] - self.origin_xy_m[1]) / self.resolution_m).astype(np.int64)
        return np.stack([row, col], axis=1)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (3,) -> (3, 3)."""
    th = math.sqrt(float(w @ w))
    K = _skew(w)
    if th < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1 - math.cos(th)) / (th * th) * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """(3, 3) -> rotation vector (3,)."""
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    th = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return 0.5 * v
    return th / (2 * math.sin(th)) * v
