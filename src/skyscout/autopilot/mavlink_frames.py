"""ENU/FLU <-> NED/FRD: the only place in skyscout where NED and FRD exist (docs/design.md, §4.3).

skyscout's world is ENU and its body FLU (REP-103); MAVLink's local frames are NED and its body frame FRD.
The conversion is the one MAVROS applies for the dissertation's pose injection (§4.3, §5.3):

* world: ``x_ned = y_enu, y_ned = x_enu, z_ned = -z_enu`` (``R_NED_ENU``, its own inverse);
* body:  ``x_frd = x_flu, y_frd = -y_flu, z_frd = -z_flu`` (``R_FLU_FRD``, its own inverse);
* attitude: ``R_ned_frd = R_NED_ENU @ R_enu_flu @ R_FLU_FRD``; yaw ``psi_ned = pi/2 - psi_enu``.

All functions are pure and exact up to floating point (the matrices hold only 0 and +-1).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from skyscout.geometry import make_T, matrix_to_euler, matrix_to_quat_wxyz, wrap_angle

#: world ENU -> NED (x and y swap, z flips); symmetric and its own inverse
R_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: body FRD -> FLU (y and z flip); its own inverse
R_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def T_ned_frd_of(T_enu_flu: np.ndarray) -> np.ndarray:
    """(4, 4) pose of an FLU body in the ENU world -> the same pose as FRD body in the NED world."""
    T = np.asarray(T_enu_flu, dtype=np.float64)
    R = R_NED_ENU @ T[:3, :3] @ R_FLU_FRD
    return make_T(R, R_NED_ENU @ T[:3, 3])


def T_enu_flu_of(T_ned_frd: np.ndarray) -> np.ndarray:
    """Inverse of ``T_ned_frd_of``."""
    T = np.asarray(T_ned_frd, dtype=np.float64)
    return make_T(R_NED_ENU @ T[:3, :3] @ R_FLU_FRD, R_NED_ENU @ T[:3, 3])


def pose_enu_to_ned(T_world_body: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``T_world_body`` (ENU world, FLU body) -> (position_ned_m (3,), quat_wxyz_ned_frd (4,), rpy_ned_rad (3,)).

    The quaternion rotates FRD body vectors into NED (MAVLink ODOMETRY ``q``, w first); the roll, pitch, yaw
    are the same attitude as z-y-x Euler angles (VISION_POSITION_ESTIMATE).
    """
    T = T_ned_frd_of(T_world_body)
    return T[:3, 3].copy(), matrix_to_quat_wxyz(T[:3, :3]), matrix_to_euler(T[:3, :3])


def vector_enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    """(3,) world vector (position, velocity) ENU -> NED."""
    return R_NED_ENU @ np.asarray(v_enu, dtype=np.float64)


def vector_ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    """(3,) world vector NED -> ENU."""
    return R_NED_ENU @ np.asarray(v_ned, dtype=np.float64)


def vector_flu_to_frd(v_flu: ArrayLike) -> np.ndarray:
    """(3,) body vector (velocity, rate, mount offset) FLU -> FRD."""
    return R_FLU_FRD @ np.asarray(v_flu, dtype=np.float64)


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading about +z up from east -> heading about +z down from north, wrapped to [-pi, pi)."""
    return float(wrap_angle(math.pi / 2.0 - yaw_enu_rad))


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Inverse of ``yaw_enu_to_ned`` (the map is its own inverse)."""
    return float(wrap_angle(math.pi / 2.0 - yaw_ned_rad))
