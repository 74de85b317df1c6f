"""Height above the floor (§4.2): ground-plane Hough transform, RANSAC baseline, height Kalman filter."""

from skyscout.height.config import HeightConfig, HeightKalmanConfig, HoughConfig, RansacConfig
from skyscout.height.estimator import HeightEstimate, HeightEstimator, HeightStats
from skyscout.height.hough import HoughAccumulator, HoughPeak
from skyscout.height.kalman import HeightKalman
from skyscout.height.plane import Plane, fit_plane_lsq, plane_angle_deg, plane_distance_m
from skyscout.height.ransac import RansacPlaneEstimator, ransac_plane

__all__ = [
    "HeightConfig", "HeightEstimate", "HeightEstimator", "HeightKalman", "HeightKalmanConfig", "HeightStats",
    "HoughAccumulator", "HoughConfig", "HoughPeak", "Plane", "RansacConfig", "RansacPlaneEstimator",
    "fit_plane_lsq", "plane_angle_deg", "plane_distance_m", "ransac_plane",
]  # fmt: skip
