"""The five height tests of §5.2.1 on `height-course`: a 30 m zig-zag from the origin.

1. constant height, no objects; 2. steadily climbing, no objects; 3. as 1 with the tables under the path;
4. as 2 with the tables; 5. aggressive flight with drastic height changes, with the tables.

The runner owns the flight, the timing and the metrics; the height block (skyscout.height) sees only the
messages: the simulator's drifting odometry (sim.odometry), the IMU and the rangefinder.
"""

from __future__ import annotations

import logging
import math
import statistics
import time
from dataclasses import dataclass, field

import numpy as np

from skyscout.config import Settings
from skyscout.errors import InputError
from skyscout.flight import SimFlight
from skyscout.height.config import HeightConfig
from skyscout.height.estimator import HeightEstimator
from skyscout.height.plane import Plane, plane_angle_deg, plane_distance_m
from skyscout.messages import ImuSample, RangeSample
from skyscout.sim.odometry import DriftingOdometry
from skyscout.sim.scene import Scene, load_scene

log = logging.getLogger(__name__)

#: the dissertation's Table 2 (§5.2.1): time ground / time height (s), error (cm), distance (cm), angle (deg)
DISSERTATION_TABLE2 = {
    1: {"time_ground_s": 0.165, "error_cm": 1.4, "distance_cm": 7.0, "angle_deg": 1.5},
    2: {"time_ground_s": 0.18, "error_cm": 1.5, "distance_cm": 7.0, "angle_deg": 1.5},
    3: {"time_ground_s": 0.19, "error_cm": 1.6, "distance_cm": 7.0, "angle_deg": 1.5},
    4: {"time_ground_s": 0.205, "error_cm": 1.7, "distance_cm": 7.0, "angle_deg": 1.5},
    5: {"time_ground_s": 0.2, "error_cm": 7.4, "distance_cm": 7.0, "angle_deg": 1.5},
}
TAKEOFF_WINDOW_S = 4.0  # the dissertation's take-off transient lasts about 2 s


@dataclass(frozen=True)
class HeightTestSpec:
    """One of the five flights: altitude profile along the path, objects, speed limits."""

    number: int
    title: str
    with_tables: bool
    profile: str  # "constant" | "climb" | "aggressive"
    speed_m_s: float = 0.5
    climb_m_s: float = 0.5

    def altitude_m(self, s_m: np.ndarray, length_m: float) -> np.ndarray:
        """Commanded altitude (m) at arc length ``s_m`` along the path."""
        s = np.asarray(s_m, dtype=np.float64)
        if self.profile == "constant":
            return np.full_like(s, 1.5)
        if self.profile == "climb":
            return 1.0 + 1.5 * s / length_m  # 1.0 m -> 2.5 m over the 30 m
        # aggressive: 1.2 m steps between 1.4 m and 2.6 m every 3 m of path
        return np.where(np.floor(s / 3.0) % 2 == 0, 1.4, 2.6)


HEIGHT_TESTS = {
    1: HeightTestSpec(1, "constant height, no objects", False, "constant"),
    2: HeightTestSpec(2, "steady climb, no objects", False, "climb"),
    3: HeightTestSpec(3, "constant height, tables", True, "constant"),
    4: HeightTestSpec(4, "steady climb, tables", True, "climb"),
    5: HeightTestSpec(5, "aggressive height changes, tables", True, "aggressive", speed_m_s=1.0, climb_m_s=1.5),
}


def course_scene(with_tables: bool) -> Scene:
    """`height-course`, with or without its two tables."""
    scene = load_scene("height-course")
    return scene if with_tables else scene.model_copy(update={"tables": ()})


def densify(xy_m: np.ndarray, step_m: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step_m`` along a polyline (N, 2) and their arc lengths."""
    seg = np.diff(xy_m, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    s_knots = np.concatenate([[0.0], np.cumsum(lengths)])
    s = np.arange(0.0, s_knots[-1] + 1e-9, step_m)
    return np.column_stack([np.interp(s, s_knots, xy_m[:, 0]), np.interp(s, s_knots, xy_m[:, 1])]), s


@dataclass
class HeightRun:
    """One flight's time series and figures; arrays are per rangefinder sample."""

    test: int
    seed: int
    t: np.ndarray
    height_est_m: np.ndarray
    height_true_m: np.ndarray
    range_m: np.ndarray
    accepted: np.ndarray
    takeoff_end_t: float
    plane_final: Plane | None
    ground_update_ms: list[float] = field(default_factory=list)  # each re-estimation of the plane
    height_ms: list[float] = field(default_factory=list)  # per sample: all but the ground plane
    sample_ms: list[float] = field(default_factory=list)  # per sample: the whole update_range
    stats: dict = field(default_factory=dict)
    crashed: bool = False

    @property
    def abs_error_m(self) -> np.ndarray:
        return np.abs(self.height_est_m - self.height_true_m)


class _GroundTimer:
    """Wraps a GroundPlane's methods: time spent per sample, and per actual re-estimation of the plane."""

    def __init__(self, ground) -> None:
        self.spent_ms = 0.0
        self.updates_ms: list[float] = []
        self._last_plane = None
        add, plane = ground.add_point, ground.plane

        def timed_add(*args):
            t0 = time.perf_counter()
            add(*args)
            self.spent_ms += 1e3 * (time.perf_counter() - t0)

        def timed_plane(*args):
            t0 = time.perf_counter()
            out = plane(*args)
            dt = 1e3 * (time.perf_counter() - t0)
            self.spent_ms += dt
            if out is not None and out is not self._last_plane:  # a new object: the plane was re-estimated
                self.updates_ms.append(dt)
                self._last_plane = out
            return out

        ground.add_point, ground.plane = timed_add, timed_plane


def run_height_flight(spec: HeightTestSpec, seed: int, settings: Settings, height: HeightConfig) -> HeightRun:
    """Fly test ``spec`` once with ``seed``: take off at the path's start, follow it, and estimate height."""
    settings = settings.model_copy(
        update={
            "run": settings.run.model_copy(update={"seed": seed}),
            "autopilot": settings.autopilot.model_copy(
                update={"max_speed_m_s": spec.speed_m_s, "max_climb_m_s": spec.climb_m_s}
            ),
        }
    )
    scene = course_scene(spec.with_tables)
    xy, s_path = densify(scene.path("zigzag"))
    z_path = spec.altitude_m(s_path, float(s_path[-1]))
    odometry = DriftingOdometry(settings.sim.odometry, np.random.default_rng([seed, 7]))
    flight = SimFlight(scene, settings, vision=odometry.update)  # the autopilot's vision = the drifting odometry
    ap = flight.autopilot
    est = HeightEstimator(height, settings.rig.rangefinder.position_m)
    timer = _GroundTimer(est.ground)  # instrumentation stays in the runner: blocks never read a clock
    height_ms: list[float] = []
    sample_ms: list[float] = []
    rows: list[tuple[float, float, float, float, bool]] = []
    phase, takeoff_end = "preflight", math.inf
    lookahead_m = 0.6
    try:
        while flight.t < 300.0:
            out = flight.step()
            if out.vision is not None:
                est.update_odometry(out.vision)
            for m in out.messages:
                if isinstance(m, ImuSample):
                    est.update_imu(m)
                elif isinstance(m, RangeSample):
                    t0, ground0 = time.perf_counter(), timer.spent_ms
                    h = est.update_range(m)
                    total = 1e3 * (time.perf_counter() - t0)
                    sample_ms.append(total)
                    height_ms.append(total - (timer.spent_ms - ground0))
                    if h is not None and phase != "preflight":
                        z_true = float(flight.sim.ground_truth().T_world_body[2, 3])  # floor at z = 0
                        rows.append((m.t, h.height_m, z_true, m.range_m, h.accepted))
            if flight.sim.crash is not None:
                break
            if phase == "preflight" and flight.t >= 0.5:
                ap.arm()
                ap.takeoff(float(z_path[0]))
                phase = "takeoff"
            elif phase == "takeoff" and ap.at_target(0.15):
                takeoff_end = flight.t
                phase = "path"
            elif phase == "path" and flight.sim.step_index % 10 == 0:
                p = ap.estimator.position_m
                i = int(np.argmin(np.linalg.norm(xy - p[:2], axis=1)))
                if i >= len(xy) - 2:
                    ap.goto(np.array([*xy[-1], z_path[-1]]), 0.0)
                    if ap.at_target(0.15):
                        ap.land()
                        phase = "land"
                else:
                    j = min(i + int(round(lookahead_m / 0.1)), len(xy) - 1)
                    ap.goto(np.array([xy[j, 0], xy[j, 1], z_path[j]]), 0.0)
            elif phase == "land" and not ap.state().armed:
                break
    finally:
        flight.close()
    arr = np.array(rows, dtype=np.float64).reshape(-1, 5)
    return HeightRun(
        test=spec.number,
        seed=seed,
        t=arr[:, 0],
        height_est_m=arr[:, 1],
        height_true_m=arr[:, 2],
        range_m=arr[:, 3],
        accepted=arr[:, 4].astype(bool),
        takeoff_end_t=takeoff_end,
        plane_final=est.ground.plane(flight.t),
        ground_update_ms=timer.updates_ms,
        height_ms=height_ms,
        sample_ms=sample_ms,
        stats=est.stats.as_dict(),
        crashed=flight.sim.crash is not None,
    )


def _mean_std(values: list[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    return float(np.mean(values)), float(np.std(values))


def summarize(test: int, runs: list[HeightRun], mode: str, baseline: str) -> dict:
    """Table 2's row for ``runs`` (one test), with the JSON keys of the issue."""
    truth = Plane.level(0.0)
    errors = [100 * float(np.mean(r.abs_error_m)) for r in runs if len(r.t)]
    planes = [r.plane_final for r in runs if r.plane_final is not None]
    distances = [100 * plane_distance_m(p, truth) for p in planes]
    angles = [plane_angle_deg(p, truth) for p in planes]
    takeoff = []
    for r in runs:
        window = r.t <= r.takeoff_end_t + TAKEOFF_WINDOW_S
        if np.any(window):
            takeoff.append(float(np.max(r.abs_error_m[window])))
    e_mean, e_std = _mean_std(errors)
    d_mean, d_std = _mean_std(distances)
    ground = [v for r in runs for v in r.ground_update_ms]
    height = [v for r in runs for v in r.height_ms]
    sample = [v for r in runs for v in r.sample_ms]
    return {
        "test": test,
        "runs": len(runs),
        "mode": mode,
        "baseline": baseline,
        "time_ground_ms": round(statistics.median(ground), 4) if ground else math.nan,
        "time_height_ms": round(statistics.median(height), 4) if height else math.nan,
        "time_sample_ms": round(statistics.median(sample), 4) if sample else math.nan,
        "time_sample_p99_ms": round(float(np.percentile(sample, 99)), 4) if sample else math.nan,
        "error_cm_mean": round(e_mean, 3),
        "error_cm_std": round(e_std, 3),
        "distance_cm_mean": round(d_mean, 3),
        "distance_cm_std": round(d_std, 3),
        "angle_deg": round(float(np.mean(angles)), 3) if angles else math.nan,
        "takeoff_max_error_m": round(max(takeoff), 4) if takeoff else math.nan,
        "rejected": int(sum(r.stats.get("rejected_above_plane", 0) for r in runs)),
        "crashed": int(sum(r.crashed for r in runs)),
        "dissertation": DISSERTATION_TABLE2[test],
    }


def parse_tests(text: str) -> list[int]:
    """'all' | '3' | '1,2,5' -> test numbers; InputError otherwise."""
    if text.strip().lower() == "all":
        return sorted(HEIGHT_TESTS)
    try:
        tests = [int(x) for x in text.split(",")]
    except ValueError:
        raise InputError(f"--test must be 1-5, a list like 1,3 or 'all', not '{text}'") from None
    bad = [t for t in tests if t not in HEIGHT_TESTS]
    if bad:
        raise InputError(f"unknown height test {bad[0]}: the tests are 1-5")
    return tests
