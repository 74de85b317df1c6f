"""Synthetic flights with exact truth for the height block: a floor plane, boxes, a smooth trajectory.

The vehicle tilts with its acceleration like a quadrotor (thrust along body z), so the IMU's specific
force is R^T (a + g z) and the rangefinder's beam follows the tilt. Noise is white and seeded. Used by
tests/test_height.py and benchmarks/height_hough.py; the simulator-based evaluation is the lead's.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from skyscout.geometry import make_T
from skyscout.height.estimator import HeightEstimate, HeightEstimator
from skyscout.height.plane import Plane
from skyscout.messages import ImuSample, PoseEstimate, RangeSample, RangeStatus


@dataclass(frozen=True, slots=True)
class Box:
    """An axis-aligned box (an object under the flight path), world metres."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def ray(self, origin: np.ndarray, direction: np.ndarray) -> float:
        """Slab method: distance to the entry point, +inf if missed."""
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (np.asarray(self.lo) - origin) / direction
            t2 = (np.asarray(self.hi) - origin) / direction
        t1 = np.where(np.isnan(t1), -np.inf, t1)
        t2 = np.where(np.isnan(t2), np.inf, t2)
        t_in = float(np.max(np.minimum(t1, t2)))
        t_out = float(np.min(np.maximum(t1, t2)))
        return t_in if t_out >= max(t_in, 0.0) and t_in > 0.0 else math.inf


@dataclass(frozen=True, slots=True)
class Scene:
    floor: Plane = field(default_factory=lambda: Plane.level(0.0))
    boxes: tuple[Box, ...] = ()

    def ray(self, origin: np.ndarray, direction: np.ndarray) -> float:
        n = self.floor.normal
        den = float(n @ direction)
        d = (self.floor.rho_m - float(n @ origin)) / den if den < 0 else math.inf
        d = d if d > 0 else math.inf
        for b in self.boxes:
            d = min(d, b.ray(origin, direction))
        return d


class Trajectory:
    """Rest-to-rest minimum-jerk segments between timed waypoints, plus optional vertical sinusoids."""

    def __init__(
        self,
        waypoints: Sequence[tuple[float, tuple[float, float, float]]],
        wobble: Sequence[tuple[float, float]] = (),  # (amplitude m, frequency Hz) added to z
        yaw_rad: float = 0.0,
    ) -> None:
        self.t = np.array([w[0] for w in waypoints], dtype=np.float64)
        self.p = np.array([w[1] for w in waypoints], dtype=np.float64)
        self.wobble = tuple(wobble)
        self.yaw_rad = yaw_rad

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def state(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration at ``t`` (scalar -> (3,), (N,) -> (N, 3))."""
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        i = np.clip(np.searchsorted(self.t, tt, side="right") - 1, 0, len(self.t) - 2)
        T = (self.t[i + 1] - self.t[i])[:, None]
        tau = np.clip((tt[:, None] - self.t[i][:, None]) / T, 0.0, 1.0)
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5  # minimum jerk, rest to rest
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T
        dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / T**2
        d = self.p[i + 1] - self.p[i]
        p, v, a = self.p[i] + d * s, d * ds, d * dds
        for amp, f in self.wobble:
            w = 2 * math.pi * f
            p[:, 2] += amp * np.sin(w * tt)
            v[:, 2] += amp * w * np.cos(w * tt)
            a[:, 2] -= amp * w * w * np.sin(w * tt)
        if np.ndim(t) == 0:
            return p[0], v[0], a[0]
        return p, v, a

    def attitude(self, a: np.ndarray, g: float) -> np.ndarray:
        """Body z along the thrust (a + g z), body x towards ``yaw_rad``; (3,) -> (3, 3), (N, 3) -> (N, 3, 3)."""
        A = np.atleast_2d(a)
        zb = A + np.array([0.0, 0.0, g])
        zb /= np.linalg.norm(zb, axis=1, keepdims=True)
        xc = np.array([math.cos(self.yaw_rad), math.sin(self.yaw_rad), 0.0])
        yb = np.cross(zb, xc)
        yb /= np.linalg.norm(yb, axis=1, keepdims=True)
        R = np.stack([np.cross(yb, zb), yb, zb], axis=-1)
        return R[0] if np.ndim(a) == 1 else R


@dataclass
class Flight:
    """Messages in time order and the truth at each rangefinder sample."""

    messages: list[ImuSample | PoseEstimate | RangeSample]
    range_t: np.ndarray
    true_height_m: np.ndarray  # body origin above the floor plane, vertical
    over_object: np.ndarray  # the beam hit a box, not the floor
    true_position_m: np.ndarray  # (N, 3) at the range samples
    hit_height_m: np.ndarray  # where the beam hit, above the floor (0 on the floor, NaN: no target)


def simulate_flight(
    trajectory: Trajectory,
    scene: Scene | None = None,
    *,
    seed: int = 0,
    imu_rate_hz: float = 200.0,
    range_rate_hz: float = 50.0,
    pose_rate_hz: float = 50.0,
    accel_std_m_s2: float = 0.03,
    accel_bias_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0),  # body frame, constant
    range_std_m: float = 0.003,
    pose_std_m: float = 0.0,
    rangefinder_offset_m: tuple[float, float, float] = (0.0, 0.0, -0.05),
    max_range_m: float = 4.0,
    gravity_m_s2: float = 9.80665,
) -> Flight:
    """Sample the trajectory into IMU, odometry and rangefinder messages with white noise."""
    scene = scene or Scene()
    rng = np.random.default_rng(seed)
    offset = np.asarray(rangefinder_offset_m, dtype=np.float64)
    msgs: list[tuple[float, int, object]] = []
    T = trajectory.duration_s

    def times(rate: float) -> np.ndarray:
        return np.arange(0.0, T + 1e-9, 1.0 / rate)

    g = np.array([0.0, 0.0, gravity_m_s2])
    tp = times(pose_rate_hz)
    p, _, a = trajectory.state(tp)
    R = trajectory.attitude(a, gravity_m_s2)
    p_meas = p + pose_std_m * rng.standard_normal(p.shape)
    msgs += [(t, 0, PoseEstimate(t, make_T(R[k], p_meas[k]))) for k, t in enumerate(tp)]
    ti = times(imu_rate_hz)
    p, _, a = trajectory.state(ti)
    R = trajectory.attitude(a, gravity_m_s2)
    f = np.einsum("nji,nj->ni", R, a + g) + accel_std_m_s2 * rng.standard_normal(a.shape)  # R^T (a + g)
    f += np.asarray(accel_bias_m_s2)
    msgs += [(t, 1, ImuSample(t, np.zeros(3), f[k])) for k, t in enumerate(ti)]
    tr = times(range_rate_hz)
    p, _, a = trajectory.state(tr)
    R = trajectory.attitude(a, gravity_m_s2)
    noise = range_std_m * rng.standard_normal(tr.shape)
    floor, floor_only = scene.floor, Scene(scene.floor)
    objects = np.zeros(tr.shape, dtype=bool)
    hit = np.full(tr.shape, math.nan)
    for k, t in enumerate(tr):
        origin, beam = p[k] + R[k] @ offset, -R[k][:, 2]
        r = scene.ray(origin, beam)
        objects[k] = r < floor_only.ray(origin, beam) - 1e-9
        if math.isfinite(r):
            hit[k] = floor.height_above_m(origin + r * beam)
        if r > max_range_m:
            sample = RangeSample(t, math.inf, RangeStatus.NO_TARGET)
        else:
            sample = RangeSample(t, max(r + float(noise[k]), 0.0))
        msgs.append((t, 2, sample))
    heights = (p @ floor.normal - floor.rho_m) / floor.normal[2]
    msgs.sort(key=lambda m: (m[0], m[1]))
    return Flight([m[2] for m in msgs], tr, heights, objects, p, hit)  # type: ignore[misc]


def replay(estimator: HeightEstimator, messages: Iterable[object]) -> dict[float, HeightEstimate]:
    """Feed messages in order; the estimates by rangefinder sample time."""
    out: dict[float, HeightEstimate] = {}
    for m in messages:
        if isinstance(m, RangeSample):
            e = estimator.update_range(m)
            if e is not None:
                out[m.t] = e
        elif isinstance(m, ImuSample):
            estimator.update_imu(m)
        elif isinstance(m, PoseEstimate):
            estimator.update_odometry(m)
    return out


def takeoff_trajectory(
    height_m: float = 1.5, xy: tuple[float, float] = (0.0, 0.0), rest_z_m: float = 0.1
) -> Trajectory:
    """A vertical take-off: 1 s on the ground, climb in 3 s, hover 2 s."""
    x, y = xy
    ground, air = (x, y, rest_z_m), (x, y, height_m)
    return Trajectory([(0.0, ground), (1.0, ground), (4.0, air), (6.0, air)])


def zigzag_trajectory(height_m: float = 1.0, leg_m: float = 3.0, legs: int = 4, speed_m_s: float = 0.5) -> Trajectory:
    """Take-off, then a zig-zag of ``legs`` legs at constant height (like the height-course path)."""
    wps: list[tuple[float, tuple[float, float, float]]] = [(0.0, (0.0, 0.0, 0.1)), (1.0, (0.0, 0.0, 0.1))]
    t, x, y = 4.0, 0.0, 0.0
    wps.append((t, (x, y, height_m)))
    for k in range(legs):
        x += 0.8 * leg_m
        y = 0.6 * leg_m if k % 2 == 0 else 0.0
        t += 1.875 * leg_m / speed_m_s  # min-jerk peak speed is 1.875 x the mean
        wps.append((t, (x, y, height_m)))
    wps.append((t + 1.0, (x, y, height_m)))
    return Trajectory(wps)
