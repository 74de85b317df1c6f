"""Trajectory metrics against hand-computed answers (and evo's APE when evo happens to be installed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skyscout.errors import InputError
from skyscout.geometry import euler_to_matrix, make_T
from skyscout.metrics.trajectory import ate, evaluate, read_tum, rpe, tracked_ratio, umeyama_se3, write_tum

G = make_T(euler_to_matrix(0.3, -0.2, 1.1), [1.0, -2.0, 0.5])  # an arbitrary world offset of the estimate


def _square(n_loops: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Corners of a 2 m square, repeated: 4 * n_loops poses at 10 Hz with varying yaw."""
    corners = np.array([[1, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]], float)
    p = np.tile(corners, (n_loops, 1))
    yaw = np.linspace(0, 1, p.shape[0])
    T = make_T(euler_to_matrix(np.zeros_like(yaw), np.zeros_like(yaw), yaw), p)
    return np.arange(p.shape[0]) * 0.1, T


def test_umeyama_recovers_a_rigid_transform() -> None:
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    dst = src @ G[:3, :3].T + G[:3, 3]
    assert np.allclose(umeyama_se3(src, dst), G, atol=1e-12)


def test_ate_equals_hand_computation() -> None:
    t, T_ref = _square()
    d = 0.05
    # +d, -d, +d, -d in z at the corners: uncorrelated with x and y, so the best alignment is the identity
    # (up to the offset G) and every error is exactly d: ATE RMSE = d.
    offsets = np.tile([[0, 0, d], [0, 0, -d], [0, 0, d], [0, 0, -d]], (5, 1))
    T_est = T_ref.copy()
    T_est[:, :3, 3] += offsets
    T_est = np.linalg.inv(G) @ T_est  # expressed in another world frame
    rmse, err, A = ate(T_est, T_ref)
    assert rmse == pytest.approx(d, abs=1e-12)
    assert np.allclose(err, d, atol=1e-12)
    assert np.allclose(A, G, atol=1e-12)
    # without alignment the offset G dominates
    assert ate(T_est, T_ref, align=False)[0] > 1.0
    m = evaluate(t, T_est, t, T_ref)
    assert m.ate_rmse_m == pytest.approx(d, abs=1e-12)
    assert (m.rmse_x_m, m.rmse_y_m) == (pytest.approx(0, abs=1e-12), pytest.approx(0, abs=1e-12))
    assert m.rmse_z_m == pytest.approx(d, abs=1e-12)
    assert m.rmse_yaw_deg == pytest.approx(0, abs=1e-9)
    assert m.tracked_ratio == 1.0 and m.n_matched == 20


def test_per_axis_rotation_rmse_table4() -> None:
    t, T_ref = _square()
    a = np.radians(2.0)
    sign = np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0)
    # reference orientations level (R = I); estimates rolled by +-a about x with positions untouched: the
    # alignment is the identity and the roll error is a at every pose, pitch and yaw errors zero
    T_ref[:, :3, :3] = np.eye(3)
    T_est = T_ref.copy()
    T_est[:, :3, :3] = euler_to_matrix(sign * a, 0 * sign, 0 * sign)
    m = evaluate(t, T_est, t, T_ref)
    assert m.ate_rmse_m == pytest.approx(0, abs=1e-12)
    assert m.rmse_roll_deg == pytest.approx(2.0, abs=1e-9)
    assert m.rmse_pitch_deg == pytest.approx(0, abs=1e-9) and m.rmse_yaw_deg == pytest.approx(0, abs=1e-9)


def test_rpe_translation_and_rotation_rates() -> None:
    t = np.arange(0, 5.0001, 0.1)
    # reference: 1 m/s along x, no rotation; estimate: 1.1 m/s -> 0.1 m error per 1 s: 0.1 m/s
    T_ref = make_T(np.broadcast_to(np.eye(3), (t.size, 3, 3)), np.column_stack([t, 0 * t, 0 * t]))
    T_est = make_T(np.broadcast_to(np.eye(3), (t.size, 3, 3)), np.column_stack([1.1 * t, 0 * t, 0 * t]))
    tr, rot = rpe(t, T_est, T_ref, 1.0)
    assert tr == pytest.approx(0.1, abs=1e-9) and rot == pytest.approx(0.0, abs=1e-9)
    # estimate standing still but yawing 3 deg/s; reference standing still: 3 deg/s, 0 m/s
    T_ref = np.broadcast_to(np.eye(4), (t.size, 4, 4)).copy()
    T_est = make_T(euler_to_matrix(0 * t, 0 * t, np.radians(3.0) * t), np.zeros((t.size, 3)))
    tr, rot = rpe(t, T_est, T_ref, 1.0)
    assert tr == pytest.approx(0.0, abs=1e-9) and rot == pytest.approx(3.0, abs=1e-6)
    # shorter than delta: no pairs
    assert np.isnan(rpe(t[:5], T_est[:5], T_ref[:5], 1.0)[0])


def test_association_and_tracked_ratio(tmp_path: Path) -> None:
    t, T_ref = _square()
    keep = np.arange(0, t.size, 2)  # the estimator lost every other frame
    t_est = t[keep] + 0.005  # and stamps 5 ms late
    m = evaluate(t_est, T_ref[keep], t, T_ref, max_dt_s=0.02)
    assert m.n_matched == keep.size and m.tracked_ratio == 0.5
    assert m.ate_rmse_m == pytest.approx(0.0, abs=1e-12)
    assert tracked_ratio(0, 0) == 0.0
    with pytest.raises(InputError, match="match the reference"):
        evaluate(t + 10.0, T_ref, t, T_ref)


def test_tum_roundtrip_and_bad_rows(tmp_path: Path) -> None:
    t, T = _square()
    T = G @ T
    path = tmp_path / "traj.tum"
    write_tum(path, t, T)
    t2, T2 = read_tum(path)
    assert np.allclose(t2, t) and np.allclose(T2, T, atol=1e-8)
    path.write_text("# comment\n0 1 2 3 0 0 0 1\nbad row\n1 1 2 3 0 0 0 0\n2 nan 0 0 0 0 0 1\n")
    t3, T3 = read_tum(path)
    assert t3.tolist() == [0.0] and np.allclose(T3[0], make_T(np.eye(3), [1, 2, 3]))
    with pytest.raises(InputError, match="not found"):
        read_tum(tmp_path / "none.tum")


def test_ate_matches_evo_ape() -> None:
    evo_metrics = pytest.importorskip(
        "evo.core.metrics", reason="evo not installed (GPL; optional bench extra) - cross-check skipped"
    )
    from evo.core.trajectory import PoseTrajectory3D

    from skyscout.geometry import matrix_to_quat_wxyz

    rng = np.random.default_rng(3)
    n = 200
    t = np.arange(n) / 30.0
    T_ref = make_T(euler_to_matrix(*(np.cumsum(rng.normal(0, 0.02, (3, n)), axis=1))),
                   np.cumsum(rng.normal(0, 0.02, (n, 3)), axis=0))
    T_est = np.linalg.inv(G) @ T_ref
    T_est[:, :3, 3] += rng.normal(0, 0.03, (n, 3))
    ours = ate(T_est, T_ref)[0]

    def traj(T: np.ndarray) -> PoseTrajectory3D:
        return PoseTrajectory3D(positions_xyz=T[:, :3, 3], orientations_quat_wxyz=matrix_to_quat_wxyz(T[:, :3, :3]),
                                timestamps=t)

    ref, est = traj(T_ref), traj(T_est)
    est.align(ref, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    assert ours == pytest.approx(ape.get_statistic(evo_metrics.StatisticsType.rmse), abs=1e-6)



@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_ate_is_invariant_to_the_estimate_world_frame(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 30
    T_ref = make_T(euler_to_matrix(*rng.uniform(-1, 1, (3, n))), rng.normal(size=(n, 3)))
    T_est = T_ref.copy()
    T_est[:, :3, 3] += rng.normal(0, 0.05, (n, 3))
    G_rand = make_T(euler_to_matrix(*rng.uniform(-3, 3, 3)), rng.normal(0, 5, 3))
    a = ate(T_est, T_ref)[0]
    b = ate(G_rand @ T_est, T_ref)[0]
    assert b == pytest.approx(a, abs=1e-9)
    assert a <= ate(T_est, T_ref, align=False)[0] + 1e-12  # alignment never increases the error


def test_the_mission_log_gives_back_by_name_what_was_appended_and_nan_for_what_was_not() -> None:
    from skyscout.errors import InputError
    from skyscout.metrics.mission_log import MISSION_COLUMNS, MissionLog

    log = MissionLog()
    log.append(t=0.1, x_true=1.0, z_true=0.5)
    log.append(t=0.2, x_true=2.0, z_true=0.6, x_est=2.1, yaw_slam=0.3)
    assert len(log) == 2 and log.array().shape == (2, len(MISSION_COLUMNS))
    np.testing.assert_array_equal(log.column("x_true"), [1.0, 2.0])
    np.testing.assert_array_equal(log.column("t", "z_true"), [[0.1, 0.5], [0.2, 0.6]])
    assert np.isnan(log.column("x_est")[0]) and log.column("x_est")[1] == 2.1
    assert log.rows(["yaw_slam"]).shape == (2, 1)
    with pytest.raises(InputError, match="x_ture"):
        log.append(x_ture=1.0)
    with pytest.raises(InputError, match="speed"):
        log.column("speed")


def test_pose_rmse_over_the_log_gives_the_known_offsets_and_skips_the_ground_and_missing_poses() -> None:
    from skyscout.metrics.mission_log import MissionLog, pose_rmse

    log = MissionLog()
    assert pose_rmse(log) == ({"x": None, "y": None, "z": None}, {"roll": None, "pitch": None, "yaw": None})
    rng = np.random.default_rng(0)
    for k in range(50):
        x, y, yaw = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-np.pi, np.pi)
        sign = 1 if k % 2 else -1  # +-: the RMSE is the offset's size
        log.append(t=0.1 * k, x_true=x, y_true=y, z_true=1.0, yaw_true=yaw, roll_true=0.0, pitch_true=0.0,
                   x_est=x + sign * 0.03, y_est=y - 0.04, z_est=1.0, roll_est=np.radians(0.5), pitch_est=0.0,
                   yaw_est=yaw + np.radians(2.0))
    log.append(t=6.0, x_true=0.0, z_true=0.1, x_est=5.0)  # on the ground: not counted
    log.append(t=6.1, x_true=0.0, z_true=1.0)  # no fused pose yet: not counted
    rmse_cm, rmse_deg = pose_rmse(log)
    assert rmse_cm["x"] == pytest.approx(3.0) and rmse_cm["y"] == pytest.approx(4.0) and rmse_cm["z"] == 0.0
    assert rmse_deg["roll"] == pytest.approx(0.5) and rmse_deg["pitch"] == 0.0
    assert rmse_deg["yaw"] == pytest.approx(2.0)  # across the +-pi wrap too


def test_a_straight_short_path_is_aligned_on_its_poses_so_rotation_errors_mean_something() -> None:
    """A 1.5 m straight path: the positions leave the rotation about the line free, and aligning on them
    alone turned 1 mm of position noise into tens of degrees of 'roll error'. The estimate here is the
    truth seen from another frame (a rigid offset) with 1 mm noise: after alignment every error is ~0."""
    import math

    from skyscout.geometry import euler_to_matrix, make_T
    from skyscout.metrics.trajectory import evaluate

    rng = np.random.default_rng(4)
    n = 30
    t = np.arange(n) / 30.0
    yaw = 0.3 * np.sin(2 * t)
    T_ref = np.array([make_T(euler_to_matrix(0.02 * np.sin(5 * s), 0.0, y), np.array([1.5 * s / t[-1], 0.0, 1.0]))
                      for s, y in zip(t, yaw, strict=True)])
    offset = make_T(euler_to_matrix(0.1, -0.2, 1.0), np.array([2.0, -1.0, 0.5]))
    T_est = np.einsum("ij,njk->nik", offset, T_ref)
    T_est[:, :3, 3] += rng.normal(0.0, 0.001, (n, 3))
    m = evaluate(t, T_est, t, T_ref)
    assert m.alignment.startswith("poses") and "pin the rotation" in m.alignment
    assert m.ate_rmse_m < 0.005
    assert max(m.rmse_roll_deg, m.rmse_pitch_deg, m.rmse_yaw_deg) < 0.05
    # a path that does pin it (a 1.5 x 1 m L) keeps the position-only alignment
    T_ref[n // 2:, 1, 3] = np.linspace(0.0, 1.0, n - n // 2)
    T_est = np.einsum("ij,njk->nik", offset, T_ref)
    m = evaluate(t, T_est, t, T_ref)
    assert m.alignment == "positions" and m.ate_rmse_m < 1e-9 and m.rmse_yaw_deg < 1e-6
    assert math.isfinite(m.rmse_roll_deg)
