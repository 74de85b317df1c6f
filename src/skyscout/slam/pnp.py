"""Motion estimation shared by the odometry and loop-closure verification (§4.1.1 step 5, §4.1.3).

PnP RANSAC (OpenCV) of map points against image features, Levenberg-Marquardt on the inliers, inliers
re-counted over all matches, then a Gauss-Newton step that adds each inlier's measured depth.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from skyscout.geometry import invert_T, make_T
from skyscout.messages import CameraIntrinsics
from skyscout.slam.config import OdometryConfig

log = logging.getLogger(__name__)

PNP_FLAGS = {"iterative": cv2.SOLVEPNP_ITERATIVE, "ap3p": cv2.SOLVEPNP_AP3P, "epnp": cv2.SOLVEPNP_EPNP,
             "sqpnp": cv2.SOLVEPNP_SQPNP}


@dataclass(frozen=True)
class PnpResult:
    """``T_world_camera`` (4, 4) or None on failure; ``inliers`` (I,) indices into the matches."""

    T_world_camera: np.ndarray | None
    inliers: np.ndarray
    # with a rotation prior: the rotation the image measurements alone pull to (one Gauss-Newton step from
    # the final pose without the prior), R_world_camera (3, 3); None without a prior
    R_vision_world_camera: np.ndarray | None = None


def rvec_tvec(T_camera_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rvec, _ = cv2.Rodrigues(T_camera_world[:3, :3])
    return rvec.reshape(3, 1), T_camera_world[:3, 3].reshape(3, 1).copy()


def T_from_rt(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    return make_T(R, np.asarray(tvec, dtype=np.float64).reshape(3))


def rotation_deg(R: np.ndarray) -> float:
    """Rotation angle of a (3, 3) rotation matrix, degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def estimate_pose(
    points_world: np.ndarray,
    uv: np.ndarray,
    depth_m: np.ndarray,
    K: CameraIntrinsics,
    config: OdometryConfig,
    T_guess_world_camera: np.ndarray | None = None,
    R_prior_world_camera: np.ndarray | None = None,
    prior_sigma_rad: float = 0.0,
) -> PnpResult:
    """Pose of a camera that sees ``points_world`` (M, 3) at pixels ``uv`` (M, 2) with depth ``depth_m`` (M,).

    ``T_guess_world_camera`` seeds RANSAC (the motion prediction); None = no guess. ``R_prior_world_camera``
    (3, 3), e.g. the gyro's, enters the final RGB-D refinement as a rotation prior of ``prior_sigma_rad``
    (in the units where one pixel of reprojection error has sigma 1).
    """
    c = config
    obj = np.ascontiguousarray(points_world, dtype=np.float64)
    img = np.ascontiguousarray(uv, dtype=np.float64)
    none = PnpResult(None, np.zeros(0, int))
    if obj.shape[0] < 4:
        return none
    Km = K.K
    guess = T_guess_world_camera is not None
    if T_guess_world_camera is not None:
        rvec, tvec = rvec_tvec(invert_T(T_guess_world_camera))
    else:
        rvec, tvec = np.zeros((3, 1)), np.zeros((3, 1))
    try:
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            obj, img, Km, None, rvec, tvec, useExtrinsicGuess=guess, iterationsCount=c.pnp_iterations,
            reprojectionError=c.pnp_reproj_error_px, confidence=c.pnp_confidence, flags=PNP_FLAGS[c.pnp_solver])
    except cv2.error as exc:
        log.debug("PnP failed: %s", exc)
        return none
    if not ok or inl is None or len(inl) < 4:
        return none
    inl = inl.reshape(-1)
    if c.refine_lm:
        rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], Km, None, rvec, tvec)  # type: ignore[index]  # int indices
    # re-count inliers with the refined pose over all matches
    proj, _ = cv2.projectPoints(obj, rvec, tvec, Km, None)
    err = np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)
    T_cw = T_from_rt(rvec, tvec)
    z = obj @ T_cw[:3, :3].T + T_cw[:3, 3]
    inl = np.flatnonzero((err < c.pnp_reproj_error_px) & (z[:, 2] > 0))
    if c.refine_lm and inl.size >= 6:
        rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], Km, None, rvec, tvec)
        T_cw = T_from_rt(rvec, tvec)
    R_vision = None
    if c.refine_depth_weight > 0 and inl.size >= 6:
        prior = None if R_prior_world_camera is None or not prior_sigma_rad > 0 else (
            np.asarray(R_prior_world_camera, float).T, float(prior_sigma_rad))
        T_cw, R_vision_cw = refine_rgbd(T_cw, obj[inl], img[inl], np.asarray(depth_m, float)[inl], K, c,
                                        rotation_prior=prior)
        R_vision = None if R_vision_cw is None else R_vision_cw.T
    return PnpResult(invert_T(T_cw), inl, R_vision)


def depth_sigma_m(z_m: np.ndarray, K: CameraIntrinsics, config: OdometryConfig) -> np.ndarray:
    """(n,) depth noise sigma, m, of depths ``z_m`` (n,) under ``config.depth_noise`` ("kinect": Nguyen et
    al. 2012; "stereo": z^2 * subpixel / (f_y * baseline), floored at 1 mm)."""
    z = np.asarray(z_m, dtype=np.float64)
    if config.depth_noise == "stereo":
        return np.maximum(z**2 * config.stereo_subpixel / (K.fy * config.stereo_baseline_m), 1e-3)
    return 1.2e-3 + 1.9e-3 * (z - 0.4) ** 2  # type: ignore[no-any-return]


def refine_rgbd(T_cw: np.ndarray, Pw: np.ndarray, uv: np.ndarray, z_obs: np.ndarray, K: CameraIntrinsics,
                config: OdometryConfig, iterations: int = 5,
                rotation_prior: tuple[np.ndarray, float] | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Gauss-Newton on the pose T_camera_world with reprojection (px) and depth residuals.

    Pw (n, 3) map points, uv (n, 2) their pixels, z_obs (n,) the frame's measured depth; the depth residual
    is divided by the depth noise sigma(z) (``depth_sigma_m``) and weighted ``refine_depth_weight``;
    Huber weights at ``ba_huber_px``; left perturbation T <- Exp(delta) T, delta = (omega, v).
    ``rotation_prior`` = (R_camera_world (3, 3), sigma): adds the residual log(R R_prior^T) / sigma.
    Returns the refined T_camera_world and, with a prior, the rotation R_camera_world one Gauss-Newton
    step of the image terms alone would reach from it (what the images say; None without a prior).
    """
    c = config
    R_prior, sigma_prior = rotation_prior if rotation_prior is not None else (None, 0.0)
    R_vision = None
    w_d = c.refine_depth_weight / depth_sigma_m(z_obs, K, c)
    fx, fy = K.fx, K.fy
    for _ in range(iterations):
        Pc = Pw @ T_cw[:3, :3].T + T_cw[:3, 3]
        X, Y, Z = Pc[:, 0], Pc[:, 1], np.maximum(Pc[:, 2], 1e-6)
        r = np.column_stack([fx * X / Z + K.cx - uv[:, 0], fy * Y / Z + K.cy - uv[:, 1], (Z - z_obs) * w_d])
        A = np.zeros((Pc.shape[0], 3, 3))
        A[:, 0, 0] = fx / Z
        A[:, 0, 2] = -fx * X / Z**2
        A[:, 1, 1] = fy / Z
        A[:, 1, 2] = -fy * Y / Z**2
        A[:, 2, 2] = w_d
        S = np.zeros((Pc.shape[0], 3, 6))  # d Pc / d delta = [-[Pc]x, I]
        S[:, 0, 1], S[:, 0, 2] = Z, -Y
        S[:, 1, 0], S[:, 1, 2] = -Z, X
        S[:, 2, 0], S[:, 2, 1] = Y, -X
        S[:, :, 3:] = np.eye(3)
        J = (A @ S).reshape(-1, 6)
        rr = r.ravel()
        a = np.abs(rr)
        w = np.where(a <= c.ba_huber_px, 1.0, c.ba_huber_px / np.maximum(a, 1e-12))
        H = J.T @ (J * w[:, None])
        g = J.T @ (w * rr)
        try:
            if R_prior is not None:
                d_img = -np.linalg.solve(H + 1e-9 * np.eye(6), g)  # the images alone, from this pose
                dR_img, _ = cv2.Rodrigues(d_img[:3].reshape(3, 1))
                R_vision = dR_img @ T_cw[:3, :3]
                # rotation prior: r = log(R R_prior^T) / sigma, d r / d omega ~ I / sigma (left perturbation)
                r_rot, _ = cv2.Rodrigues(T_cw[:3, :3] @ R_prior.T)
                H[:3, :3] += np.eye(3) / sigma_prior**2
                g[:3] += r_rot.reshape(3) / sigma_prior**2
            delta = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
        except np.linalg.LinAlgError:
            break
        dR, _ = cv2.Rodrigues(delta[:3].reshape(3, 1))
        T_cw = make_T(dR, delta[3:]) @ T_cw
        if np.linalg.norm(delta) < 1e-8:
            break
    return T_cw, R_vision
