"""The 18-state linear Kalman filter of §4.3 (eqs. 5, 9-11): visual SLAM + height + IMU -> one pose.

State (eq. 5), in the dissertation's grouping::

    x = (p_x, p_y, p_z,  v_x, v_y, v_z,  a_x, a_y, a_z,          world ENU, m, m/s, m/s^2
         roll, pitch, yaw,  its rates,  its accelerations)       rad, rad/s, rad/s^2 (Euler angles, eqs. 6-8)

Transition (eqs. 9-10): constant acceleration per quantity q in (x, y, z, roll, pitch, yaw)::

    [q, q', q'']_k+1 = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]] [q, q', q'']_k          (eq. 9)

so F (eq. 10) is that 3x3 block on every quantity and zero between quantities. Observations (eq. 11) are
selection matrices H: a vision pose picks (p, roll, pitch, yaw), a height picks p_z, the accelerometer
picks a (after rotation to the world and removal of gravity), the gyro picks the Euler rates (after
the kinematic conversion below).

Why six 3x3 filters are exact. With F block-diagonal per quantity, white-jerk process noise Q per
quantity, every H picking one component per quantity and a diagonal measurement covariance R, the
prediction F P F' + Q, the innovation covariance H P H' + R (diagonal) and the update (I - K H) P all keep
P block-diagonal per quantity: the 18-state filter *is* six independent 3-state filters. The state is
therefore stored as ``x[6, 3]`` (quantity, [value, rate, acceleration]) and ``P[6, 3, 3]``, and every step
is one vectorised NumPy operation over the six quantities. ``to_dense`` gives the 18-vector and 18x18
covariance in eq. 5 order; tests/test_fusion.py checks the equality against a dense 18-state filter.
The approximations are in the preprocessing, not in the filter, and are the dissertation's linear model:

* gyro -> Euler rates: (roll', pitch', yaw') = E(roll, pitch)^-1 omega_body at the *estimated* roll and
  pitch (exact kinematics, linearised at the estimate); its noise covariance is the diagonal of
  sigma^2 E^-1 E^-T = sigma^2 diag(1 + tan^2 pitch, 1, 1 / cos^2 pitch) (cross terms dropped).
  ``gyro_model="small_angle"`` uses E = I (Euler rates = body rates).
* accelerometer -> world acceleration: a = R(roll, pitch, yaw) f_body - (0, 0, g) at the estimated
  attitude; noise sigma^2 I (isotropic noise stays isotropic under rotation) plus g^2 times the larger
  roll/pitch variance on x and y (tilt error leaks gravity); its correlation with the attitude is dropped.
* vision pose: the diagonal of ``PoseEstimate.covariance`` (x, y, z, roll, pitch, yaw) or the config's
  standard deviations; cross terms dropped.

Angles: roll and yaw are kept in (-pi, pi] and their innovations are wrapped to (-pi, pi], so a yaw
crossing +-180 deg is a small innovation, never a 2 pi one.

Time: every message carries its timestamp; the filter is propagated to it before the update and never
reads a clock. An observation older than the last update is stale (rejected, counted), a non-finite one
is rejected and counted. ``predict(t)`` extrapolates without changing the filter.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import asdict, dataclass, fields

import numpy as np
from scipy.stats import chi2

from skyscout.errors import InputError
from skyscout.fusion.config import FusionConfig
from skyscout.geometry import euler_to_matrix, make_T, wrap_angle
from skyscout.messages import ImuSample, PoseEstimate
from skyscout.process_noise import white_jerk_q

log = logging.getLogger(__name__)

_AR6 = np.arange(6)
_LIN = np.arange(3)  # x, y, z
_ANG = np.arange(3, 6)  # roll, pitch, yaw
# eq. 5 order of the internal (quantity, component) grid: dense index = group * 9 + component * 3 + axis
_DENSE_INDEX = np.array([[(a // 3) * 9 + c * 3 + a % 3 for c in range(3)] for a in range(6)])
_DENSE_FLAT = _DENSE_INDEX.reshape(-1)


def transition_matrix(dt_s: float) -> np.ndarray:
    """The dense 18x18 F of eq. 10 in eq. 5 order (the filter itself applies its 3x3 block, eq. 9)."""
    F = np.eye(18)
    for g in range(2):  # linear, angular group
        b = 9 * g
        F[b : b + 3, b + 3 : b + 6] = dt_s * np.eye(3)
        F[b : b + 3, b + 6 : b + 9] = 0.5 * dt_s * dt_s * np.eye(3)
        F[b + 3 : b + 6, b + 6 : b + 9] = dt_s * np.eye(3)
    return F


def selection_matrix(kind: str) -> np.ndarray:
    """The dense H of eq. 11 for ``kind`` in ("vision", "height", "accel", "gyro", "imu"), eq. 5 order."""
    picks = {
        "vision": [(a, 0) for a in range(6)],
        "height": [(2, 0)],
        "accel": [(a, 2) for a in range(3)],
        "gyro": [(a, 1) for a in range(3, 6)],
        "imu": [(a, 2) for a in range(3)] + [(a, 1) for a in range(3, 6)],
    }
    if kind not in picks:
        raise InputError(f"unknown observation kind {kind!r}")
    H = np.zeros((len(picks[kind]), 18))
    for row, (a, c) in enumerate(picks[kind]):
        H[row, _DENSE_INDEX[a, c]] = 1.0
    return H


def pose_to_euler(T_world_body: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw of a pose by eqs. 6-8, with the quaternion products read off the rotation matrix.

    For the unit quaternion (w, x, y, z) of R: 2 (w x + y z) = R[2, 1], 1 - 2 (x^2 + y^2) = R[2, 2],
    2 (w y - z x) = -R[2, 0], 2 (w z + x y) = R[1, 0], 1 - 2 (y^2 + z^2) = R[0, 0]; so this is exactly
    ``geometry.quat_wxyz_to_euler(matrix_to_quat_wxyz(R))`` without the quaternion round trip (tested).
    """
    R = T_world_body
    r21, r22, r20, r10, r00 = float(R[2, 1]), float(R[2, 2]), float(R[2, 0]), float(R[1, 0]), float(R[0, 0])
    roll = math.atan2(r21, r22)  # eq. 6
    pitch = math.asin(max(-1.0, min(1.0, -r20)))  # eq. 7
    yaw = math.atan2(r10, r00)  # eq. 8
    return roll, pitch, yaw


def imu_observation(
    gyro_rad_s: tuple[float, float, float],
    accel_m_s2: tuple[float, float, float],
    euler_rad: tuple[float, float, float],
    attitude_var_rad2: tuple[float, float],
    config: FusionConfig,
) -> tuple[list[float], list[float]]:
    """The IMU's rows of eq. 11 after preprocessing at the estimated attitude: (z, variances), 6 each.

    z = (a_x, a_y, a_z) world acceleration without gravity, then (roll', pitch', yaw') Euler rates.
    ``attitude_var_rad2`` = (var roll, var pitch) of the estimate (tilt error leaks gravity into a_x, a_y).
    """
    roll, pitch, yaw = euler_rad
    p, q, r = gyro_rad_s
    fx, fy, fz = accel_m_s2
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    # a = R(roll, pitch, yaw) f - (0, 0, g), R = Rz Ry Rx as geometry.euler_to_matrix
    ax = cy * cp * fx + (cy * sp * sr - sy * cr) * fy + (cy * sp * cr + sy * sr) * fz
    ay = sy * cp * fx + (sy * sp * sr + cy * cr) * fy + (sy * sp * cr - cy * sr) * fz
    az = -sp * fx + cp * sr * fy + cp * cr * fz - config.gravity_m_s2
    va = config.accel_std_m_s2**2
    vtilt = config.gravity_m_s2**2 * max(attitude_var_rad2[0], attitude_var_rad2[1])
    vg = config.gyro_std_rad_s**2
    if config.gyro_model == "euler_rates":
        # Euler-angle kinematics (ZYX): rates = E^-1 omega_body
        c = cp if abs(cp) >= config.min_cos_pitch else math.copysign(config.min_cos_pitch, cp)
        tp = sp / c
        droll = p + sr * tp * q + cr * tp * r
        dpitch = cr * q - sr * r
        dyaw = (sr * q + cr * r) / c
        var_rates = [vg * (1.0 + tp * tp), vg, vg / (c * c)]
    else:
        droll, dpitch, dyaw = p, q, r
        var_rates = [vg, vg, vg]
    return [ax, ay, az, droll, dpitch, dyaw], [va + vtilt, va + vtilt, va, *var_rates]


class _Layout:
    """Flat indices of one observation type's (quantity, component) picks (the nonzeros of H, eq. 11)."""

    def __init__(self, axes: list[int], comps: list[int], groups: tuple[tuple[str, int, int], ...]) -> None:
        a, c = np.asarray(axes, dtype=np.intp), np.asarray(comps, dtype=np.intp)
        three = np.arange(3)
        self.axes, self.comps, self.groups = a, c, groups
        self.ix = a * 3 + c  # into x.reshape(-1): the observed component
        self.isel = a * 9 + c * 4  # into P.reshape(-1): P[a, c, c]
        self.ipc = a[:, None] * 9 + three[None, :] * 3 + c[:, None]  # P[a, :, c]
        self.irow = (a[:, None] * 3 + three[None, :]).reshape(-1)  # x[a, :]
        self.iblock = (a[:, None] * 9 + np.arange(9)[None, :]).reshape(-1)  # P[a, :, :]
        w = np.flatnonzero(((a == 3) | (a == 5)) & (c == 0))  # roll and yaw values wrap
        self.wrap = w if len(w) else None


_VISION = _Layout([0, 1, 2, 3, 4, 5], [0] * 6, (("vision", 0, 6),))
_VISION_NO_Z = _Layout([0, 1, 3, 4, 5], [0] * 5, (("vision", 0, 5),))  # z from the height block
_NO_Z = np.array([0, 1, 3, 4, 5])
_HEIGHT = _Layout([2], [0], (("height", 0, 1),))
_IMU = _Layout([0, 1, 2, 3, 4, 5], [2, 2, 2, 1, 1, 1], (("accel", 0, 3), ("gyro", 3, 6)))
_ACCEL = _Layout([0, 1, 2], [2, 2, 2], (("accel", 0, 3),))
_GYRO = _Layout([3, 4, 5], [1, 1, 1], (("gyro", 0, 3),))


class ObservationStatus(enum.Enum):
    """What the filter did with one observation."""

    ACCEPTED = "accepted"
    INITIALISED = "initialised"  # the first pose started the filter
    RESET = "reset"  # PoseEstimate.reset_counter changed: position and attitude re-initialised to it
    RECOVERED = "recovered"  # gate_recover_count rejections in a row: re-initialised to the source
    GATED = "gated"  # beyond the innovation gate: rejected
    STALE = "stale"  # older than the last update: rejected
    NOT_FINITE = "not_finite"  # NaN / inf in the time or the values: rejected
    UNINITIALISED = "uninitialised"  # IMU or height before the first pose: ignored
    IGNORED = "ignored"  # a height estimate the height block did not accept (carried by its own model)


@dataclass
class FusionStats:
    """Counts of what happened to the observations, per kind."""

    vision_accepted: int = 0
    height_accepted: int = 0
    imu_accepted: int = 0
    gated_vision: int = 0
    gated_height: int = 0
    gated_accel: int = 0
    gated_gyro: int = 0
    stale: int = 0
    not_finite: int = 0
    uninitialised: int = 0
    ignored: int = 0
    resets: int = 0  # odometry reset_counter changes
    recoveries: int = 0  # gate bursts ended by re-initialisation

    def as_dict(self) -> dict[str, int]:
        return asdict(self)

    @property
    def gated(self) -> int:
        return self.gated_vision + self.gated_height + self.gated_accel + self.gated_gyro

    def __str__(self) -> str:
        return ", ".join(f"{f.name}={getattr(self, f.name)}" for f in fields(self) if getattr(self, f.name))


def _frozen_view(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, slots=True)
class FusedState:
    """The fused state at time ``t`` (world ENU, body FLU; Euler angles roll, pitch, yaw as in geometry.py).

    ``covariance_diag`` (18,) are the variances in eq. 5 order (p, v, a, Euler angles, rates, accelerations).
    ``reset_counter`` increments whenever the fused pose jumped (odometry reset or gate recovery).
    """

    t: float
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    acceleration_m_s2: np.ndarray
    euler_rad: np.ndarray
    euler_rate_rad_s: np.ndarray
    euler_accel_rad_s2: np.ndarray
    covariance_diag: np.ndarray
    reset_counter: int = 0

    @property
    def T_world_body(self) -> np.ndarray:
        """(4, 4) pose of the body in the world."""
        r, p, y = self.euler_rad
        return make_T(euler_to_matrix(r, p, y), self.position_m)

    @property
    def yaw_rad(self) -> float:
        return float(self.euler_rad[2])

    def to_pose_estimate(self, quality: float = 1.0) -> PoseEstimate:
        """The autopilot's external-navigation pose: covariance (6, 6) diagonal over x, y, z, roll, pitch, yaw."""
        d = self.covariance_diag
        cov = np.diag(np.concatenate([d[0:3], d[9:12]]))
        return PoseEstimate(self.t, self.T_world_body, quality, self.reset_counter, cov)


class FusionKalman:
    """The 18-state fusion filter as six vectorised 3-state filters (see the module docstring).

    Feed it in timestamp order: ``update_imu`` (200 Hz), ``update_pose`` (visual SLAM, lost frames are
    simply not sent), ``update_height`` / ``update_height_estimate``; read ``predict(t)`` or ``state``.
    """

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = c = config if config is not None else FusionConfig()
        self._x = np.zeros((6, 3))
        self._P = np.zeros((6, 3, 3))
        self._xf = self._x.reshape(-1)  # flat views (the arrays are only ever changed in place)
        self._Pf = self._P.reshape(-1)
        self._t = -math.inf
        self._q = np.array([c.jerk_psd_m2_s5] * 3 + [c.angular_jerk_psd_rad2_s5] * 3)[:, None, None]
        self._gate = {k: float(chi2.ppf(c.gate_probability, k)) for k in (1, 3, 5, 6)}
        self._gate_on = {"vision": c.gate_vision, "height": c.gate_height, "accel": c.gate_imu, "gyro": c.gate_imu}
        self._burst: dict[str, int] = {}  # consecutive rejections per kind/reason
        self._vision_reset_counter: int | None = None
        self._reset_counter = 0
        self._dt_cache = (math.inf, np.eye(3), np.zeros((3, 3)))  # (dt, F block, q-scaled Q blocks)
        self._tmp = np.empty((6, 3, 3))
        self._r_vision = np.array([c.vision_position_std_m**2] * 3 + [math.radians(c.vision_angle_std_deg) ** 2] * 3)
        self.initialised = False
        self.stats = FusionStats()
        self.last_mahalanobis2: dict[str, float] = {}  # kind -> d^2 of its last observation (gated or not)
        self._last_height_t = -math.inf  # time of the last accepted height observation
        self._floor_z_m: float | None = None  # "takeoff_floor": the floor's z under the first height estimate

    # ------------------------------------------------------------------ state access
    @property
    def t(self) -> float:
        """Time of the last update (the filter's state is at this time)."""
        return self._t

    @property
    def x(self) -> np.ndarray:
        """(6, 3) read-only: rows x, y, z, roll, pitch, yaw; columns value, rate, acceleration."""
        v = self._x.view()
        v.flags.writeable = False
        return v

    @property
    def P(self) -> np.ndarray:
        """(6, 3, 3) read-only per-quantity covariances (the 18x18 is block-diagonal: ``to_dense``)."""
        v = self._P.view()
        v.flags.writeable = False
        return v

    @property
    def reset_counter(self) -> int:
        return self._reset_counter

    def to_dense(self) -> tuple[np.ndarray, np.ndarray]:
        """The 18-state vector and 18x18 covariance in eq. 5 order."""
        x18 = np.empty(18)
        x18[_DENSE_FLAT] = self._x.reshape(-1)
        P18 = np.zeros((18, 18))
        for a in range(6):
            idx = _DENSE_INDEX[a]
            P18[np.ix_(idx, idx)] = self._P[a]
        return x18, P18

    @property
    def state(self) -> FusedState:
        """The state at the last update time."""
        return self.predict(self._t)

    # ------------------------------------------------------------------ initialisation
    def initialise(
        self,
        t: float,
        position_m: np.ndarray,
        euler_rad: np.ndarray,
        velocity_m_s: np.ndarray | None = None,
        position_std_m: float | None = None,
        angle_std_rad: float | None = None,
    ) -> None:
        """Start the filter at ``t`` (the first PoseEstimate does this by itself); rates/accelerations 0."""
        c = self.config
        vals = np.concatenate([np.asarray(position_m, float).reshape(3), np.asarray(euler_rad, float).reshape(3)])
        vel = np.zeros(3) if velocity_m_s is None else np.asarray(velocity_m_s, float).reshape(3)
        if not (math.isfinite(t) and np.all(np.isfinite(vals)) and np.all(np.isfinite(vel))):
            raise InputError("fusion: initial state must be finite")
        ps = c.vision_position_std_m if position_std_m is None else position_std_m
        angs = math.radians(c.vision_angle_std_deg) if angle_std_rad is None else angle_std_rad
        self._x[:] = 0.0
        self._x[:, 0] = vals
        self._x[3, 0] = wrap_angle(self._x[3, 0], include_pi=True)
        self._x[5, 0] = wrap_angle(self._x[5, 0], include_pi=True)
        self._x[_LIN, 1] = vel
        self._P[:] = 0.0
        self._P[_LIN, 0, 0] = ps**2
        self._P[_LIN, 1, 1] = c.initial_velocity_std_m_s**2
        self._P[_LIN, 2, 2] = c.initial_accel_std_m_s2**2
        self._P[_ANG, 0, 0] = angs**2
        self._P[_ANG, 1, 1] = c.initial_rate_std_rad_s**2
        self._P[_ANG, 2, 2] = c.initial_angular_accel_std_rad_s2**2
        self._t = float(t)
        self.initialised = True

    # ------------------------------------------------------------------ model
    def _blocks(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if abs(dt - self._dt_cache[0]) > 1e-12:  # IMU intervals differ by float rounding only
            F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])  # eq. 9
            self._dt_cache = (dt, F, self._q * white_jerk_q(dt))
        return self._dt_cache[1], self._dt_cache[2]

    def _propagate(self, t: float) -> None:
        """x, P from the last update time to ``t`` (eqs. 9-10, all six quantities at once)."""
        dt = t - self._t
        if dt <= 0.0:
            return
        F, Q = self._blocks(dt)
        x = self._x
        x[:] = x @ F.T  # eq. 9: x_k+1 = F x_k per quantity
        np.matmul(F, self._P, out=self._tmp)
        np.matmul(self._tmp, F.T, out=self._P)
        self._P += Q  # eq. 10: P = F P F' + Q
        x[3, 0] = wrap_angle(x[3, 0], include_pi=True)
        x[5, 0] = wrap_angle(x[5, 0], include_pi=True)
        self._t = t

    def _extrapolate(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        dt = t - self._t
        if dt <= 0.0:
            return self._x.copy(), np.diagonal(self._P, axis1=1, axis2=2).copy()
        F, Q = self._blocks(dt)
        x = self._x @ F.T
        x[3, 0] = wrap_angle(x[3, 0], include_pi=True)
        x[5, 0] = wrap_angle(x[5, 0], include_pi=True)
        P = F @ self._P @ F.T + Q
        return x, np.diagonal(P, axis1=1, axis2=2).copy()

    def predict(self, t: float) -> FusedState:
        """The state at ``t`` >= the last update, extrapolated by eq. 9 (the filter is not changed)."""
        if not self.initialised:
            raise InputError("fusion: predict before the filter has a pose")
        if not math.isfinite(t) or t < self._t:
            raise InputError(f"fusion: cannot predict at t={t} (last update at {self._t})")
        x, d = self._extrapolate(t)
        cov = np.empty(18)
        cov[_DENSE_FLAT] = d.reshape(-1)
        return FusedState(
            float(t),
            _frozen_view(x[_LIN, 0]),
            _frozen_view(x[_LIN, 1]),
            _frozen_view(x[_LIN, 2]),
            _frozen_view(x[_ANG, 0]),
            _frozen_view(x[_ANG, 1]),
            _frozen_view(x[_ANG, 2]),
            _frozen_view(cov),
            self._reset_counter,
        )

    def pose_estimate(self, t: float, quality: float = 1.0) -> PoseEstimate:
        """``predict(t)`` as the autopilot's PoseEstimate (reset_counter = the fused pose's jumps)."""
        return self.predict(t).to_pose_estimate(quality)

    # ------------------------------------------------------------------ bookkeeping
    def _reject(self, kind: str, reason: ObservationStatus, t: float, detail: str = "") -> ObservationStatus:
        key = f"{kind}.{reason.value}"
        n = self._burst.get(key, 0) + 1
        self._burst[key] = n
        if n == 1:  # IMU and height before the first pose are expected on every start: counted, not warned
            level = logging.DEBUG if reason is ObservationStatus.UNINITIALISED else logging.WARNING
            log.log(level, "fusion: %s observation at t=%.3f %s%s (further ones in this burst not logged)",
                    kind, t, reason.value, detail)  # fmt: skip
        if reason is ObservationStatus.STALE:
            self.stats.stale += 1
        elif reason is ObservationStatus.NOT_FINITE:
            self.stats.not_finite += 1
        elif reason is ObservationStatus.UNINITIALISED:
            self.stats.uninitialised += 1
        return reason

    def _end_burst(self, kind: str) -> None:
        if not self._burst:
            return
        for reason in ("gated", "stale", "not_finite", "uninitialised"):
            n = self._burst.pop(f"{kind}.{reason}", 0)
            if n > 1:
                log.info("fusion: %s: burst of %d %s observations ended", kind, n, reason)

    def _check_time(self, kind: str, t: float) -> ObservationStatus | None:
        if not math.isfinite(t):
            return self._reject(kind, ObservationStatus.NOT_FINITE, t)
        if t < self._t:
            return self._reject(kind, ObservationStatus.STALE, t, f" (last update at {self._t:.3f})")
        return None

    def _reinit(self, layout: _Layout, z: np.ndarray, r: np.ndarray, lo: int = 0, hi: int | None = None) -> None:
        """Observed components := the measurement, variance := its variance, cross-covariances := 0."""
        axes, comps = layout.axes[lo:hi], layout.comps[lo:hi]
        self._P[axes, comps, :] = 0.0
        self._P[axes, :, comps] = 0.0
        self._P[axes, comps, comps] = r[lo:hi]
        self._x[axes, comps] = z[lo:hi]
        self._x[3, 0] = wrap_angle(self._x[3, 0], include_pi=True)
        self._x[5, 0] = wrap_angle(self._x[5, 0], include_pi=True)

    def _observe(self, layout: _Layout, z: np.ndarray, r: np.ndarray) -> tuple[bool, ...]:
        """Vectorised scalar updates of the selected (quantity, component)s (eq. 11), gated per group.

        Exactly the dense update with H = selection_matrix and diagonal R: S = H P H' + R is diagonal and
        K = P H' S^-1 is, per quantity, column c of its P over S. Returns which groups were applied.
        """
        xf, Pf = self._xf, self._Pf
        innov = z - xf[layout.ix]
        if layout.wrap is not None:
            # yaw wrap-around: innovation in (-pi, pi]
            innov[layout.wrap] = wrap_angle(innov[layout.wrap], include_pi=True)
        Pc = Pf[layout.ipc]  # (k, 3): column c of each quantity's P
        S = Pf[layout.isel] + r  # H P H' + R, diagonal
        nis = (innov * innov / S).tolist()
        applied = []
        keep = None
        for kind, lo, hi in layout.groups:
            d2 = sum(nis[lo:hi])
            self.last_mahalanobis2[kind] = d2
            ok = not self._gate_on[kind] or d2 <= self._gate[hi - lo]
            applied.append(ok)
            if not ok:
                if keep is None:
                    keep = np.ones(len(nis))
                keep[lo:hi] = 0.0
        if keep is not None:
            if not keep.any():
                return tuple(applied)
            innov = innov * keep
            Pc = Pc * keep[:, None]  # a rejected quantity's gain and covariance change are zero
        Sinv = 1.0 / S
        xf[layout.irow] += (Pc * (innov * Sinv)[:, None]).reshape(-1)  # x += K (z - H x), K = P H' / S
        Pf[layout.iblock] -= (Pc[:, :, None] * Pc[:, None, :] * Sinv[:, None, None]).reshape(-1)  # P -= K S K'
        x = self._x
        x[3, 0] = wrap_angle(x[3, 0], include_pi=True)
        x[5, 0] = wrap_angle(x[5, 0], include_pi=True)
        return tuple(applied)

    def _gated(self, kind: str, t: float) -> bool:
        """Count a gate rejection; True when the burst is long enough to believe the source."""
        n = self._burst.get(f"{kind}.gated", 0)
        if n + 1 >= self.config.gate_recover_count:  # this one is believed, not counted as gated
            self._burst.pop(f"{kind}.gated", None)
            log.warning("fusion: %d %s observations in a row beyond the gate: re-initialising to the source at t=%.3f",
                        n + 1, kind, t)  # fmt: skip
            return True
        setattr(self.stats, f"gated_{kind}", getattr(self.stats, f"gated_{kind}") + 1)
        self._reject(kind, ObservationStatus.GATED, t, f" beyond the gate (d^2={self.last_mahalanobis2[kind]:.1f})")
        return False

    # ------------------------------------------------------------------ observations
    def update_pose(self, pose: PoseEstimate) -> ObservationStatus:
        """A visual-SLAM pose: position + roll, pitch, yaw (eqs. 6-8). Lost frames: send nothing."""
        t = float(pose.t)
        T = pose.T_world_body
        roll, pitch, yaw = pose_to_euler(T)
        px, py, pz = float(T[0, 3]), float(T[1, 3]), float(T[2, 3])
        if not math.isfinite(px + py + pz + roll + pitch + yaw) or not math.isfinite(t):
            return self._reject("vision", ObservationStatus.NOT_FINITE, t)
        z = np.array([px, py, pz, roll, pitch, yaw])
        r = self._r_vision
        if pose.covariance is not None and pose.covariance.shape == (6, 6):
            d = np.diagonal(pose.covariance)
            if np.all(np.isfinite(d)) and np.all(d > 0.0):
                r = d.copy()
        if not self.initialised:
            self.initialise(t, z[:3], z[3:], position_std_m=math.sqrt(r[0]), angle_std_rad=math.sqrt(r[5]))
            self._vision_reset_counter = pose.reset_counter
            return ObservationStatus.INITIALISED
        bad = self._check_time("vision", t)
        if bad is not None:
            return bad
        self._propagate(t)
        if self._vision_reset_counter is not None and pose.reset_counter != self._vision_reset_counter:
            self._vision_reset_counter = pose.reset_counter
            self._reinit_pose(z, r, T)
            self.stats.resets += 1
            self._end_burst("vision")
            log.info("fusion: odometry reset_counter -> %d at t=%.3f: pose re-initialised", pose.reset_counter, t)
            return ObservationStatus.RESET
        self._vision_reset_counter = pose.reset_counter
        layout, zv, rv = _VISION, z, r
        if not self.config.vision_z_with_height and t - self._last_height_t <= self.config.height_holdover_s:
            layout, zv, rv = _VISION_NO_Z, z[_NO_Z], r[_NO_Z]  # the height block is the z authority
        (ok,) = self._observe(layout, zv, rv)
        if ok:
            self.stats.vision_accepted += 1
            self._end_burst("vision")
            return ObservationStatus.ACCEPTED
        if self._gated("vision", t):
            self._reinit_pose(zv, rv, T, layout)
            self._forget_motion()  # the model was wrong: let the vision poses re-estimate v and a
            self.stats.recoveries += 1
            return ObservationStatus.RECOVERED
        return ObservationStatus.GATED

    def _reinit_pose(self, z: np.ndarray, r: np.ndarray, T_meas: np.ndarray, layout: _Layout = _VISION) -> None:
        """Position and attitude := the new pose; velocity and acceleration rotated into the new frame.

        The new odometry frame differs from the old by R_new_old = R_meas R_est'; velocity and acceleration
        (world quantities) are rotated by it, their variances by its squared entries (diagonal kept);
        Euler rates and angular accelerations are kept. The fused pose jumps: ``reset_counter`` += 1.
        """
        R_est = euler_to_matrix(self._x[3, 0], self._x[4, 0], self._x[5, 0])
        R_no = T_meas[:3, :3] @ R_est.T
        R2 = R_no * R_no
        self._x[_LIN, 1] = R_no @ self._x[_LIN, 1]
        self._x[_LIN, 2] = R_no @ self._x[_LIN, 2]
        blocks = self._P[_LIN][:, 1:, 1:]  # (3, 2, 2): velocity / acceleration block per axis
        self._P[_LIN, 1:, 1:] = np.einsum("ij,jkl->ikl", R2, blocks)
        self._reinit(layout, z, r)
        self._reset_counter += 1

    def _forget_motion(self) -> None:
        """Velocity and acceleration variances back to their initial values, their cross-covariances zero."""
        c = self.config
        for comp, std in ((1, c.initial_velocity_std_m_s), (2, c.initial_accel_std_m_s2)):
            self._P[_LIN, comp, :] = 0.0
            self._P[_LIN, :, comp] = 0.0
            self._P[_LIN, comp, comp] = std**2

    def update_height(self, t: float, z_m: float, var_m2: float | None = None) -> ObservationStatus:
        """A world-frame z observation (eq. 11: H picks p_z only)."""
        t = float(t)
        var = self.config.height_std_m**2 if var_m2 is None else float(var_m2)
        if not (math.isfinite(t) and math.isfinite(z_m) and math.isfinite(var)) or var <= 0.0:
            return self._reject("height", ObservationStatus.NOT_FINITE, t)
        if not self.initialised:
            return self._reject("height", ObservationStatus.UNINITIALISED, t)
        bad = self._check_time("height", t)
        if bad is not None:
            return bad
        self._propagate(t)
        z, r = np.array([float(z_m)]), np.array([var])
        (ok,) = self._observe(_HEIGHT, z, r)
        if ok:
            self._last_height_t = t
            self.stats.height_accepted += 1
            self._end_burst("height")
            return ObservationStatus.ACCEPTED
        if self._gated("height", t):
            self._last_height_t = t
            self._reinit(_HEIGHT, z, r)
            self._reset_counter += 1
            self.stats.recoveries += 1
            return ObservationStatus.RECOVERED
        return ObservationStatus.GATED

    def update_height_estimate(self, estimate) -> ObservationStatus:  # estimate: height.HeightEstimate
        """The height block's output: world z = floor z + height above the floor.

        The floor is ``plane_normal . p = plane_rho_m``; with ``height_reference="takeoff_floor"`` its z is
        taken once, under the first estimate (a level floor), otherwise at the current (x, y). Estimates the
        height block did not accept (carried by its own model) are ignored, not fed back.
        """
        if not estimate.accepted:
            self.stats.ignored += 1
            return ObservationStatus.IGNORED
        n = estimate.plane_normal
        nz = float(n[2])
        if not nz > 1e-6:
            return self._reject("height", ObservationStatus.NOT_FINITE, float(estimate.t), " (vertical floor plane)")
        if self._floor_z_m is not None and self.config.height_reference == "takeoff_floor":
            z_floor = self._floor_z_m
        else:
            x, y = (float(self._x[0, 0]), float(self._x[1, 0])) if self.initialised else (0.0, 0.0)
            z_floor = (float(estimate.plane_rho_m) - float(n[0]) * x - float(n[1]) * y) / nz
            if self.initialised and math.isfinite(z_floor):
                self._floor_z_m = z_floor
        return self.update_height(estimate.t, z_floor + float(estimate.height_m), estimate.variance_m2)

    def update_imu(self, sample: ImuSample) -> ObservationStatus:
        """Accelerometer -> world acceleration, gyro -> Euler rates at the current attitude (eq. 11)."""
        t = float(sample.t)
        g = sample.gyro_rad_s.tolist()
        a = sample.accel_m_s2.tolist()
        if not math.isfinite(t + g[0] + g[1] + g[2] + a[0] + a[1] + a[2]):
            return self._reject("imu", ObservationStatus.NOT_FINITE, t)
        if not self.initialised:
            return self._reject("imu", ObservationStatus.UNINITIALISED, t)
        bad = self._check_time("imu", t)
        if bad is not None:
            return bad
        self._propagate(t)
        c = self.config
        x, P = self._x, self._P
        zl, rl = imu_observation(
            g, a, (x[3, 0], x[4, 0], x[5, 0]), (P[3, 0, 0], P[4, 0, 0]), c
        )  # fmt: skip
        z, r = np.array(zl), np.array(rl)
        if c.use_accel and c.use_gyro:
            layout = _IMU
        elif c.use_accel:
            layout, z, r = _ACCEL, z[:3], r[:3]
        elif c.use_gyro:
            layout, z, r = _GYRO, z[3:], r[3:]
        else:
            return ObservationStatus.IGNORED
        applied = self._observe(layout, z, r)
        status = ObservationStatus.ACCEPTED
        for (kind, lo, hi), ok in zip(layout.groups, applied, strict=True):
            if ok:
                self._end_burst(kind)
                continue
            if self._gated(kind, t):
                self._reinit(layout, z, r, lo, hi)
                self.stats.recoveries += 1
                status = ObservationStatus.RECOVERED
            elif status is ObservationStatus.ACCEPTED:
                status = ObservationStatus.GATED
        if all(applied):
            self.stats.imu_accepted += 1
        return status
