"""Visual SLAM: RGB-D Frame-to-Map odometry (dissertation §4.1.1, Figure 13)."""

from skyscout.slam.config import OdometryConfig
from skyscout.slam.odometry import OdometryResult, RgbdOdometry

__all__ = ["OdometryConfig", "OdometryResult", "RgbdOdometry"]
