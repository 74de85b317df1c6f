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
def test_lost_frame_yields_no_pose_then_recovers(kitchen: tuple[TumRgbdReader, list[RgbdFrame]], bad: str) -> None:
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
    assert not rec.lost and rec.pose is not None and rec.reset and rec.reset_counter == 1
    assert rec.as_pose_estimate().reset_counter == 1
    # re-initialised at the constant-velocity prediction: the motion 29 -> 31 is close to the true one
    gt_rel = invert_T(reader.groundtruth(frames[29].t)) @ reader.groundtruth(frames[31].t)
    est_rel = invert_T(poses[29]) @ rec.pose
    assert np.linalg.norm(est_rel[:3, 3] - gt_rel[:3, 3]) < 0.03
    later = [odo.update(f) for f in frames[32:60]]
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
