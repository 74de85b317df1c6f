"""Analytic flights for the fusion filter's tests and benchmark: exact truth, IMU and vision messages.

Every quantity (x, y, z, roll, pitch, yaw) is ``c0 + c1 t + sum_k A_k sin(w_k t + phi_k)``, so its rate and
acceleration are exact. The IMU reads body rates omega = E(roll, pitch) (roll', pitch', yaw') and the
specific force f = R' (a + (0, 0, g)) (reads +g on z at rest), plus white noise; vision poses carry
position noise and a small body-frame rotation noise. Randomness only through the ``rng`` passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from skyscout.geometry import euler_to_matrix, make_T, wrap_angle
from skyscout.messages import ImuSample, PoseEstimate


@dataclass(frozen=True)
class Motion:
    """One quantity: c0 + c1 t + sum A sin(w t + phi)."""

    c0: float = 0.0
    c1: float = 0.0
    terms: tuple[tuple[float, float, float], ...] = ()  # (A, w rad/s, phi rad)

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=np.float64)
        q = self.c0 + self.c1 * t
        dq = np.full_like(t, self.c1)
        ddq = np.zeros_like(t)
        for A, w, phi in self.terms:
            q = q + A * np.sin(w * t + phi)
            dq = dq + A * w * np.cos(w * t + phi)
            ddq = ddq - A * w * w * np.sin(w * t + phi)
        return q, dq, ddq


@dataclass(frozen=True)
class Trajectory:
    """x, y, z (m) and roll, pitch, yaw (rad, yaw unwrapped) as analytic motions."""

    motions: tuple[Motion, Motion, Motion, Motion, Motion, Motion]

    def eval(self, t: np.ndarray) -> np.ndarray:
        """(3, 6, n): value, rate, acceleration of every quantity at times t."""
        return np.stack([np.stack(m.eval(t)) for m in self.motions], axis=1)


def room_trajectory(yaw0_rad: float = 0.0, yaw_rate_rad_s: float = 0.0) -> Trajectory:
    """A smooth 1-2 m loop at ~1 m height with a few degrees of roll/pitch and a yaw swing."""
    return Trajectory(
        (
            Motion(0.0, 0.0, ((1.5, 0.6, 0.0), (0.2, 1.7, 0.3))),
            Motion(0.0, 0.0, ((1.0, 0.45, 1.0), (0.15, 2.1, 0.0))),
            Motion(1.0, 0.0, ((0.2, 0.8, 0.5),)),
            Motion(0.0, 0.0, ((math.radians(4.0), 1.1, 0.0),)),
            Motion(0.0, 0.0, ((math.radians(3.0), 0.9, 0.7),)),
            Motion(yaw0_rad, yaw_rate_rad_s, ((math.radians(20.0), 0.5, 0.0),)),
        )
    )


@dataclass
class SyntheticFlight:
    """Messages in timestamp order and the truth at the IMU and vision times."""

    trajectory: Trajectory
    messages: list = field(default_factory=list)
    imu_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    vision_t: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def truth(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (n, 3), velocity (n, 3), Euler angles (n, 3) with yaw wrapped to [-pi, pi)."""
        s = self.trajectory.eval(np.atleast_1d(t))
        euler = s[0, 3:].T.copy()
        euler[:, 2] = wrap_angle(euler[:, 2])
        return s[0, :3].T, s[1, :3].T, euler


def simulate(
    trajectory: Trajectory,
    duration_s: float,
    rng: np.random.Generator,
    imu_rate_hz: float = 200.0,
    vision_rate_hz: float = 30.0,
    position_std_m: float = 0.01,
    angle_std_deg: float = 0.5,
    gyro_std_rad_s: float = 0.005,
    accel_std_m_s2: float = 0.05,
    gravity_m_s2: float = 9.80665,
    t0: float = 0.0,
    accel_bias_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0),
    tilt_error_deg: float = 0.0,
) -> SyntheticFlight:
    """IMU samples at ``imu_rate_hz`` and vision poses at ``vision_rate_hz`` over ``duration_s``.

    ``accel_bias_m_s2``: a constant body-frame accelerometer bias; ``tilt_error_deg``: a constant roll error
    of the vision attitude (a SLAM frame tilted against gravity) - the two errors eq. 5 has no state for.
    """
    imu_t = t0 + np.arange(int(duration_s * imu_rate_hz)) / imu_rate_hz
    vis_t = t0 + np.arange(int(duration_s * vision_rate_hz)) / vision_rate_hz
    s = trajectory.eval(imu_t)
    roll, pitch, yaw = s[0, 3], s[0, 4], s[0, 5]
    droll, dpitch, dyaw = s[1, 3], s[1, 4], s[1, 5]
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    omega = np.stack([droll - sp * dyaw, cr * dpitch + sr * cp * dyaw, -sr * dpitch + cr * cp * dyaw], axis=1)
    R = euler_to_matrix(roll, pitch, yaw)
    a_g = s[2, :3].T + np.array([0.0, 0.0, gravity_m_s2])
    f = np.einsum("nji,nj->ni", R, a_g)  # R' (a + g z)
    omega += rng.normal(0.0, gyro_std_rad_s, omega.shape)
    f += rng.normal(0.0, accel_std_m_s2, f.shape) + np.asarray(accel_bias_m_s2, dtype=np.float64)
    msgs: list = [(t, 1, ImuSample(float(t), omega[i], f[i])) for i, t in enumerate(imu_t)]
    sv = trajectory.eval(vis_t)
    Rv = euler_to_matrix(sv[0, 3], sv[0, 4], sv[0, 5])
    noise = np.radians(angle_std_deg) * rng.standard_normal((len(vis_t), 3))
    noise[:, 0] += np.radians(tilt_error_deg)
    Rn = euler_to_matrix(noise[:, 0], noise[:, 1], noise[:, 2])
    pv = sv[0, :3].T + rng.normal(0.0, position_std_m, (len(vis_t), 3))
    T = make_T(Rv @ Rn, pv)
    msgs += [(t, 0, PoseEstimate(float(t), T[i])) for i, t in enumerate(vis_t)]
    msgs.sort(key=lambda m: (m[0], m[1]))  # vision before the IMU at equal times
    return SyntheticFlight(trajectory, [m[2] for m in msgs], imu_t, vis_t)
