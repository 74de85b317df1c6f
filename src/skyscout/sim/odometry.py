"""The simulator's drifting-odometry model: ground truth plus a seeded random-walk drift.

A stand-in for visual odometry where a test needs realistic but cheap x, y, z (the height tests, §5.2.1):
position drift is a random walk of ``drift_m_per_sqrt_s`` per axis, yaw drift one of
``yaw_drift_rad_per_sqrt_s``; per-sample white noise ``noise_m`` rides on top.
"""

from __future__ import annotations

import math

import numpy as np

from skyscout.geometry import euler_to_matrix
from skyscout.messages import GroundTruth, PoseEstimate
from skyscout.sim.config import DriftingOdometryConfig


class DriftingOdometry:
    """Turns ground truth into a drifting pose estimate, reproducibly from ``rng``."""

    def __init__(self, config: DriftingOdometryConfig, rng: np.random.Generator) -> None:
        self.cfg, self._rng = config, rng
        self.drift_m = np.zeros(3)
        self.yaw_drift_rad = 0.0
        self._last_t: float | None = None

    def update(self, gt: GroundTruth) -> PoseEstimate:
        c = self.cfg
        dt = 0.0 if self._last_t is None else max(gt.t - self._last_t, 0.0)
        self._last_t = gt.t
        sq = math.sqrt(dt)
        self.drift_m += c.drift_m_per_sqrt_s * sq * self._rng.standard_normal(3)
        self.yaw_drift_rad += c.yaw_drift_rad_per_sqrt_s * sq * float(self._rng.standard_normal())
        T = gt.T_world_body.copy()
        T[:3, :3] = euler_to_matrix(0.0, 0.0, self.yaw_drift_rad) @ T[:3, :3]
        T[:3, 3] += self.drift_m + c.noise_m * self._rng.standard_normal(3)
        return PoseEstimate(gt.t, T)
