"""Data fusion (§4.3): the 18-state linear Kalman filter of eq. 5 over visual SLAM, height and IMU."""

from skyscout.fusion.config import FusionConfig
from skyscout.fusion.kalman import (
    FusedState,
    FusionKalman,
    FusionStats,
    ObservationStatus,
    imu_observation,
    pose_to_euler,
    selection_matrix,
    transition_matrix,
)

__all__ = [
    "FusedState", "FusionConfig", "FusionKalman", "FusionStats", "ObservationStatus", "imu_observation",
    "pose_to_euler", "selection_matrix", "transition_matrix",
]  # fmt: skip
