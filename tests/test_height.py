"""Height estimation (§4.2): Hough ground plane, RANSAC baseline, object gate, height Kalman filter.

Synthetic truth from skyscout.height.synthetic: a floor plane, boxes, a smooth quadrotor trajectory with
white IMU / rangefinder / odometry noise.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.stats import chi2

from skyscout.geometry import make_T
from skyscout.height import (
    HeightConfig,
    HeightEstimator,
    HeightKalman,
    HeightKalmanConfig,
    HoughAccumulator,
    HoughConfig,
    Plane,
    RansacConfig,
    fit_plane_lsq,
    plane_angle_deg,
    plane_distance_m,
    ransac_plane,
)
from skyscout.height.ground import GroundPlane
from skyscout.height.synthetic import Box, Scene, Trajectory, replay, simulate_flight, takeoff_trajectory
from skyscout.messages import PoseEstimate, RangeSample, RangeStatus
from skyscout.process_noise import white_jerk_q

PLANES = {
    "level": Plane.level(0.0),  # on a rho bin edge in both modes: the hardest case
    "offset": Plane.level(0.37),
    "tilted 3.4 deg": Plane.from_angles(math.radians(47.3), math.radians(3.4), 0.12),
    "tilted 7.7 deg": Plane.from_angles(math.radians(200.0), math.radians(7.7), -0.4),
}


def _plane_points(plane: Plane, n: int, half_m: float, seed: int = 0, noise_m: float = 0.003) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-half_m, half_m, (n, 2))
    z = np.array([plane.z_at(x, y) for x, y in xy]) + rng.normal(0.0, noise_m, n)
    return np.column_stack([xy, z])


def _errors(flight, estimates) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.array([t for t in flight.range_t if t in estimates])
    idx = np.searchsorted(flight.range_t, t)
    h = np.array([estimates[x].height_m for x in t])
    var = np.array([estimates[x].variance_m2 for x in t])
    return idx, h - flight.true_height_m[idx], var


# ---------------------------------------------------------------- planes and the Hough transform
def test_plane_error_measures_of_figure_25() -> None:
    a = Plane.level(1.0)
    b = Plane.from_angles(0.0, math.radians(2.0), 1.0)
    assert plane_angle_deg(a, b) == pytest.approx(2.0)
    assert plane_distance_m(a, b) == pytest.approx(2 * math.sin(math.radians(1.0)))  # chord of the foot points
    assert plane_distance_m(Plane.level(0.2), Plane.level(0.25)) == pytest.approx(0.05)
    # n and -n describe one plane: the antipode in the paper's phi 0-180 grid
    flipped = Plane(np.array([0.0, 0.0, -1.0]), -0.5)
    assert flipped.normal[2] == 1.0 and flipped.rho_m == pytest.approx(0.5)
    tilted = Plane.from_angles(0.3, math.radians(5.0), 0.4)
    assert tilted.z_at(0.0, 0.0) == pytest.approx(0.4 / math.cos(math.radians(5)))
    assert math.isnan(Plane(np.array([1.0, 0.0, 0.0]), 1.0).z_at(0.0, 0.0))


def test_paper_accumulator_is_the_dissertations() -> None:
    acc = HoughAccumulator(HeightConfig(mode="paper").effective().hough)
    assert acc.n_cells == 2_592_000  # 360 x 180 x 40
    assert acc.counts.shape == (360, 180, 40)
    assert acc.window == (4, 4, 4)


@pytest.mark.parametrize("mode", ["default", "paper"])
@pytest.mark.parametrize("name", list(PLANES))
def test_hough_recovers_known_planes_within_one_bin(mode: str, name: str) -> None:
    truth = PLANES[name]
    hough = HeightConfig(mode=mode).effective().hough  # type: ignore[arg-type]
    acc = HoughAccumulator(hough)
    # an area like the height course's hall: the rho bins resolve ~atan(0.1 m / 8 m) in angle
    acc.add_points(_plane_points(truth, 200 if mode == "paper" else 400, half_m=8.0))
    peak = acc.peak()
    assert peak is not None
    assert plane_angle_deg(peak.plane, truth) <= hough.angle_step_deg
    assert abs(peak.plane.rho_m - truth.rho_m) <= hough.rho_step_m


@pytest.mark.parametrize("name", list(PLANES))
def test_default_refinement_is_sub_bin(name: str) -> None:
    truth = PLANES[name]
    ground = GroundPlane(HeightConfig())
    for p in _plane_points(truth, 400, half_m=3.0, seed=1):
        ground.add_point(p)
    plane = ground.plane(0.0)
    assert ground.source == "hough"
    assert plane_angle_deg(plane, truth) < 0.05  # the Hough bin is 1 deg
    assert plane_distance_m(plane, truth) < 0.002  # the Hough bin is 5 cm


def test_objects_do_not_win_the_vote_and_are_excluded_from_the_fit() -> None:
    floor = Plane.level(0.0)
    pts = _plane_points(floor, 400, half_m=3.0)
    rng = np.random.default_rng(2)
    box = np.column_stack([rng.uniform(0.0, 1.0, (120, 2)), np.full(120, 0.5)])  # a table top, 30 % of points
    ground = GroundPlane(HeightConfig())
    for p in np.concatenate([pts, box])[rng.permutation(520)]:
        ground.add_point(p)
    plane = ground.plane(0.0)
    assert plane_distance_m(plane, floor) < 0.002 and plane_angle_deg(plane, floor) < 0.05


def test_ransac_baseline_recovers_the_same_planes() -> None:
    rng = np.random.default_rng(0)
    for truth in PLANES.values():
        pts = _plane_points(truth, 400, half_m=3.0)
        box = np.column_stack([rng.uniform(0.0, 1.0, (80, 2)), np.full(80, truth.z_at(0.5, 0.5) + 0.6)])
        plane = ransac_plane(np.concatenate([pts, box]), RansacConfig(), rng)
        assert plane is not None
        assert plane_angle_deg(plane, truth) < 0.2 and plane_distance_m(plane, truth) < 0.005


def test_lsq_prior_keeps_an_ill_posed_fit_level() -> None:
    # a vertical take-off: every point at one x, y; any plane through them fits (§5.2.1)
    pts = np.column_stack([np.full(50, 0.3), np.full(50, -0.2), np.random.default_rng(0).normal(0, 0.003, 50)])
    fit = fit_plane_lsq(pts, math.radians(2.0), 0.003)
    assert fit is not None and plane_angle_deg(fit.plane, Plane.level(0.0)) < 0.01
    assert math.degrees(math.sqrt(fit.slope_cov[0, 0])) == pytest.approx(2.0, rel=0.2)  # the prior, honestly


# ---------------------------------------------------------------- the Kalman filter
def test_kalman_eq1_prediction_and_update() -> None:
    kf = HeightKalman(HeightKalmanConfig())
    kf.initialise(1.0, 1e-4, zdot_m_s=0.5)
    kf.set_acceleration(2.0, 1e-6)
    kf.predict(0.1)
    assert kf.x[0] == pytest.approx(1.0 + 0.1 * 0.5 + 0.5 * 0.01 * 2.0)  # eq. 1
    assert kf.x[1] == pytest.approx(0.5 + 0.2)
    p_before = kf.P[0, 0]
    kf.update(1.07, 1e-4)
    assert kf.P[0, 0] < p_before
    assert np.allclose(kf.P, kf.P.T) and np.all(np.linalg.eigvalsh(kf.P) > 0)
    cv = HeightKalman(HeightKalmanConfig(process="constant_velocity"))
    cv.initialise(1.0, 1e-4, zdot_m_s=0.5)
    cv.set_acceleration(3.0)  # no IMU in this model
    cv.predict(1.0)
    assert cv.x[0] == pytest.approx(1.5) and cv.x[2] == 0.0


@pytest.mark.parametrize("dt", [0.005, 0.0025, 1 / 30, 0.001, 0.1, 0.0123])
def test_white_jerk_noise_is_its_integral_and_both_filters_former_matrices(dt: float) -> None:
    """Q = integral over [0, dt] of v v', v(s) = (s^2 / 2, s, 1) (unit jerk through eq. 1): 3-point Gauss-Legendre
    is exact for this degree-4 integrand. The fusion filter built Q with these products (bit for bit); the
    height filter built it with powers, equal to rounding."""
    nodes, weights = np.polynomial.legendre.leggauss(3)
    s = 0.5 * dt * (nodes + 1.0)
    v = np.stack([s * s / 2.0, s, np.ones_like(s)], axis=1)
    integral = 0.5 * dt * np.einsum("k,ki,kj->ij", weights, v, v)
    Q = white_jerk_q(dt)
    np.testing.assert_allclose(Q, integral, rtol=1e-12, atol=0.0)
    d2, d3 = dt * dt, dt * dt * dt
    fusion_before = np.array([[d3 * d2 / 20.0, d2 * d2 / 8.0, d3 / 6.0], [d2 * d2 / 8.0, d3 / 3.0, d2 / 2.0],
                              [d3 / 6.0, d2 / 2.0, dt]])
    height_before = np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                              [dt**3 / 6, dt**2 / 2, dt]])
    assert np.array_equal(Q, fusion_before)
    np.testing.assert_allclose(Q, height_before, rtol=1e-15, atol=0.0)


def test_filter_error_is_consistent_with_its_covariance() -> None:
    """NEES over Monte Carlo runs of a flight with climbs, a wobble and a box under the path."""
    traj = Trajectory(
        [(0.0, (0.0, 0.0, 1.0)), (4.0, (2.0, 1.0, 1.0)), (8.0, (0.5, 2.5, 1.3)), (10.0, (0.5, 2.5, 1.3))],
        wobble=[(0.15, 0.4), (0.03, 1.3)],
    )
    scene = Scene(boxes=(Box((0.8, 0.0, 0.0), (1.4, 1.0, 0.5)),))
    cfg = HeightConfig(kalman=HeightKalmanConfig(accel_std_m_s2=0.05, range_std_m=0.003, odometry_std_m=0.005))
    runs = 10
    nees, rejected = [], 0
    for seed in range(runs):
        flight = simulate_flight(traj, scene, seed=seed, accel_std_m_s2=0.05, range_std_m=0.003, pose_std_m=0.005)
        est = HeightEstimator(cfg)
        out = replay(est, flight.messages)
        idx, err, var = _errors(flight, out)
        assert len(idx) == len(flight.range_t)
        nees.append((err**2 / var)[25:])  # after the first 0.5 s
        rejected += est.stats.rejected_above_plane
    assert rejected > 20 * runs  # the box was under the path
    anees = np.mean(nees, axis=0)  # runs x ANEES ~ chi2(runs) at each time
    lo, hi = chi2.ppf([0.025, 0.975], runs) / runs
    assert np.mean((anees >= lo) & (anees <= hi)) >= 0.85
    assert 0.7 <= float(np.mean(nees)) <= 1.4


# ---------------------------------------------------------------- the estimator on synthetic flights
def _box_crossing(height_m: float = 1.0) -> Trajectory:
    """Take-off, a square (the points spread in 2-D), then across a box standing at x 3.0-3.8."""
    z = height_m
    return Trajectory(
        [
            (0.0, (0.0, 0.0, 0.1)), (1.0, (0.0, 0.0, 0.1)), (3.5, (0.0, 0.0, z)),
            (5.5, (1.5, 0.0, z)), (7.5, (1.5, 1.5, z)), (9.5, (0.0, 1.5, z)),
            (11.5, (0.0, 0.0, z)), (17.5, (5.0, 0.0, z)), (18.0, (5.0, 0.0, z)),
        ]  # fmt: skip
    )


BOX_SCENE = Scene(boxes=(Box((3.0, -0.5, 0.0), (3.8, 0.5, 0.5)),))


@pytest.mark.parametrize("mode", ["default", "paper"])
def test_points_on_objects_are_rejected(mode: str) -> None:
    flight = simulate_flight(_box_crossing(), BOX_SCENE, seed=3)
    est = HeightEstimator(HeightConfig(mode=mode))  # type: ignore[arg-type]
    out = replay(est, flight.messages)
    idx, err, _ = _errors(flight, out)
    on_box = flight.over_object[idx]
    n_box = int(np.count_nonzero(flight.over_object))
    assert n_box > 25
    accepted = np.array([out[flight.range_t[i]].accepted for i in idx])
    # the box top is 0.5 m above the floor: it must not reach the filter as a floor sample (§4.2.2)
    top = flight.hit_height_m[idx] > 0.35
    assert np.count_nonzero(top) > 20
    if mode == "paper":
        # most are rejected; near the box's far end, with the floor seen over only 1.5 m, a plane
        # tilted 5 deg towards the box top gathers more votes in the 1 deg x 0.1 m cells than the floor
        assert np.mean(~accepted[top]) >= 0.75
        assert est.stats.rejected_above_plane >= 0.75 * np.count_nonzero(top)
    else:
        assert not np.any(accepted[top]), f"{np.count_nonzero(accepted[top])} box-top samples accepted"
        # the beam on the box's side (below the 0.3 m gate) is caught by the innovation gate
        assert not np.any(accepted[on_box]), f"{np.count_nonzero(accepted[on_box])} object samples accepted"
        # §5.2.1 fix: the odometry carries the height over the box, the error does not grow
        assert est.stats.carried_by_odometry >= est.stats.rejected_above_plane
        assert np.max(np.abs(err[on_box])) < 0.01
        assert np.max(np.abs(err)) < 0.01


def test_default_mode_targets_on_a_level_flight() -> None:
    flight = simulate_flight(_box_crossing(), BOX_SCENE, seed=4, pose_std_m=0.003)
    est = HeightEstimator(HeightConfig())
    out = replay(est, flight.messages)
    _, err, _ = _errors(flight, out)
    assert np.sqrt(np.mean(err**2)) <= 0.01  # target: height error <= 1.0 cm
    assert plane_angle_deg(est.plane, Plane.level(0.0)) <= 0.5  # target: angle <= 0.5 deg
    assert plane_distance_m(est.plane, Plane.level(0.0)) <= 0.02  # target: distance <= 2 cm


@pytest.mark.parametrize("floor", [Plane.level(0.0), Plane.from_angles(0.6, math.radians(3.0), -0.05)])
def test_takeoff_transient_is_gone(floor: Plane) -> None:
    """A vertical take-off puts every point at one x, y (§5.2.1: up to 1 m error for ~2 s)."""
    z0 = floor.z_at(0.0, 0.0) + 0.1
    traj = takeoff_trajectory(height_m=z0 + 1.5, rest_z_m=z0)
    for seed in range(3):
        flight = simulate_flight(traj, Scene(floor), seed=seed, pose_std_m=0.003)
        est = HeightEstimator(HeightConfig())
        out = replay(est, flight.messages)
        _, err, _ = _errors(flight, out)
        assert len(err) == len(flight.range_t)
        assert np.max(np.abs(err)) < 0.1  # the target
        assert np.max(np.abs(err)) < 0.02  # what it does
        assert est.ground.source == "prior"  # the points never spread out


def test_accelerometer_bias_is_tracked() -> None:
    """A constant 0.05 m/s^2 bias: without a bias state the error over the box would stand at ~1.5 cm."""
    bias = (0.02, -0.02, 0.05)
    flight = simulate_flight(_box_crossing(), BOX_SCENE, seed=5, accel_bias_m_s2=bias, accel_std_m_s2=0.1)
    est = HeightEstimator(HeightConfig())
    idx, err, _ = _errors(flight, replay(est, flight.messages))
    assert est.accel_bias_m_s2 == pytest.approx(0.05, abs=0.015)
    assert np.max(np.abs(err[flight.over_object[idx]])) < 0.01
    assert np.sqrt(np.mean(err**2)) < 0.005


def test_fast_climb_is_tracked_at_the_sensor_rate() -> None:
    """2 m/s climb: every 50 Hz sample updates the filter (the dissertation updated every 200 ms)."""
    traj = Trajectory([(0.0, (0.0, 0.0, 0.1)), (0.5, (0.0, 0.0, 0.1)), (2.0, (0.0, 0.0, 3.0)), (3.0, (0.0, 0.0, 3.0))])
    flight = simulate_flight(traj, seed=0)
    est = HeightEstimator(HeightConfig())
    out = replay(est, flight.messages)
    _, err, _ = _errors(flight, out)
    assert est.stats.accepted == len(flight.range_t)
    assert np.max(np.abs(err)) < 0.01


def test_ransac_baseline_runs_the_same_flight() -> None:
    flight = simulate_flight(_box_crossing(), BOX_SCENE, seed=3)
    results = {}
    for baseline in ("hough", "ransac"):
        est = HeightEstimator(HeightConfig(baseline=baseline))  # type: ignore[arg-type]
        _, err, _ = _errors(flight, replay(est, flight.messages))
        results[baseline] = (est.stats.rejected_above_plane, float(np.max(np.abs(err))), est.plane)
    for rejected, max_err, plane in results.values():
        assert rejected > 20 and max_err < 0.01
        assert plane_angle_deg(plane, Plane.level(0.0)) < 0.1


# ---------------------------------------------------------------- bad samples
def _pose(t: float, z: float = 1.0) -> PoseEstimate:
    return PoseEstimate(t, make_T(np.eye(3), np.array([0.0, 0.0, z])))


def test_bad_samples_are_counted_not_raised() -> None:
    est = HeightEstimator(HeightConfig())
    assert est.update_range(RangeSample(0.0, 0.95)) is None  # before any odometry
    est.update_odometry(_pose(0.0))
    good = est.update_range(RangeSample(0.02, 0.95))
    assert good is not None and good.accepted and good.height_m == pytest.approx(1.0)
    bad = [
        RangeSample(0.04, math.nan),
        RangeSample(0.06, -0.3),
        RangeSample(0.08, 0.0),
        RangeSample(0.10, math.inf, RangeStatus.NO_TARGET),
        RangeSample(0.12, 1.0, RangeStatus.NO_TARGET),
        RangeSample(0.14, 4.5),  # beyond the 4 m maximum
        RangeSample(0.16, 0.02),  # below the 4 cm minimum
        RangeSample(0.01, 0.95),  # time going backwards
        RangeSample(0.02, 0.95),  # repeated time
        RangeSample(math.nan, 0.95),
    ]
    for s in bad:
        assert est.update_range(s) is None
    assert est.update_range(RangeSample(0.18, 0.95)) is not None
    st = est.stats
    assert (st.nan, st.negative, st.zero, st.no_target, st.beyond_max_range, st.below_min_range) == (1, 1, 1, 2, 1, 1)
    assert (st.time_backwards, st.bad_time, st.no_pose, st.accepted) == (2, 1, 1, 2)
    assert st.bad == 11
    # a sensor with a shorter range than the config's is honoured too
    assert est.update_range(RangeSample(0.2, 2.5, max_range_m=2.0)) is None and st.beyond_max_range == 2


def test_odometry_reset_restarts_the_plane() -> None:
    est = HeightEstimator(HeightConfig())
    est.update_odometry(_pose(0.0))
    est.update_range(RangeSample(0.02, 0.95))
    est.update_odometry(PoseEstimate(0.04, make_T(np.eye(3), np.array([0.0, 0.0, 5.0])), reset_counter=1))
    e = est.update_range(RangeSample(0.06, 0.95))
    assert e is not None and e.accepted and e.plane_rho_m == pytest.approx(4.0, abs=0.01)


# ---------------------------------------------------------------- configuration
def test_config_modes_and_validation() -> None:
    paper = HeightConfig(mode="paper").effective()
    assert paper.hough.normals == "sphere" and paper.hough.rho_step_m == 0.1 and paper.plane_period_s == 0.2
    assert not (paper.tilt_correction or paper.takeoff_prior or paper.refine or paper.odometry_carry)
    assert HeightConfig().effective() == HeightConfig()
    assert HeightConfig(reject_above_plane_m=0.3).reject_above_plane_m == 0.3
    with pytest.raises(ValidationError):
        HeightConfig(unknown_key=1)  # type: ignore[call-arg]
    with pytest.raises(ValidationError):
        HeightConfig(mode="fast")  # type: ignore[arg-type]
    with pytest.raises(ValidationError):
        HoughConfig(rho_step_m=0.0)
    with pytest.raises(ValidationError):
        HeightConfig().reject_above_plane_m = 1.0  # type: ignore[misc]
