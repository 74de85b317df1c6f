"""Height above the floor (§4.2): rangefinder points -> ground plane -> gate -> Kalman filter.

Feed it the three streams in time order: ``update_odometry(PoseEstimate)``, ``update_imu(ImuSample)``,
``update_range(RangeSample)``. Each rangefinder sample returns a ``HeightEstimate`` (or ``None`` if
the sample was bad). Time comes only from the messages' ``t``.

Frames: world (odometry) ENU z up, body FLU; the rangefinder looks along body -z from
``rangefinder_position_m`` (``rig.rangefinder``). "Height" is the vertical distance of the body origin above
the floor plane.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import asdict, dataclass

import numpy as np

from skyscout.height.config import HeightConfig
from skyscout.height.ground import GroundPlane
from skyscout.height.kalman import HeightKalman
from skyscout.height.plane import Plane
from skyscout.messages import ImuSample, PoseEstimate, RangeSample, RangeStatus

log = logging.getLogger(__name__)

_BEAM_BODY = np.array([0.0, 0.0, -1.0])  # the rangefinder looks down the body z axis
_MAX_EXTRAPOLATION_S = 0.1  # pose extrapolation beyond the newest odometry sample
_IMU_QUEUE_S = 0.5  # IMU samples wait this long for a rangefinder sample before being integrated
_MAX_IMU_HALF_PERIOD_S = 0.025  # a gap in the IMU stream is not a 20 Hz IMU
_BIAS_LEARN_MAX_SPEED_VAR = 0.05**2  # (m/s)^2: z-dot must be this certain before bias learning


@dataclass(frozen=True, slots=True)
class HeightEstimate:
    """Height of the body above the floor plane ``plane_normal . p = plane_rho_m`` at time ``t``."""

    t: float
    height_m: float
    variance_m2: float
    plane_normal: np.ndarray
    plane_rho_m: float
    accepted: bool  # False: the sample was rejected (object) and the process model carried the estimate

    def __post_init__(self) -> None:
        n = np.array(self.plane_normal, dtype=np.float64, copy=True)
        n.flags.writeable = False
        object.__setattr__(self, "plane_normal", n)


@dataclass
class HeightStats:
    """Counts of what happened to the rangefinder samples (and IMU samples that could not be used)."""

    accepted: int = 0
    rejected_above_plane: int = 0
    rejected_innovation: int = 0  # on the floor plane but > gate sigmas from the prediction (object edge)
    no_plane_height: int = 0  # the plane is vertical: no height at the drone's x, y ("plane" observation)
    carried_by_odometry: int = 0  # rejected samples whose odometry height reached the filter instead
    nan: int = 0
    negative: int = 0
    zero: int = 0
    below_min_range: int = 0
    no_target: int = 0
    beyond_max_range: int = 0
    time_backwards: int = 0  # earlier than (or equal to) the previous sample
    bad_time: int = 0  # NaN / infinite timestamp
    no_pose: int = 0  # before the first odometry pose
    imu_dropped: int = 0  # before the first pose (no attitude) or older than the filter

    BAD_REASONS = (
        "nan", "negative", "zero", "below_min_range", "no_target", "beyond_max_range",
        "time_backwards", "bad_time", "no_pose",
    )  # fmt: skip

    @property
    def bad(self) -> int:
        return sum(getattr(self, r) for r in self.BAD_REASONS)

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class _Pose:
    t: float
    p: np.ndarray
    R: np.ndarray


class HeightEstimator:
    """The height block: ``update_odometry``, ``update_imu``, ``update_range`` -> ``HeightEstimate``."""

    def __init__(self, config: HeightConfig | None = None,
                 rangefinder_position_m: tuple[float, float, float] = (0.0, 0.0, -0.05)) -> None:
        self.config = config or HeightConfig()
        self._cfg = c = self.config.effective()
        self.ground = GroundPlane(c)
        self.kalman = HeightKalman(c.kalman)
        self.stats = HeightStats()
        self.estimate: HeightEstimate | None = None
        self._offset = np.asarray(rangefinder_position_m, dtype=np.float64)  # rig.rangefinder, body FLU
        self._poses: deque[_Pose] = deque(maxlen=2)
        self._reset_counter: int | None = None
        self._imu: deque[tuple[float, np.ndarray]] = deque()  # (time it takes over, world acceleration)
        self._imu_t = -math.inf  # newest IMU sample
        self._accel_pending = math.nan  # IMU input that arrived before the filter started
        self._t = -math.inf  # filter time
        self._t_range = -math.inf  # last rangefinder sample handled
        self._odo_bias = 0.0  # filter height - odometry height, tracked on accepted samples
        self._odo_bias_t = math.nan
        self._odo_bias_xy = np.zeros(2)
        self._gated_run = 0  # consecutive samples refused by the innovation gate
        # height error from the plane's slope error: common to consecutive samples, so the filter must
        # not average it away; it is added to the published variance ("consider" covariance)
        self._plane_var = 0.0
        self._g = np.array([0.0, 0.0, c.kalman.gravity_m_s2])
        self.accel_bias_m_s2 = 0.0  # vertical accelerometer bias estimate (accel_bias_tau_s)
        self._t_update = math.nan  # last filter observation, for the bias rate

    # ------------------------------------------------------------------ inputs
    def update_odometry(self, pose: PoseEstimate) -> None:
        """A pose of the body in the world: position for the points, attitude for the beam and the IMU."""
        if not math.isfinite(pose.t) or not np.all(np.isfinite(pose.T_world_body)):
            return
        if self._poses and pose.t <= self._poses[-1].t:
            return
        if self._reset_counter is not None and pose.reset_counter != self._reset_counter:
            # the odometry frame jumped: points in the old frame no longer describe the floor
            log.warning(
                "odometry reset (counter %d -> %d): ground plane restarted", self._reset_counter, pose.reset_counter
            )
            self.ground = GroundPlane(self._cfg)
            self._poses.clear()
            self._odo_bias_t = math.nan
        self._reset_counter = pose.reset_counter
        self._poses.append(_Pose(pose.t, pose.T_world_body[:3, 3].copy(), pose.T_world_body[:3, :3].copy()))

    def update_imu(self, imu: ImuSample) -> None:
        """Vertical acceleration = world-frame specific force minus g (attitude from the odometry)."""
        if not self._poses or not math.isfinite(imu.t) or imu.t < self._t:
            self.stats.imu_dropped += 1
            return
        a_world = self._poses[-1].R @ imu.accel_m_s2 - self._g
        # a sample stands for the interval centred on it: switch to it half a period early (a plain
        # zero-order hold from t_i lags the acceleration by half a sample)
        half = min(0.5 * (imu.t - self._imu_t), _MAX_IMU_HALF_PERIOD_S) if self._imu_t < imu.t else 0.0
        self._imu_t = imu.t
        self._imu.append((max(imu.t - half, self._t), a_world))
        if imu.t - self._imu[0][0] > _IMU_QUEUE_S:  # no rangefinder for a while: integrate anyway
            self._advance(self._imu[0][0])

    def update_velocity(self, t: float, vz_m_s: float, std_m_s: float) -> None:
        """A vertical-velocity observation, when a source has one (§4.2.1: "and velocity when available")."""
        if math.isfinite(t) and t >= self._t and math.isfinite(vz_m_s):
            self._advance(t)
            self.kalman.update_velocity(vz_m_s, std_m_s * std_m_s)

    def update_range(self, sample: RangeSample) -> HeightEstimate | None:
        """One rangefinder sample through §4.2: returns the new estimate, or None for a bad sample."""
        reason = self._screen(sample)  # NaN, <= 0, no target, out of range, time backwards: count, skip
        if reason is not None:
            setattr(self.stats, reason, getattr(self.stats, reason) + 1)
            return None
        pose = self._pose_at(sample.t)  # odometry at the sample time
        if pose is None:
            self.stats.no_pose += 1
            return None
        self._t_range = sample.t
        self._advance(sample.t)  # eq. 1 from the last sample to this one, driven by the IMU
        p = self._ground_point(sample.range_m, pose)  # §4.2.2: the sample as a 3-D point
        self.ground.add_point(p)  # it votes
        plane = self.ground.plane(sample.t)  # peak search (take-off prior, refinement in default mode)
        if plane is not None and plane.height_above_m(p) > self._cfg.reject_above_plane_m:
            self.stats.rejected_above_plane += 1  # §4.2.2: an object under the drone, not the floor
            self._carry(pose, plane)  # §5.2.1 fix: odometry height above the plane instead
            return self._publish(sample.t, plane, accepted=False)
        h, var = self._height_from_range(sample.range_m, pose, plane)  # vertical height above the plane
        if not math.isfinite(h) and plane is not None:  # a vertical plane has no z at x, y (paper mode)
            self.stats.no_plane_height += 1
            self._carry(pose, plane)
            return self._publish(sample.t, plane, accepted=False)
        if self._gated(h, var, pose, plane):  # far from the prediction: a box's side, a glitch
            self.stats.rejected_innovation += 1
            return self._publish(sample.t, plane, accepted=False)
        started = not self.kalman.initialised
        self._observe(sample.t, h, var)  # §4.2.1: the observation (the first one starts the filter)
        if started and math.isfinite(self._accel_pending):
            self.kalman.set_acceleration(self._accel_pending)
        self.stats.accepted += 1
        self._track_odometry_bias(sample.t, pose, plane)
        return self._publish(sample.t, plane, accepted=True)

    @property
    def plane(self) -> Plane | None:
        """The current floor plane (None before the first sample)."""
        return self.ground.current

    # ------------------------------------------------------------------ steps
    def _screen(self, s: RangeSample) -> str | None:
        c = self._cfg
        r = s.range_m
        if not math.isfinite(s.t):
            return "bad_time"
        if s.t <= self._t_range:
            return "time_backwards"
        if s.status == RangeStatus.NO_TARGET or r == math.inf:
            return "no_target"
        if math.isnan(r):
            return "nan"
        if r < 0.0:
            return "negative"
        if r == 0.0:
            return "zero"
        if r < max(c.min_range_m, s.min_range_m):
            return "below_min_range"
        if r > min(c.max_range_m, s.max_range_m):
            return "beyond_max_range"
        return None

    def _pose_at(self, t: float) -> _Pose | None:
        if not self._poses:
            return None
        last = self._poses[-1]
        if not self._cfg.interpolate_pose or len(self._poses) < 2:
            return last
        first = self._poses[0]
        # linear in position between the two newest poses (extrapolated at most 0.1 s); newest attitude
        t_c = min(max(t, first.t - _MAX_EXTRAPOLATION_S), last.t + _MAX_EXTRAPOLATION_S)
        a = (t_c - first.t) / (last.t - first.t)
        return _Pose(t, first.p + a * (last.p - first.p), last.R)

    def _ground_point(self, range_m: float, pose: _Pose) -> np.ndarray:
        if self._cfg.tilt_correction:  # along the actual beam: p + R (offset + (0, 0, -range))
            return pose.p + pose.R @ (self._offset + range_m * _BEAM_BODY)
        # §4.2.2 as written: (x, y, z - range) at the sensor's height
        return pose.p + np.array([0.0, 0.0, self._offset[2] - range_m])

    def _height_from_range(self, range_m: float, pose: _Pose, plane: Plane | None) -> tuple[float, float]:
        c = self._cfg
        sigma = c.kalman.range_std_m
        self._plane_var = 0.0
        if c.observation == "plane":
            # §4.2.2 as written: the drone's height above the plane at its x, y (eq. 3 solved for z)
            if plane is None:
                return range_m - self._offset[2], sigma * sigma
            quantisation = 0.0 if c.refine else c.hough.rho_step_m**2 / 12.0
            return plane.height_above_m(pose.p), sigma * sigma + c.kalman.odometry_std_m**2 + quantisation
        if not c.tilt_correction or plane is None:
            return range_m - self._offset[2], sigma * sigma  # vertical beam, level floor
        n = plane.normal
        beam = pose.R @ _BEAM_BODY
        lever = pose.R @ self._offset
        k = float(-(n @ beam)) / n[2]  # range -> vertical height: perpendicular distance / n_z
        h = range_m * k - float(n @ lever) / n[2]  # sensor -> body origin
        # the plane's slope uncertainty moves h by slope x the footprint's horizontal offset from the body
        J = range_m * beam[:2] + lever[:2]
        self._plane_var = float(J @ self.ground.slope_cov @ J)
        return h, (sigma * k) ** 2

    def _vertical_accel(self, a_world: np.ndarray) -> float:
        plane = self.plane
        a = a_world[2]
        if self._cfg.tilt_correction and plane is not None:
            a = float(plane.normal @ a_world) / plane.normal[2]  # height above a tilted floor
        return float(a) - self.accel_bias_m_s2

    def _observe(self, t: float, h: float, var: float) -> None:
        """Height update, and the accelerometer-bias estimate from the velocity correction it made."""
        kf = self.kalman
        v_before = float(kf.x[1])
        # learn only once z-dot has converged: the start-up corrections are not the bias
        converged = kf.initialised and kf.P[1, 1] < _BIAS_LEARN_MAX_SPEED_VAR
        kf.update(h, var)
        tau = self._cfg.accel_bias_tau_s if self._cfg.kalman.process == "imu" else 0.0
        if tau > 0.0 and converged and math.isfinite(self._t_update) and t > self._t_update:
            # corrections of z-dot average -(b - b_hat) dt; integrate them slowly into b_hat
            dv = float(kf.x[1]) - v_before
            self.accel_bias_m_s2 -= dv / tau
        self._t_update = t

    def _advance(self, t: float) -> None:
        """Predict to ``t`` through the queued IMU samples (each one drives eq. 1 until the next)."""
        kf = self.kalman
        while self._imu and self._imu[0][0] <= t:
            t_i, a_world = self._imu.popleft()
            t_i = max(t_i, self._t)
            if kf.initialised:
                kf.predict(t_i - self._t)
                kf.set_acceleration(self._vertical_accel(a_world))
            else:
                self._accel_pending = self._vertical_accel(a_world)
            self._t = t_i
        if kf.initialised and t > self._t:
            kf.predict(t - self._t)
        self._t = max(self._t, t)

    def _gated(self, h: float, var: float, pose: _Pose, plane: Plane | None) -> bool:
        """Innovation gate; after a run of refusals that the odometry does not explain, restart on the range."""
        g = self._cfg.innovation_gate_sigma
        kf = self.kalman
        if g <= 0.0 or not kf.initialised:
            return False
        if (h - kf.x[0]) ** 2 <= g * g * (kf.P[0, 0] + var + self._plane_var):
            self._gated_run = 0
            return False
        self._gated_run += 1
        odometry_agrees = plane is not None and self._carry(pose, plane)
        if not odometry_agrees and self._gated_run >= self._cfg.gate_reset_samples:
            log.info("height filter restarted after %d gated samples (h %.3f m)", self._gated_run, h)
            kf.initialise(h, var, float(kf.x[1]))
            self._gated_run = 0
            return False
        return True

    def _carry(self, pose: _Pose, plane: Plane) -> bool:
        """While over an object: z_odometry - z_plane(x, y) is still the height above the floor.

        Returns whether that odometry height agrees with the filter's prediction (within the gate).
        """
        if not self._cfg.odometry_carry or not self.kalman.initialised:
            return False
        learned = math.isfinite(self._odo_bias_t)
        bias = self._odo_bias if learned else 0.0
        h = plane.height_above_m(pose.p) + bias
        if not math.isfinite(h):
            return False
        var = self._cfg.kalman.odometry_std_m ** 2
        # the bias absorbed the plane's error where it was learned; a slope error grows with the distance
        d = pose.p[:2] - (self._odo_bias_xy if learned else pose.p[:2])
        self._plane_var = float(d @ self.ground.slope_cov @ d)
        kf = self.kalman
        g = self._cfg.innovation_gate_sigma
        agrees = g <= 0.0 or (h - kf.x[0]) ** 2 <= g * g * (kf.P[0, 0] + var)
        self._observe(self._t, h, var)
        self.stats.carried_by_odometry += 1
        return bool(agrees)

    def _track_odometry_bias(self, t: float, pose: _Pose, plane: Plane | None) -> None:
        """Low-pass the offset between the filter and the odometry's height (odometry drift, plane offset)."""
        if not self._cfg.odometry_carry or plane is None:
            return
        d = float(self.kalman.x[0]) - plane.height_above_m(pose.p)
        if not math.isfinite(d):
            return
        if not math.isfinite(self._odo_bias_t):
            self._odo_bias, self._odo_bias_xy = d, pose.p[:2].copy()
        else:
            alpha = min(1.0, (t - self._odo_bias_t) / self._cfg.kalman.odometry_bias_tau_s)
            self._odo_bias += alpha * (d - self._odo_bias)
            self._odo_bias_xy += alpha * (pose.p[:2] - self._odo_bias_xy)  # where it was learned
        self._odo_bias_t = t

    def _publish(self, t: float, plane: Plane | None, accepted: bool) -> HeightEstimate | None:
        if not self.kalman.initialised:
            return None
        plane = plane or Plane.level(0.0)
        var = float(self.kalman.P[0, 0]) + self._plane_var
        self.estimate = HeightEstimate(t, float(self.kalman.x[0]), var, plane.normal, plane.rho_m, accepted)
        return self.estimate
