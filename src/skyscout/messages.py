"""Immutable, timestamped messages that flow between sources, blocks and autopilots.

Frames follow docs/design.md: world ENU, body FLU, camera optical (x right, y down, z forward).
Time is float seconds on the run's one clock (simulation time in the simulator).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


def _frozen(array: np.ndarray, dtype: type | np.dtype) -> np.ndarray:
    out = np.array(array, dtype=dtype, copy=True)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, slots=True)
class ImuSample:
    """IMU reading in the body (FLU) frame.

    ``gyro_rad_s`` (3,) angular rate; ``accel_m_s2`` (3,) specific force (reads +g on z at rest).
    """

    t: float
    gyro_rad_s: np.ndarray
    accel_m_s2: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "gyro_rad_s", _frozen(self.gyro_rad_s, np.float64))
        object.__setattr__(self, "accel_m_s2", _frozen(self.accel_m_s2, np.float64))


class RangeStatus(enum.IntEnum):
    """Rangefinder status, as a VL53L1X reports it."""

    VALID = 0
    NO_TARGET = 1  # nothing within max range: range_m is +inf (REP-117 convention)


@dataclass(frozen=True, slots=True)
class RangeSample:
    """Downward rangefinder reading along the sensor axis (slant range when tilted)."""

    t: float
    range_m: float
    status: RangeStatus = RangeStatus.VALID
    min_range_m: float = 0.04
    max_range_m: float = 4.0


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the (depth-registered) camera, pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, slots=True)
class RgbdFrame:
    """A registered colour + depth frame.

    ``rgb`` (H, W, 3) uint8; ``depth_m`` (H, W) float32 metres along the optical axis, 0 = invalid.
    """

    t: float
    rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: CameraIntrinsics

    def __post_init__(self) -> None:
        object.__setattr__(self, "rgb", _frozen(self.rgb, np.uint8))
        object.__setattr__(self, "depth_m", _frozen(self.depth_m, np.float32))


@dataclass(frozen=True, slots=True)
class PoseEstimate:
    """A pose of the body in the world: ``T_world_body`` (4, 4) float64.

    ``reset_counter`` increments whenever the estimator re-initialised (MAVLink ODOMETRY semantics).
    """

    t: float
    T_world_body: np.ndarray
    quality: float = 1.0
    reset_counter: int = 0
    covariance: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        T = _frozen(self.T_world_body, np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"T_world_body must be 4x4, got {T.shape}")
        object.__setattr__(self, "T_world_body", T)
        if self.covariance is not None:
            object.__setattr__(self, "covariance", _frozen(self.covariance, np.float64))

    @property
    def position_m(self) -> np.ndarray:
        return self.T_world_body[:3, 3]


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """Exact vehicle state from the simulator: pose (world ENU, body FLU), velocity in the world frame."""

    t: float
    T_world_body: np.ndarray
    velocity_m_s: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_world_body", _frozen(self.T_world_body, np.float64))
        object.__setattr__(self, "velocity_m_s", _frozen(self.velocity_m_s, np.float64))


Message = ImuSample | RangeSample | RgbdFrame | PoseEstimate | GroundTruth
