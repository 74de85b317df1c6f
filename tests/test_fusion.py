"""The 18-state fusion filter (§4.3): exactness of the block form, accuracy on analytic flights, yaw wrap,
the innovation gate, odometry resets, stale / non-finite observations and the height observation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from skyscout.errors import InputError
from skyscout.fusion import (
    FusionConfig,
    FusionKalman,
    ObservationStatus,
    imu_observation,
    pose_to_euler,
    selection_matrix,
    transition_matrix,
)
from skyscout.fusion.kalman import _DENSE_INDEX
from skyscout.fusion.synthetic import Motion, Trajectory, room_trajectory, simulate
from skyscout.geometry import euler_to_matrix, make_T, matrix_to_quat_wxyz, quat_wxyz_to_euler
from skyscout.messages import ImuSample, PoseEstimate
from skyscout.process_noise import white_jerk_q

S = ObservationStatus


def _run(kf: FusionKalman, messages: list) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """Feed in order; (t, position, euler) after every update."""
    out = []
    for m in messages:
        if isinstance(m, ImuSample):
            kf.update_imu(m)
        else:
            kf.update_pose(m)
        if kf.initialised:
            s = kf.state
            out.append((s.t, s.position_m.copy(), s.euler_rad.copy()))
    return out


@pytest.fixture(scope="module")
def flight():
    return simulate(room_trajectory(), 10.0, np.random.default_rng(1))


def test_pose_to_euler_is_eqs_6_to_8():
    rng = np.random.default_rng(0)
    for _ in range(50):
        e = rng.uniform([-1.0, -1.4, -3.1], [1.0, 1.4, 3.1])
        R = euler_to_matrix(*e)
        want = quat_wxyz_to_euler(matrix_to_quat_wxyz(R))
        assert np.allclose(pose_to_euler(make_T(R, np.zeros(3))), want, atol=1e-12)
        assert np.allclose(want, e, atol=1e-9)


def test_transition_and_selection_matrices():
    F = transition_matrix(0.1)
    i = _DENSE_INDEX
    assert F[i[5, 0], i[5, 1]] == pytest.approx(0.1) and F[i[5, 0], i[5, 2]] == pytest.approx(0.005)  # eq. 9
    assert F[i[0, 0], i[1, 1]] == 0.0  # no coupling between quantities (eq. 10)
    assert selection_matrix("height").nonzero()[1].tolist() == [2]  # p_z (eq. 11)
    assert selection_matrix("vision").sum() == 6 and selection_matrix("imu").shape == (6, 18)
    with pytest.raises(InputError):
        selection_matrix("lidar")


def test_block_filter_equals_dense_18_state_filter(flight):
    """Six vectorised 3-state filters == the dense 18-state KF with eq. 10's F and eq. 11's H."""
    cfg = FusionConfig(gate_vision=False, gate_height=False, gate_imu=False, vision_z_with_height=True)
    kf = FusionKalman(cfg)
    q = [cfg.jerk_psd_m2_s5] * 3 + [cfg.angular_jerk_psd_rad2_s5] * 3
    x = P = None
    t_last = 0.0
    rng = np.random.default_rng(5)
    wrap_rows = [i for i, (a, c) in enumerate([(a, 0) for a in range(6)]) if a in (3, 5)]

    def dense_update(H, z, r, wrap=()):
        nonlocal x, P
        innov = z - H @ x
        for k in wrap:
            innov[k] = math.remainder(innov[k], 2 * math.pi)
        Sm = H @ P @ H.T + np.diag(r)
        K = P @ H.T @ np.linalg.inv(Sm)
        x = x + K @ innov
        P = (np.eye(18) - K @ H) @ P

    for n, m in enumerate(flight.messages[:600]):
        if x is not None:
            dt = m.t - t_last
            if dt > 0:
                F = transition_matrix(dt)
                Q = np.zeros((18, 18))
                for a in range(6):
                    Q[np.ix_(_DENSE_INDEX[a], _DENSE_INDEX[a])] = q[a] * white_jerk_q(dt)
                x, P = F @ x, F @ P @ F.T + Q
                t_last = m.t
        if isinstance(m, ImuSample):
            kf.update_imu(m)
            eu = (x[_DENSE_INDEX[3, 0]], x[_DENSE_INDEX[4, 0]], x[_DENSE_INDEX[5, 0]])
            var = (P[_DENSE_INDEX[3, 0], _DENSE_INDEX[3, 0]], P[_DENSE_INDEX[4, 0], _DENSE_INDEX[4, 0]])
            z, r = imu_observation(m.gyro_rad_s.tolist(), m.accel_m_s2.tolist(), eu, var, cfg)
            dense_update(selection_matrix("imu"), np.array(z), np.array(r))
        else:
            st = kf.update_pose(m)
            z = np.array([*m.position_m, *pose_to_euler(m.T_world_body)])
            r = np.array([cfg.vision_position_std_m**2] * 3 + [math.radians(cfg.vision_angle_std_deg) ** 2] * 3)
            if st is S.INITIALISED:
                x, P = kf.to_dense()
                t_last = m.t
            else:
                dense_update(selection_matrix("vision"), z, r, wrap_rows)
            if n % 7 == 0:  # a height observation now and then
                zh = m.position_m[2] + rng.normal(0, 0.003)
                kf.update_height(m.t, zh, 0.003**2)
                dense_update(selection_matrix("height"), np.array([zh]), np.array([0.003**2]))
        x18, P18 = kf.to_dense()
        assert np.allclose(x18, x, rtol=1e-9, atol=1e-9), n
        assert np.allclose(P18, P, rtol=1e-7, atol=1e-12), n
    assert kf.stats.vision_accepted > 70 and kf.stats.height_accepted > 10 and kf.stats.imu_accepted > 500


def test_fused_position_beats_vision_and_converges_from_a_wrong_start(flight):
    kf = FusionKalman()
    p0, v0, e0 = flight.truth(0.0)
    # 0.5 m, 0.5 m/s and 10 deg of yaw wrong, with a prior wide enough to say so
    kf.initialise(0.0, p0[0] + [0.5, -0.3, 0.2], e0[0] + [0.0, 0.0, math.radians(10.0)], v0[0] + 0.5,
                  position_std_m=1.0, angle_std_rad=0.3)  # fmt: skip
    s0 = kf.state
    assert np.linalg.norm(s0.position_m - p0[0]) > 0.5 and np.linalg.norm(s0.velocity_m_s - v0[0]) > 0.5
    out = _run(kf, flight.messages)
    t = np.array([o[0] for o in out])
    pos = np.array([o[1] for o in out])
    eul = np.array([o[2] for o in out])
    tp, _, te = flight.truth(t)
    err = pos - tp
    yaw_err = np.degrees(np.abs(np.remainder(eul[:, 2] - te[:, 2] + np.pi, 2 * np.pi) - np.pi))
    late = t > 1.0
    assert np.abs(err[late]).max() < 0.025 and yaw_err[late].max() < 0.5  # converged within 1 s
    rmse = np.sqrt(np.mean(err[t > 2.0] ** 2, axis=0))
    vision_t = flight.vision_t
    raw = np.array([m.position_m for m in flight.messages if isinstance(m, PoseEstimate)])
    raw_rmse = np.sqrt(np.mean((raw - flight.truth(vision_t)[0]) ** 2, axis=0))
    assert np.all(rmse < 0.6 * raw_rmse), (rmse, raw_rmse)  # below the raw 1 cm vision noise
    assert np.sqrt(np.mean(yaw_err[t > 2.0] ** 2)) < 0.25  # deg; vision alone: 0.5 deg
    assert kf.stats.gated == 0 and kf.stats.imu_accepted == len(flight.imu_t)


def test_output_is_a_pose_at_any_later_time(flight):
    kf = FusionKalman()
    _run(kf, flight.messages[:400])
    t = kf.t
    a, b = kf.predict(t), kf.predict(t + 0.01)
    assert kf.t == t  # predict does not change the filter
    assert np.allclose(b.position_m, a.position_m + 0.01 * a.velocity_m_s + 5e-5 * a.acceleration_m_s2)
    assert np.all(b.covariance_diag >= a.covariance_diag)
    with pytest.raises(ValueError):
        b.position_m[0] = 1.0  # immutable
    T = b.T_world_body
    assert np.allclose(T[:3, 3], b.position_m) and np.allclose(pose_to_euler(T), b.euler_rad)
    pose = kf.pose_estimate(t + 0.01)
    assert isinstance(pose, PoseEstimate) and pose.covariance.shape == (6, 6) and pose.reset_counter == 0
    with pytest.raises(InputError):
        kf.predict(t - 0.1)
    with pytest.raises(InputError):
        FusionKalman().predict(0.0)


def test_yaw_crossing_180_has_no_spike():
    yaw0, rate = math.radians(170.0), math.radians(20.0)  # 170 deg -> 210 = -150 deg in 2 s
    traj = Trajectory((*room_trajectory().motions[:5], Motion(yaw0, rate, ())))
    fl = simulate(traj, 2.0, np.random.default_rng(2))
    kf = FusionKalman()
    out = _run(kf, fl.messages)
    t = np.array([o[0] for o in out])
    yaw = np.array([o[2][2] for o in out])
    true_yaw = fl.truth(t)[2][:, 2]
    assert true_yaw.max() > 3.1 and true_yaw.min() < -3.0  # it does cross +-180 deg
    err = np.degrees(np.abs(np.remainder(yaw - true_yaw + np.pi, 2 * np.pi) - np.pi))
    assert err.max() < 1.0  # a continuous small error, no 360 deg spike
    assert np.all(yaw <= math.pi) and np.all(yaw > -math.pi)  # the state stays wrapped
    step = np.degrees(np.abs(np.remainder(np.diff(yaw) + np.pi, 2 * np.pi) - np.pi))
    assert step.max() < 1.0
    assert kf.stats.gated == 0


def _with_offset(pose: PoseEstimate, dx: float, reset_counter: int = 0) -> PoseEstimate:
    T = pose.T_world_body.copy()
    T[0, 3] += dx
    return PoseEstimate(pose.t, T, pose.quality, reset_counter)


def test_gate_rejects_a_jump_and_says_so(flight, caplog):
    kf = FusionKalman()
    msgs = flight.messages
    poses = [i for i, m in enumerate(msgs) if isinstance(m, PoseEstimate)]
    jump = poses[100]
    with caplog.at_level("WARNING", logger="skyscout.fusion.kalman"):
        for i, m in enumerate(msgs[: poses[110]]):
            if i == jump:
                assert kf.update_pose(_with_offset(m, 1.0)) is S.GATED
            elif isinstance(m, ImuSample):
                kf.update_imu(m)
            else:
                assert kf.update_pose(m) in (S.ACCEPTED, S.INITIALISED)
    assert kf.stats.gated_vision == 1 and kf.stats.gated == 1 and kf.stats.recoveries == 0
    assert kf.last_mahalanobis2["vision"] < 21.1  # the later ones passed
    assert sum("gated" in r.message for r in caplog.records) == 1
    assert np.abs(kf.state.position_m - flight.truth(kf.t)[0][0]).max() < 0.02  # the jump never got in


def test_reset_counter_change_accepts_a_persistent_offset(flight):
    kf = FusionKalman()
    msgs = flight.messages
    poses = [i for i, m in enumerate(msgs) if isinstance(m, PoseEstimate)]
    statuses = []
    for i, m in enumerate(msgs[: poses[200]]):
        if isinstance(m, ImuSample):
            kf.update_imu(m)
        elif i >= poses[100]:
            statuses.append(kf.update_pose(_with_offset(m, 1.0, reset_counter=1)))  # re-initialised odometry
        else:
            kf.update_pose(m)
    assert statuses[0] is S.RESET and all(s is S.ACCEPTED for s in statuses[1:])
    assert kf.stats.resets == 1 and kf.stats.gated == 0 and kf.reset_counter == 1
    truth_new_frame = flight.truth(kf.t)[0][0] + [1.0, 0.0, 0.0]
    assert np.abs(kf.state.position_m - truth_new_frame).max() < 0.02
    assert kf.pose_estimate(kf.t).reset_counter == 1  # the autopilot is told the pose jumped


def test_persistent_offset_without_reset_is_recovered_after_a_burst(flight):
    cfg = FusionConfig(gate_recover_count=10)
    kf = FusionKalman(cfg)
    msgs = flight.messages
    poses = [i for i, m in enumerate(msgs) if isinstance(m, PoseEstimate)]
    statuses = []
    for i, m in enumerate(msgs[: poses[150]]):
        if isinstance(m, ImuSample):
            kf.update_imu(m)
        elif i >= poses[100]:
            statuses.append(kf.update_pose(_with_offset(m, 1.0)))  # a loop-closure jump nobody flagged
        else:
            kf.update_pose(m)
    assert statuses[:9] == [S.GATED] * 9 and statuses[9] is S.RECOVERED
    assert all(s is S.ACCEPTED for s in statuses[10:])
    assert kf.stats.gated_vision == 9 and kf.stats.recoveries == 1 and kf.reset_counter == 1
    assert np.abs(kf.state.position_m - flight.truth(kf.t)[0][0] - [1.0, 0.0, 0.0]).max() < 0.02


def test_stale_and_non_finite_observations_are_counted_and_skipped(flight):
    kf = FusionKalman()
    _run(kf, flight.messages[:300])
    x0, P0, t0 = kf.x.copy(), kf.P.copy(), kf.t
    old = next(m for m in flight.messages[:300] if isinstance(m, PoseEstimate) and m.t < t0 - 0.1)
    assert kf.update_pose(old) is S.STALE
    assert kf.update_imu(ImuSample(t0 - 0.01, np.zeros(3), np.array([0.0, 0.0, 9.8]))) is S.STALE
    assert kf.update_height(t0 - 0.01, 1.0) is S.STALE
    bad_T = np.eye(4)
    bad_T[0, 3] = np.nan
    assert kf.update_pose(PoseEstimate(t0 + 0.01, bad_T)) is S.NOT_FINITE
    assert kf.update_imu(ImuSample(t0 + 0.01, [np.nan, 0, 0], [0, 0, 9.8])) is S.NOT_FINITE
    assert kf.update_imu(ImuSample(t0 + 0.01, [0, 0, 0], [0, np.inf, 9.8])) is S.NOT_FINITE
    assert kf.update_height(t0 + 0.01, math.nan) is S.NOT_FINITE
    assert kf.update_imu(ImuSample(math.nan, [0, 0, 0], [0, 0, 9.8])) is S.NOT_FINITE
    assert kf.stats.stale == 3 and kf.stats.not_finite == 5
    assert kf.t == t0 and np.array_equal(kf.x, x0) and np.array_equal(kf.P, P0)  # nothing changed
    # before the first pose, IMU and height are ignored (counted), not guessed
    fresh = FusionKalman()
    assert fresh.update_imu(flight.messages[1]) is S.UNINITIALISED and fresh.stats.uninitialised == 1


def test_height_corrects_z_only():
    kf = FusionKalman()
    kf.initialise(0.0, [1.0, 2.0, 1.0], [0.05, -0.02, 3.0], position_std_m=0.05, angle_std_rad=0.05)
    kf.update_imu(ImuSample(0.005, [0.0, 0.0, 0.0], [0.0, 0.0, 9.80665]))  # couple state components
    x0, P0 = kf.x.copy(), kf.P.copy()
    assert kf.update_height(0.005, 1.04, 0.003**2) is S.ACCEPTED
    x1, P1 = kf.x, kf.P
    assert x1[2, 0] == pytest.approx(1.04, abs=0.004)  # z moved almost to the precise height
    others = [0, 1, 3, 4, 5]
    assert np.array_equal(x1[others], x0[others]) and np.array_equal(P1[others], P0[others])
    assert P1[2, 0, 0] < 0.1 * P0[2, 0, 0]
    assert kf.stats.height_accepted == 1


def test_height_estimate_on_a_tilted_floor():
    """HeightEstimate (height above the plane n.p = rho) -> world z at the estimated x, y."""
    from skyscout.height import HeightEstimate

    kf = FusionKalman()
    kf.initialise(0.0, [2.0, 0.0, 1.3], [0.0, 0.0, 0.0], position_std_m=0.5)
    tilt = math.radians(2.0)
    n = np.array([-math.sin(tilt), 0.0, math.cos(tilt)])  # floor rising along +x: z_floor = x tan(tilt) + 0.1
    rho = 0.1 * math.cos(tilt)
    z_floor = 2.0 * math.tan(tilt) + 0.1
    est = HeightEstimate(0.0, 1.3 - z_floor, 1e-6, n, rho, True)
    assert kf.update_height_estimate(est) is S.ACCEPTED
    assert kf.x[2, 0] == pytest.approx(1.3, abs=1e-4)
    assert kf.update_height_estimate(HeightEstimate(0.0, 5.0, 1e-6, n, rho, False)) is S.IGNORED


def _hover_with_drifting_vision_z(cfg: FusionConfig) -> FusionKalman:
    """Hover at z = 1.0 m for 4 s: heights say 1.0 m (50 Hz), the vision pose's z drifts up to +0.3 m (30 Hz)."""
    kf = FusionKalman(cfg)
    for k in range(1, 201):
        t = k * 0.02
        if k % 5 == 0 or k == 1:
            T = make_T(np.eye(3), np.array([2.0, 3.0, 1.0 + 0.075 * t]))
            kf.update_pose(PoseEstimate(t, T))
        kf.update_height(t + 1e-4, 1.0, 0.003**2)
    return kf


def test_height_block_is_the_z_authority_and_never_fights_vision():
    """Visual z drifting away from the height estimate: z follows the height, x/y/yaw still follow vision,
    and nothing is re-initialised; letting vision observe z as well makes the two sources fight (§4.3)."""
    kf = _hover_with_drifting_vision_z(FusionConfig())
    s = kf.state
    assert s.position_m[2] == pytest.approx(1.0, abs=0.01)
    assert s.position_m[:2] == pytest.approx([2.0, 3.0], abs=1e-3)
    assert kf.stats.recoveries == 0 and kf.stats.gated_vision == 0
    both = _hover_with_drifting_vision_z(FusionConfig(vision_z_with_height=True))
    assert both.stats.gated_vision + both.stats.gated_height > 0  # the conflict the default avoids


def test_height_on_the_takeoff_floor_ignores_the_slam_frame_drift_of_the_plane():
    """The height block's floor plane is estimated in the (drifting) SLAM frame: with the default
    'takeoff_floor' reference a plane that moves 10 cm does not move the fused z."""
    from skyscout.height.estimator import HeightEstimate

    def est(t: float, rho: float) -> HeightEstimate:
        return HeightEstimate(t, 1.0, 1e-4, np.array([0.0, 0.0, 1.0]), rho, True)

    for ref, expect in (("takeoff_floor", 1.0), ("plane", 1.1)):
        kf = FusionKalman(FusionConfig(height_reference=ref, gate_height=False))
        kf.update_pose(PoseEstimate(0.0, make_T(np.eye(3), np.array([0.0, 0.0, 1.0]))))
        kf.update_height_estimate(est(0.01, 0.0))  # floor at z = 0 under the take-off point
        for k in range(2, 200):
            kf.update_height_estimate(est(0.01 * k, 0.1))  # the plane estimate now says z = 0.1
        assert kf.state.position_m[2] == pytest.approx(expect, abs=0.01), ref


@pytest.mark.parametrize("bias, tilt_deg", [((0.08, -0.05, 0.0), 0.0), ((0.0, 0.0, 0.0), 0.6), ((0.2, 0.0, 0.0), 1.0)])
def test_unmodelled_accel_bias_or_tilt_does_not_pull_the_pose_off_vision(bias, tilt_deg):
    """Eq. 5 has no IMU-bias state: an accelerometer bias (the simulator's IMU has a random-walk bias) or a
    SLAM attitude tilted against gravity leaks into the acceleration. The fused position must stay with the
    vision poses, and no observation burst may force a re-initialisation."""
    fl = simulate(room_trajectory(), 60.0, np.random.default_rng(7), accel_bias_m_s2=bias, tilt_error_deg=tilt_deg)
    kf = FusionKalman()
    err = []
    for m in fl.messages:
        if isinstance(m, ImuSample):
            kf.update_imu(m)
        else:
            kf.update_pose(m)
            if m.t > 5.0:
                err.append(np.linalg.norm(kf.state.position_m - fl.trajectory.eval(np.array([m.t]))[0, :3, 0]))
    assert kf.stats.recoveries == 0 and kf.stats.gated_vision < 5, kf.stats
    assert float(np.sqrt(np.mean(np.square(err)))) < 0.012
