"""The height Kalman filter of §4.2.1: state (z, z-dot, z-ddot), constant-acceleration model (eq. 1).

    z_k+1     = z_k + dt z-dot_k + dt^2 / 2 z-ddot_k          (eq. 1)
    z-dot_k+1 = z-dot_k + dt z-ddot_k
    z-ddot_k+1 = z-ddot_k

The IMU drives the model: each IMU sample sets z-ddot to the measured vertical acceleration, with the
IMU's noise as its variance and no correlation with the rest of the state (an input, not an estimate),
and eq. 1 carries it forward until the next sample. Between IMU samples, or without an IMU, z-ddot
follows a random walk (white jerk). ``constant_velocity`` drops z-ddot (held at 0) for recorded logs
that carry no IMU. Observations: height (rangefinder, odometry) and optionally vertical velocity.
"""

from __future__ import annotations

import math

import numpy as np

from skyscout.height.config import HeightKalmanConfig
from skyscout.process_noise import white_jerk_q

_H_HEIGHT = np.array([1.0, 0.0, 0.0])
_H_SPEED = np.array([0.0, 1.0, 0.0])


class HeightKalman:
    """3-state height filter; ``x`` = (z, z-dot, z-ddot), ``P`` its covariance (both read-only views)."""

    def __init__(self, config: HeightKalmanConfig) -> None:
        self.config = config
        self._x = np.zeros(3)
        self._P = np.diag([1e6, 1e2, 1e2])
        self.initialised = False

    @property
    def x(self) -> np.ndarray:
        v = self._x.view()
        v.flags.writeable = False
        return v

    @property
    def P(self) -> np.ndarray:
        v = self._P.view()
        v.flags.writeable = False
        return v

    def initialise(self, z_m: float, var_m2: float, zdot_m_s: float = 0.0) -> None:
        """Start from a first height measurement; velocity from the config's prior, acceleration unknown."""
        c = self.config
        self._x[:] = (z_m, zdot_m_s, 0.0)
        a_var = c.accel_std_m_s2**2 if c.process == "imu" else 0.0
        self._P = np.diag([var_m2, c.initial_velocity_std_m_s**2, a_var])
        self.initialised = True

    def set_acceleration(self, accel_m_s2: float, var_m2_s4: float | None = None) -> None:
        """The IMU input: z-ddot := the measured vertical acceleration (ignored by ``constant_velocity``)."""
        if self.config.process != "imu" or not math.isfinite(accel_m_s2):
            return
        var = self.config.accel_std_m_s2**2 if var_m2_s4 is None else var_m2_s4
        self._x[2] = accel_m_s2
        self._P[2, :] = 0.0
        self._P[:, 2] = 0.0
        self._P[2, 2] = var

    def predict(self, dt_s: float, accel_m_s2: float | None = None, accel_var_m2_s4: float | None = None) -> None:
        """eq. 1 over ``dt_s``; ``accel_m_s2`` (if given) first becomes the input for this interval."""
        if accel_m_s2 is not None:
            self.set_acceleration(accel_m_s2, accel_var_m2_s4)
        if dt_s <= 0.0:
            return
        dt = dt_s
        c = self.config
        if c.process == "imu":
            F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])  # eq. 1
            Q = c.jerk_psd_m2_s5 * white_jerk_q(dt)  # continuous white jerk, integrated over dt
        else:
            F = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])  # eq. 1 with z-ddot = 0
            q = c.cv_accel_psd_m2_s3
            Q = q * np.array([[dt**3 / 3, dt**2 / 2, 0.0], [dt**2 / 2, dt, 0.0], [0.0, 0.0, 0.0]])
        self._x = F @ self._x
        self._P = F @ self._P @ F.T + Q

    def _update(self, H: np.ndarray, value: float, var: float) -> float:
        S = float(H @ self._P @ H) + var
        K = self._P @ H / S
        innovation = value - float(H @ self._x)
        self._x = self._x + K * innovation
        IKH = np.eye(3) - np.outer(K, H)
        self._P = IKH @ self._P @ IKH.T + var * np.outer(K, K)  # Joseph form: stays symmetric, PSD
        return innovation * innovation / S

    def update(self, z_meas_m: float, var_m2: float) -> float:
        """Height observation; returns the normalised innovation squared."""
        if not self.initialised:
            self.initialise(z_meas_m, var_m2)
            return 0.0
        return self._update(_H_HEIGHT, z_meas_m, var_m2)

    def update_velocity(self, zdot_meas_m_s: float, var_m2_s2: float) -> float:
        """Vertical-velocity observation (when a source has one)."""
        if not self.initialised:
            return 0.0
        return self._update(_H_SPEED, zdot_meas_m_s, var_m2_s2)
