"""The simulated flight controller's own state estimator (it never sees ground truth).

Attitude: gyro integration with bias, corrected towards the external-navigation attitude
(ArduPilot EK3_SRC1_YAW=6) and, weakly, towards gravity from the accelerometer.
Position/velocity: per-axis Kalman filter on [p, v, accel bias] driven by the IMU and
corrected by external-navigation positions (EK3_SRC1_POSXY=6, POSZ=6).
"""

from __future__ import annotations

import math

import numpy as np

from skyscout.geometry import cross3, so3_exp, so3_log
from skyscout.messages import ImuSample, PoseEstimate

GRAVITY_M_S2 = 9.80665


class NavEstimator:
    """Attitude + position/velocity estimate from IMU and vision poses."""

    def __init__(
        self,
        accel_noise: float,
        accel_bias_walk: float,
        vision_noise_m: float,
        attitude_gain: float = 0.15,
        gyro_bias_gain: float = 0.01,
        gravity_gain: float = 0.002,
    ) -> None:
        self.R_world_body = np.eye(3)
        self.gyro_bias = np.zeros(3)
        self.x = np.zeros((3, 3))  # per axis: position, velocity, world-frame accel bias
        self.P = np.tile(np.diag([1.0, 1.0, 0.05]), (3, 1, 1))
        self._qa, self._qb, self._r = accel_noise**2, accel_bias_walk**2, vision_noise_m**2
        self._k_att, self._k_bias, self._k_grav = attitude_gain, gyro_bias_gain, gravity_gain
        self.initialised = False
        self.last_vision_t = -math.inf
        self.omega_body = np.zeros(3)
        self.acc_world = np.zeros(3)  # the last IMU sample's acceleration in the world frame, gravity removed
        self._last_imu_t: float | None = None

    def predict(self, imu: ImuSample) -> None:
        if self._last_imu_t is None:
            self._last_imu_t = imu.t
            return
        dt = imu.t - self._last_imu_t
        self._last_imu_t = imu.t
        if dt <= 0:
            return
        self.omega_body = imu.gyro_rad_s - self.gyro_bias
        self.R_world_body = self.R_world_body @ so3_exp(self.omega_body * dt)
        # weak tilt correction: rotate the estimated gravity direction towards the measured one
        a = imu.accel_m_s2
        n = float(np.linalg.norm(a))
        if abs(n - GRAVITY_M_S2) < 0.5:
            up_meas = a / n
            up_est = self.R_world_body.T[:, 2]
            self.R_world_body = self.R_world_body @ so3_exp(self._k_grav * cross3(up_est, up_meas))
        acc_world = self.R_world_body @ a - np.array([0.0, 0.0, GRAVITY_M_S2])
        self.acc_world = acc_world
        F = np.array([[1.0, dt, -0.5 * dt * dt], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
        B = np.array([0.5 * dt * dt, dt, 0.0])
        Q = np.diag([self._qa * dt**3 / 3.0, self._qa * dt, self._qb * dt])  # continuous white accel noise
        self.x = self.x @ F.T + acc_world[:, None] * B[None, :]
        self.P = F @ self.P @ F.T + Q

    def update_vision(self, pose: PoseEstimate) -> None:
        p = pose.T_world_body[:3, 3]
        R_vis = pose.T_world_body[:3, :3]
        self.last_vision_t = pose.t
        if not self.initialised:
            self.R_world_body = R_vis.copy()
            self.x[:] = 0.0
            self.x[:, 0] = p
            self.P = np.tile(np.diag([self._r, 0.01, 0.05]), (3, 1, 1))
            self.initialised = True
            return
        # position: H = [1, 0, 0] per axis
        S = self.P[:, 0, 0] + self._r
        K = self.P[:, :, 0] / S[:, None]
        innov = p - self.x[:, 0]
        self.x += K * innov[:, None]
        self.P -= K[:, :, None] * self.P[:, 0, None, :]
        # attitude: complementary step towards the vision attitude, and gyro bias from the residual
        e = so3_log(self.R_world_body.T @ R_vis)
        self.R_world_body = self.R_world_body @ so3_exp(self._k_att * e)
        self.gyro_bias -= self._k_bias * e

    @property
    def position_m(self) -> np.ndarray:
        return self.x[:, 0].copy()

    @property
    def velocity_m_s(self) -> np.ndarray:
        return self.x[:, 1].copy()

    @property
    def yaw_rad(self) -> float:
        R = self.R_world_body
        return math.atan2(R[1, 0], R[0, 0])
