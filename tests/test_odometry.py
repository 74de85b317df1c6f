"""F2M RGB-D odometry (§4.1.1, Figure 13) on the real 7-Scenes redkitchen frames and on a synthetic scene."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from skyscout.geometry import euler_to_matrix, invert_T, make_T
from skyscout.messages import CameraIntrinsics, RgbdFrame
from skyscout.metrics.trajectory import evaluate
from skyscout.slam import OdometryConfig, RgbdOdometry
from skyscout.sources.tum import TumRgbdReader

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
KITCHEN = DATA / "7scenes-redkitchen"

# Measured on the first 100 frames (this machine, default OdometryConfig): ATE RMSE 0.86 cm, max 1.5 cm,
# every frame tracked; small configuration changes moved it between 0.8 and 1.0 cm. The bound leaves 2x
# head-room for platform differences in OpenCV's RANSAC sampling and is still well under ORB-SLAM3 RGB-D's
# 4.76 cm on the whole 1000 frames (shared/data/README.md).
ATE_BOUND_100_M = 0.02


@pytest.fixture(scope="module")
def kitchen() -> tuple[TumRgbdReader, list[RgbdFrame]]:
    if not (KITCHEN / "rgb.txt").is_file():
        pytest.skip(f"real data absent: {KITCHEN} (see shared/data/README.md)")
    reader = TumRgbdReader(KITCHEN, max_frames=100)
    return reader, list(reader)


def test_tracks_first_100_real_frames(kitchen: tuple[TumRgbdReader, list[RgbdFrame]]) -> None:
    reader, frames = kitchen
    odo = RgbdOdometry(OdometryConfig(), reader.intrinsics)
    t0 = time.perf_counter()
    results = [odo.update(f) for f in frames]
    elapsed = time.perf_counter() - t0
    assert all(r.pose is not None and not r.lost for r in results), [r.reason for r in results if r.lost]
    assert odo.reset_counter == 0
    assert min(r.inliers for r in results[1:]) >= OdometryConfig().min_inliers
    assert all(0.0 < r.quality <= 1.0 for r in results)
    t = np.array([r.t for r in results])
    T = np.array([r.pose for r in results])
    m = evaluate(t, T, reader.gt_times, reader.gt_poses, n_frames=len(frames))
    assert m.tracked_ratio == 1.0
    assert m.ate_rmse_m < ATE_BOUND_100_M, m
    # speed is a benchmark figure, not a test; only catch gross regressions (target >= 30 fps on one core)
    assert len(frames) / elapsed > 5.0


def _with(frame: RgbdFrame, **kw) -> RgbdFrame:
    fields = {"t": frame.t, "rgb": frame.rgb, "depth_m": frame.depth_m, "intrinsics": frame.intrinsics}
    fields.update(kw)
    return RgbdFrame(**fields)


@pytest.mark.parametrize("bad", ["black", "elsewhere"])
def test_lost_frame_yields_no_pose_then_recovers_against_the_kept_map(
        kitchen: tuple[TumRgbdReader, list[RgbdFrame]], bad: str) -> None:
    reader, frames = kitchen
    odo = RgbdOdometry(OdometryConfig(), reader.intrinsics)
    poses = [odo.update(f).pose for f in frames[:30]]
    assert all(p is not None for p in poses)
    if bad == "black":
        intruder = _with(frames[30], rgb=np.zeros_like(frames[30].rgb))
    else:  # a view from 20 s later in the sequence (another part of the kitchen), at this frame's time
        intruder = _with(reader.read_pair(*reader.pairs[600]), t=frames[30].t)
    lost = odo.update(intruder)
    assert lost.lost and lost.pose is None and lost.quality == 0.0
    assert lost.as_pose_estimate() is None
    assert lost.reset_counter == 0
    rec = odo.update(frames[31])
    # tracked against the map kept through the loss: no reset, and the motion 29 -> 31 is the true one
    assert not rec.lost and rec.pose is not None and not rec.reset and rec.reset_counter == 0
    assert odo.lost_frames == 1 and odo.recoveries == 1
    gt_rel = invert_T(reader.groundtruth(frames[29].t)) @ reader.groundtruth(frames[31].t)
    est_rel = invert_T(poses[29]) @ rec.pose
    assert np.linalg.norm(est_rel[:3, 3] - gt_rel[:3, 3]) < 0.01
    later = [odo.update(f) for f in frames[32:60]]
    assert all(r.pose is not None and r.reset_counter == 0 for r in later), [r.reason for r in later]


def test_a_featureless_first_frame_does_not_delay_the_initialisation(
        kitchen: tuple[TumRgbdReader, list[RgbdFrame]]) -> None:
    """The countdown is for a map that exists: before the first map, the next frame with features starts it."""
    reader, frames = kitchen
    odo = RgbdOdometry(OdometryConfig(), reader.intrinsics)
    first = odo.update(_with(frames[0], rgb=np.zeros_like(frames[0].rgb)))
    assert first.lost and first.pose is None
    second = odo.update(frames[1])
    assert not second.lost and second.reason == "initialised" and not second.reset and second.reset_counter == 0


@pytest.mark.parametrize("countdown", [0, 4])
def test_a_longer_loss_re_initialises_at_the_prediction_after_the_countdown(
        kitchen: tuple[TumRgbdReader, list[RgbdFrame]], countdown: int) -> None:
    """``reset_after_lost_frames`` black frames are tried against the kept map; the next one starts a new map
    at the constant-velocity prediction over the whole gap (0: at the frame after the loss)."""
    reader, frames = kitchen
    odo = RgbdOdometry(OdometryConfig(reset_after_lost_frames=countdown), reader.intrinsics)
    poses = [odo.update(f).pose for f in frames[:30]]
    black = [odo.update(_with(f, rgb=np.zeros_like(f.rgb))) for f in frames[30:31 + countdown]]
    assert all(r.lost and r.reset_counter == 0 for r in black)
    assert odo.lost_in_row == countdown + 1
    k = 31 + countdown
    rec = odo.update(frames[k])
    assert not rec.lost and rec.reset and rec.reset_counter == 1 and odo.lost_in_row == 0
    assert odo.lost_frames == countdown + 1 and odo.recoveries == 0
    gt_rel = invert_T(reader.groundtruth(frames[29].t)) @ reader.groundtruth(frames[k].t)
    est_rel = invert_T(poses[29]) @ rec.pose
    # closer than half the true motion (+5 mm): a prediction that stood still through the gap would fail
    assert np.linalg.norm(est_rel[:3, 3] - gt_rel[:3, 3]) < 0.5 * np.linalg.norm(gt_rel[:3, 3]) + 0.005
    later = [odo.update(f) for f in frames[k + 1:k + 20]]
    assert all(r.pose is not None and r.reset_counter == 1 for r in later), [r.reason for r in later]


# ---------------------------------------------------------------- synthetic (runs without the real data)
def _textured_wall(seed: int = 0, size: int = 2048) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((size, size), np.float32)
    for s in (4, 16, 64):
        noise = rng.random((size // s, size // s)).astype(np.float32)
        img += cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC) / 3
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def _render_wall(texture: np.ndarray, T_world_camera: np.ndarray, K: CameraIntrinsics, t: float,
                 wall_z: float = 3.0, wall_size_m: float = 8.0) -> RgbdFrame:
    """The plane z = wall_z (world) with ``texture`` over x, y in [-size/2, size/2]; exact depth."""
    u, v = np.meshgrid(np.arange(K.width, dtype=np.float64), np.arange(K.height, dtype=np.float64))
    rays_c = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1)
    R, p = T_world_camera[:3, :3], T_world_camera[:3, 3]
    rays_w = rays_c @ R.T
    s = (wall_z - p[2]) / rays_w[..., 2]  # ray parameter: depth along the optical axis is s (z_c of ray = 1)
    X = p + s[..., None] * rays_w
    px = ((X[..., 0] / wall_size_m + 0.5) * texture.shape[1]).astype(np.float32)
    py = ((X[..., 1] / wall_size_m + 0.5) * texture.shape[0]).astype(np.float32)
    gray = cv2.remap(texture, px, py, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    depth = np.where(s > 0, s, 0).astype(np.float32)
    return RgbdFrame(t=t, rgb=np.repeat(gray[..., None], 3, axis=2), depth_m=depth, intrinsics=K)


@pytest.mark.parametrize("bundle_adjustment", [False, True])
def test_synthetic_wall_trajectory_is_recovered(bundle_adjustment: bool) -> None:
    K = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    tex = _textured_wall()
    n = 40
    t = np.arange(n) / 30.0
    yaw = 0.15 * np.sin(t * 2.0)
    T_gt = make_T(euler_to_matrix(0.05 * np.sin(t * 3), 0.1 * np.sin(t * 1.5), yaw),
                  np.column_stack([1.5 * t, 0.1 * np.sin(4 * t), 0.3 * t]))
    odo = RgbdOdometry(OdometryConfig(bundle_adjustment=bundle_adjustment), K, initial_T_world_camera=T_gt[0])
    res = [odo.update(_render_wall(tex, T_gt[i], K, t[i])) for i in range(n)]
    assert all(r.pose is not None for r in res), [r.reason for r in res]
    T_est = np.array([r.pose for r in res])
    err = np.linalg.norm(T_est[:, :3, 3] - T_gt[:, :3, 3], axis=1)
    assert err.max() < 0.01  # exact depth and images: sub-centimetre without any alignment
    assert evaluate(t, T_est, t, T_gt).rmse_yaw_deg < 0.3
    assert sum(r.keyframe for r in res) >= 2  # the map was extended (and adjusted when enabled)


@pytest.mark.parametrize("gyro", [False, True])
@pytest.mark.parametrize("map_keyframes", [3, 30])
def test_map_points_live_for_map_keyframes_key_frames_unseen(map_keyframes: int, gyro: bool) -> None:
    """The feature map forgets a point only after ``map_keyframes`` key frames that did not see it
    (``map_keyframes_gyro`` when rates are given): the camera slides along a wall until its first view is out
    of sight, with a key frame every frame."""
    K = CameraIntrinsics(320, 240, 216.5, 216.5, 159.5, 119.5)
    tex = _textured_wall(size=2048)
    n = 24
    t = np.arange(n) / 15.0
    T_gt = make_T(euler_to_matrix(0 * t, 0 * t, 0 * t), np.column_stack([-3.0 + 3.0 * t, 0 * t, 0 * t]))
    other = 33 - map_keyframes  # the size that must not apply
    sizes = ({"map_keyframes_gyro": map_keyframes, "map_max_points_gyro": 20000, "map_keyframes": other} if gyro
             else {"map_keyframes": map_keyframes, "map_max_points": 20000, "map_keyframes_gyro": other})
    odo = RgbdOdometry(OdometryConfig(keyframe_min_inliers=400, keyframe_ratio=1.0, **sizes), K,
                       initial_T_world_camera=T_gt[0])
    ts, w = _gyro_of(T_gt, t)
    j = 0
    res = []
    for i in range(n):
        while gyro and j < len(ts) and ts[j] <= t[i] + 1e-12:
            odo.add_gyro(ts[j], w[j])
            j += 1
        res.append(odo.update(_render_wall(tex, T_gt[i], K, t[i], wall_size_m=16.0)))
    assert odo.gyro_given == gyro
    assert all(r.pose is not None for r in res), [r.reason for r in res]
    n_kf = sum(r.keyframe for r in res)
    assert 3 < n_kf < 30  # so the two sizes land on the two sides of it
    first = res[0].map_points  # the first key frame's points: ids 0 .. first - 1
    kept = int((odo.map.ids < first).sum())
    if map_keyframes > n_kf:
        assert kept > 0  # seen in the first frames, then within the last map_keyframes key frames
    else:
        assert kept == 0 and n_kf > map_keyframes


def test_config_refuses_unknown_and_out_of_range_keys() -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        OdometryConfig(max_featurez=100)
    with pytest.raises(ValidationError):
        OdometryConfig(min_inliers=2)


def test_depth_noise_models_give_the_documented_sigmas() -> None:
    """The depth residuals are scaled by the sensor's noise: Kinect (Nguyen et al. 2012) or active stereo."""
    from skyscout.slam.pnp import depth_sigma_m

    K = CameraIntrinsics(width=640, height=480, fx=433.0, fy=433.0, cx=320.0, cy=240.0)
    z = np.array([0.4, 1.0, 4.0])
    np.testing.assert_allclose(depth_sigma_m(z, K, OdometryConfig()), 1.2e-3 + 1.9e-3 * (z - 0.4) ** 2)
    stereo = depth_sigma_m(z, K, OdometryConfig(depth_noise="stereo"))
    np.testing.assert_allclose(stereo, np.maximum(z**2 * 0.08 / (433.0 * 0.05), 1e-3))
    assert stereo[2] == pytest.approx(0.0591, abs=1e-4)  # D435 at 4 m: 5.9 cm, 2.3x the Kinect's 2.6 cm
    with pytest.raises(ValueError):
        OdometryConfig(depth_noise="sonar")


# ---------------------------------------------------------------- gyro aiding
def _gyro_of(T_gt: np.ndarray, t: np.ndarray, rate_hz: float = 200.0) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame rates (M, 3) at ``rate_hz`` whose zero-order hold reproduces the rotations of ``T_gt``."""
    from skyscout.geometry import so3_log

    ts = np.arange(t[0] + 1.0 / rate_hz, t[-1] + 1e-9, 1.0 / rate_hz)
    # rotation interpolated between frames (constant rate per frame interval), as the body rotated
    idx = np.clip(np.searchsorted(t, ts) - 1, 0, len(t) - 2)
    w = np.array([so3_log(T_gt[i, :3, :3].T @ T_gt[i + 1, :3, :3]) / (t[i + 1] - t[i]) for i in idx])
    return ts, w


def test_gyro_integrator_reproduces_a_known_rotation_and_refuses_gaps_and_bad_samples() -> None:
    from skyscout.geometry import so3_exp, so3_log
    from skyscout.slam.gyro import GyroIntegrator

    g = GyroIntegrator(max_gap_s=0.05)
    w = np.array([0.3, -0.2, 1.1])
    for k in range(1, 201):  # 200 Hz for 1 s
        g.add(k / 200.0, w)
    R = g.rotation(0.1234, 0.5678)  # not on sample times: the zero-order hold is exact for a constant rate
    np.testing.assert_allclose(R, so3_exp(w * (0.5678 - 0.1234)), atol=1e-12)
    np.testing.assert_allclose(so3_log(R), w * 0.4444, atol=1e-12)
    g.bias = np.array([0.3, -0.2, 0.1])
    np.testing.assert_allclose(so3_log(g.rotation(0.2, 0.7)), [0.0, 0.0, 0.5], atol=1e-12)
    assert g.rotation(0.9, 1.2) is None  # past the last sample by more than the gap
    g.add(1.2, w)  # a 0.2 s hole
    assert g.rotation(0.9, 1.2) is None
    n = len(g)
    g.add(1.3, np.array([np.nan, 0.0, 0.0]))
    g.add(1.1, w)  # before the last one
    g.add(1.4, np.zeros(2))
    assert len(g) == n and g.skipped == 3
    g.drop_before(0.5)
    assert g.rotation(0.4, 0.6) is None and g.rotation(0.5, 0.6) is not None  # kept what [0.5, ...] needs


def test_gyro_prior_follows_true_rates_and_learns_a_bias_with_the_right_sign() -> None:
    K = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    tex = _textured_wall()
    n = 60
    t = np.arange(n) / 30.0
    yaw = 0.4 * np.sin(t * 3.0)  # fast: up to 69 deg/s
    T_gt = make_T(euler_to_matrix(0.05 * np.sin(t * 3), 0.1 * np.sin(t * 1.5), yaw),
                  np.column_stack([1.0 * t, 0.1 * np.sin(4 * t), 0.2 * t]))
    ts, w = _gyro_of(T_gt, t)
    bias = np.array([0.0, 0.0, 0.02])  # rad/s about the optical axis
    out = {}
    for name, b, gain in (("true", np.zeros(3), 0.002), ("biased", bias, 0.05)):
        odo = RgbdOdometry(OdometryConfig(gyro_bias_gain=gain), K, initial_T_world_camera=T_gt[0])
        j = 0
        res = []
        for i in range(n):
            while j < len(ts) and ts[j] <= t[i] + 1e-12:
                odo.add_gyro(ts[j], w[j] + b)
                j += 1
            res.append(odo.update(_render_wall(tex, T_gt[i], K, t[i])))
        assert all(r.pose is not None for r in res), [r.reason for r in res]
        assert odo.gyro_frames == n - 1  # every frame after the first used the prior
        T_est = np.array([r.pose for r in res])
        out[name] = (evaluate(t, T_est, t, T_gt), odo.gyro.bias.copy(),
                     np.linalg.norm(T_est[:, :3, 3] - T_gt[:, :3, 3], axis=1).max())
    m_true, b_true, e_true = out["true"]
    assert e_true < 0.01 and m_true.rmse_yaw_deg < 0.3
    assert np.all(np.abs(b_true) < 0.005)  # true rates: no bias learnt
    m_b, b_est, e_b = out["biased"]
    assert b_est[2] > 0.5 * bias[2] and abs(b_est[2]) < 2 * bias[2]  # learnt, with the right sign
    assert e_b < 0.02 and m_b.rmse_yaw_deg < 0.5  # the images kept the biased gyro from turning the pose


@pytest.mark.parametrize("gap", [4, 8])
def test_through_a_loss_in_a_fast_turn_the_gyro_keeps_the_rotation(gap: int) -> None:
    """Black frames in a turn that speeds up: the gyro carries the rotation over the gap, so the frame after
    it is tracked against the kept map (gap = the countdown of 4) or re-initialised with the right rotation
    (gap 8 > 4). Without the gyro the constant-velocity rotation misses the turn's acceleration."""
    from skyscout.geometry import so3_log

    K = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    tex = _textured_wall()
    n = 20 + gap + 8
    t = np.arange(n) / 30.0
    # a turn about the camera's vertical axis (world y, facing the wall) at a rate rising 0 -> 1.2 rad/s:
    # the velocity before the loss is far from the motion in it
    T_gt = make_T(euler_to_matrix(np.zeros(n), 0.6 * t**2, np.zeros(n)), np.column_stack([0.5 * t, 0 * t, 0 * t]))
    ts, w = _gyro_of(T_gt, t)
    rot_err = {}
    for aiding in (True, False):
        odo = RgbdOdometry(OdometryConfig(gyro_aiding=aiding, reset_after_lost_frames=4), K,
                           initial_T_world_camera=T_gt[0])
        j = 0
        res = []
        for i in range(n):
            while j < len(ts) and ts[j] <= t[i] + 1e-12:
                odo.add_gyro(ts[j], w[j])
                j += 1
            frame = _render_wall(tex, T_gt[i], K, t[i])
            if 20 <= i < 20 + gap:
                frame = _with(frame, rgb=np.zeros_like(frame.rgb))
            res.append(odo.update(frame))
        after = res[20 + gap]
        assert after.pose is not None
        assert after.reset == (gap > 4)  # within the countdown: the kept map, no reset
        rot_err[aiding] = np.degrees(np.linalg.norm(so3_log(T_gt[20 + gap, :3, :3].T @ after.pose[:3, :3])))
        if aiding:
            assert all(r.pose is not None for r in res[20 + gap:]), [r.reason for r in res[20 + gap:]]
            assert np.linalg.norm(after.pose[:3, 3] - T_gt[20 + gap, :3, 3]) < 0.03
    assert rot_err[True] < 0.3, rot_err
    if gap > 4:  # re-initialised at the prediction: the gyro's rotation against constant velocity's
        assert rot_err[False] > 5 * max(rot_err[True], 0.1), rot_err
