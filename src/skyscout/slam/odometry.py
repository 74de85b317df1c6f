"""RGB-D Frame-to-Map (F2M) visual odometry after RTAB-Map's odometry.

Dissertation "UAV Navigation in GNSS-denied Environments" §4.1.1, Figure 13 (RTAB-Map F2M odometry):

1. feature detection - GFTT corners where the depth is valid (``_extract``);
2. feature description - ORB descriptors of those corners, each lifted to 3-D with its depth;
3. motion prediction - constant velocity, the rotation from the gyro when IMU rates are given (``add_gyro``,
   ``slam/gyro.py``; then also a rotation prior in step 5); the feature map is projected into the new image
   (``_project``);
4. feature matching - descriptors matched against the *feature map* (3-D points + descriptors from the
   last key frames) within a window around each projected point (``_match``);
5. motion estimation - PnP RANSAC against the map, then Levenberg-Marquardt refinement (``_estimate``);
6. local bundle adjustment - poses of the map's key frames and the map points (``_bundle_adjust``; off by
   default: it did not improve the ATE on redkitchen, docs/odometry.md);
7. pose update / key frame + feature-map update when the inliers fall below a threshold
   (``_add_keyframe``): unmatched features are added, matched ones keep their (refined) positions.

Frames: poses are ``T_world_camera`` (4, 4), camera optical (x right, y down, z forward); the world is the
first frame's camera unless ``initial_T_world_camera`` is given. A lost frame never yields a pose. The
feature map is kept through a loss: the next ``reset_after_lost_frames`` frames are tracked against it at the
prediction from the last tracked frame; only when they all fail is the map re-initialised at the prediction
(``reset_counter`` += 1).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from skyscout.geometry import invert_T, make_T, so3_exp, so3_log
from skyscout.messages import CameraIntrinsics, PoseEstimate, RgbdFrame
from skyscout.slam.config import OdometryConfig
from skyscout.slam.features import FeatureExtractor, Features, hamming
from skyscout.slam.gyro import GyroIntegrator
from skyscout.slam.pnp import depth_sigma_m, estimate_pose, rotation_deg, rvec_tvec

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class OdometryResult:
    """The outcome of one ``RgbdOdometry.update``.

    ``pose``: T_world_camera (4, 4) or None when lost; ``quality``: inlier ratio in [0, 1] (0 when lost);
    ``inliers``/``matches``/``features``: counts; ``keyframe``: a key frame was added; ``reset``: this frame
    re-initialised the map (``reset_counter`` incremented).
    """

    t: float
    pose: np.ndarray | None
    lost: bool
    quality: float
    inliers: int
    matches: int
    features: int
    reset_counter: int
    keyframe: bool = False
    reset: bool = False
    map_points: int = 0
    reason: str = ""

    def as_pose_estimate(self) -> PoseEstimate | None:
        """A ``PoseEstimate`` of the camera (T_world_camera as T_world_body), None when lost."""
        if self.pose is None:
            return None
        return PoseEstimate(t=self.t, T_world_body=self.pose, quality=self.quality, reset_counter=self.reset_counter)


@dataclass
class _Keyframe:
    kf_id: int
    T_world_camera: np.ndarray
    point_ids: np.ndarray  # (K,) ids of map points observed
    uv: np.ndarray  # (K, 2) their pixels in this key frame
    z: np.ndarray  # (K,) their measured depth in this key frame, m


@dataclass
class _Map:
    """The feature map: 3-D points (world) with descriptors; ids ascending."""

    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    xyz_w: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    desc: np.ndarray = field(default_factory=lambda: np.zeros((0, 32), np.uint8))
    last_kf: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # last key frame that saw it
    n_obs: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # key frames that measured it

    def __len__(self) -> int:
        return int(self.ids.size)

    def keep(self, mask: np.ndarray) -> None:
        self.ids, self.xyz_w, self.desc, self.last_kf, self.n_obs = (
            self.ids[mask],
            self.xyz_w[mask],
            self.desc[mask],
            self.last_kf[mask],
            self.n_obs[mask],
        )

    def rows(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row indices of ``ids`` and a mask of which ids are still in the map."""
        if self.ids.size == 0:
            return np.zeros(ids.size, np.int64), np.zeros(ids.size, bool)
        r = np.clip(np.searchsorted(self.ids, ids), 0, self.ids.size - 1)
        return r, self.ids[r] == ids


class RgbdOdometry:
    """Frame-to-Map RGB-D odometry (§4.1.1, Figure 13). ``update(frame)`` -> ``OdometryResult``."""

    def __init__(
        self,
        config: OdometryConfig | None = None,
        intrinsics: CameraIntrinsics | None = None,
        initial_T_world_camera: np.ndarray | None = None,
    ) -> None:
        self.config = config or OdometryConfig()
        self.intrinsics = intrinsics
        self._T0 = np.eye(4) if initial_T_world_camera is None else np.asarray(initial_T_world_camera, float)
        self._extractor = FeatureExtractor(self.config)
        self.reset_counter = 0
        self.map = _Map()
        self.keyframes: list[_Keyframe] = []
        self._next_point_id = 0
        self._next_kf_id = 0
        self._T_last: np.ndarray | None = None  # last tracked pose
        self._velocity = np.eye(4)  # T_last_prev^-1 T_last, camera frame, over _velocity_dt_s
        self._velocity_dt_s: float | None = None
        self._lost = False
        self.lost_in_row = 0  # frames lost since the last tracked one
        self.lost_frames = 0  # all lost frames
        self.recoveries = 0  # losses ended against the kept map (no reset)
        self._initialised = False
        self.frames = 0
        self.last_features: Features | None = None
        self.gyro = GyroIntegrator(self.config.gyro_max_gap_s)
        self._t_last: float | None = None  # time of the last tracked frame
        self.gyro_frames = 0  # frames tracked with the gyro's rotation prior
        self._gyro_given = False

    # ------------------------------------------------------------------ public
    @property
    def lost(self) -> bool:
        return self._lost

    def start_at(self, T_world_camera: np.ndarray) -> None:
        """Set the pose of the first frame (before any frame was given), e.g. a known take-off pose."""
        if self.frames:
            raise RuntimeError("start_at() must be called before the first frame")
        self._T0 = np.asarray(T_world_camera, dtype=np.float64).copy()

    @property
    def gyro_given(self) -> bool:
        """Rates have been given (``add_gyro``) and gyro aiding is on: the map keeps the ``*_gyro`` sizes."""
        return self.config.gyro_aiding and self._gyro_given

    def add_gyro(self, t: float, omega_camera_rad_s: np.ndarray) -> None:
        """One gyro sample (3,) rad/s rotated into the camera frame (R_camera_body @ gyro), in time order."""
        self._gyro_given = True
        self.gyro.add(t, omega_camera_rad_s)

    def predict(self, t: float | None = None) -> np.ndarray:
        """T_world_camera (4, 4) at ``t`` (default: one frame after the last tracked one)."""
        return self._prediction(t)[0]

    def _prediction(self, t: float | None) -> tuple[np.ndarray, bool]:
        """§4.1.1 step 3: the constant velocity over the time since the last tracked frame, the rotation
        from the gyro when its rates cover that time; (T_world_camera, gyro used)."""
        if self._T_last is None:
            return self._T0.copy(), False
        V = self._velocity
        if t is not None and self._velocity_dt_s and self._t_last is not None:
            s = (t - self._t_last) / self._velocity_dt_s  # frames elapsed, fractional (losses, jitter)
            if abs(s - 1.0) > 1e-6:
                V = make_T(so3_exp(s * so3_log(V[:3, :3])), s * V[:3, 3])
        T = self._T_last @ V
        if t is None or not self.config.gyro_aiding or self._t_last is None or not len(self.gyro):
            return T, False
        dR = self.gyro.rotation(self._t_last, t)
        if dR is None:
            return T, False
        T[:3, :3] = self._T_last[:3, :3] @ dR  # the gyro's rotation, constant-velocity translation
        return T, True

    def update(self, frame: RgbdFrame) -> OdometryResult:
        """Track one frame against the feature map. Never raises on bad image content."""
        try:
            return self._update(frame)
        finally:  # rates before the last tracked frame are no longer needed (a lost frame keeps them)
            self.gyro.drop_before(frame.t if self._t_last is None else min(frame.t, self._t_last))

    def _update(self, frame: RgbdFrame) -> OdometryResult:
        self.frames += 1
        K = self.intrinsics or frame.intrinsics
        feats = self._extractor.extract(frame, K)
        self.last_features = feats  # the frame's features (camera frame), reused by the SLAM back end
        n = feats.uv.shape[0]
        if self._initialised and self._lost and self.lost_in_row <= self.config.reset_after_lost_frames:
            return self._track(frame.t, feats, K)  # after a loss: first try the kept map at the prediction
        if not self._initialised or self._lost:
            if n < self.config.min_inliers:
                return self._lose(frame.t, n, 0, 0, "too few features to initialise")
            reset = self._initialised  # re-initialisation after a loss
            T = self.predict(frame.t if reset else None)
            if reset:
                self.reset_counter += 1
                log.info("t=%.3f re-initialised after loss at the prediction (reset %d)", frame.t, self.reset_counter)
            self.map = _Map()
            self.keyframes = []
            self._add_keyframe(T, feats, np.zeros(0, int), np.zeros(0, int))
            self._T_last = T
            self._t_last = frame.t
            if not reset:
                self._velocity, self._velocity_dt_s = np.eye(4), None
            self._initialised, self._lost, self.lost_in_row = True, False, 0  # a reset keeps the velocity
            return OdometryResult(frame.t, T.copy(), False, 1.0, n, 0, n, self.reset_counter, True, reset,
                                  len(self.map), "initialised")
        return self._track(frame.t, feats, K)

    # ------------------------------------------------------------------ steps
    def _project(self, T_world_camera: np.ndarray, K: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Map rows visible from the pose and their predicted pixels (V, 2)."""
        T_cw = invert_T(T_world_camera)
        P = self.map.xyz_w @ T_cw[:3, :3].T + T_cw[:3, 3]
        z = P[:, 2]
        front = z > 0.05
        u = K.fx * P[:, 0] / np.where(front, z, 1.0) + K.cx
        v = K.fy * P[:, 1] / np.where(front, z, 1.0) + K.cy
        vis = front & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
        rows = np.flatnonzero(vis)
        return rows, np.column_stack([u[rows], v[rows]])

    def _match(self, feats: Features, rows: np.ndarray, uv_map: np.ndarray, radius: float
               ) -> tuple[np.ndarray, np.ndarray]:
        """Window-restricted descriptor matching: (K,) feature indices and (K,) map rows, one-to-one."""
        if rows.size == 0 or feats.uv.shape[0] == 0:
            return np.zeros(0, int), np.zeros(0, int)
        c = self.config
        pairs = cKDTree(feats.uv).sparse_distance_matrix(cKDTree(uv_map), radius, output_type="ndarray")
        if pairs.size == 0:
            return np.zeros(0, int), np.zeros(0, int)
        fi = pairs["i"].astype(np.int64)
        mj = pairs["j"].astype(np.int64)
        ham = hamming(feats.desc[fi], self.map.desc[rows][mj])
        # best and second best per feature
        order = np.lexsort((ham, fi))
        fi, mj, ham = fi[order], mj[order], ham[order]
        first = np.concatenate([[True], fi[1:] != fi[:-1]])
        idx_first = np.flatnonzero(first)
        second_ham = np.full(idx_first.size, 1 << 20)
        has_second = np.zeros(idx_first.size, bool)
        nxt = idx_first + 1
        in_range = nxt < fi.size
        same = np.zeros(idx_first.size, bool)
        same[in_range] = fi[nxt[in_range]] == fi[idx_first[in_range]]
        has_second[same] = True
        second_ham[same] = ham[nxt[same]]
        best_f, best_m, best_h = fi[idx_first], mj[idx_first], ham[idx_first]
        keep = (best_h <= c.max_hamming) & (~has_second | (best_h < c.ratio_test * second_ham))
        best_f, best_m, best_h = best_f[keep], best_m[keep], best_h[keep]
        # one feature per map point: keep the lowest distance
        order = np.lexsort((best_h, best_m))
        best_f, best_m = best_f[order], best_m[order]
        uniq = np.concatenate([[True], best_m[1:] != best_m[:-1]]) if best_m.size else np.zeros(0, bool)
        return best_f[uniq], rows[best_m[uniq]]

    def _track(self, t: float, feats: Features, K: CameraIntrinsics) -> OdometryResult:
        c = self.config
        n = feats.uv.shape[0]
        if n < c.min_inliers:
            return self._lose(t, n, 0, 0, f"{n} features")
        T_pred, gyro_used = self._prediction(t)  # §4.1.1 step 3, with the gyro's rotation when it has rates
        rows, uv_map = self._project(T_pred, K)
        fi, mrows = self._match(feats, rows, uv_map, c.window_px)
        if fi.size < max(c.min_inliers, int(0.5 * c.keyframe_min_inliers)):
            fi2, mrows2 = self._match(feats, rows, uv_map, c.wide_window_px)
            if fi2.size > fi.size:
                fi, mrows = fi2, mrows2
        if fi.size < c.min_inliers:
            return self._lose(t, n, fi.size, 0, f"{fi.size} matches")
        prior = np.radians(c.gyro_prior_sigma_deg) if gyro_used else 0.0
        est = estimate_pose(self.map.xyz_w[mrows], feats.uv[fi], feats.xyz_c[fi, 2], K, c, T_pred,
                            T_pred[:3, :3] if gyro_used else None, prior)
        T, inl = est.T_world_camera, est.inliers
        ratio = inl.size / max(fi.size, 1)
        if T is None or inl.size < c.min_inliers or ratio < c.min_inlier_ratio:
            return self._lose(t, n, fi.size, inl.size, f"{inl.size} inliers of {fi.size}")
        D = invert_T(T_pred) @ T
        if np.linalg.norm(D[:3, 3]) > c.max_translation_m or rotation_deg(D[:3, :3]) > c.max_rotation_deg:
            return self._lose(t, n, fi.size, inl.size, "jump from the prediction")
        fi_in, mrows_in = fi[inl], mrows[inl]
        keyframe = inl.size < c.keyframe_min_inliers or inl.size < c.keyframe_ratio * n
        if keyframe:
            if c.bundle_adjustment and len(self.keyframes) >= 1:
                T = self._bundle_adjust(T, feats.uv[fi_in], feats.xyz_c[fi_in, 2], mrows_in, K)
            self._add_keyframe(T, feats, fi_in, mrows_in)
        assert self._T_last is not None and self._t_last is not None  # tracking: initialised
        if est.R_vision_world_camera is not None:
            self.gyro_frames += 1
            # bias: what the images alone say against the gyro's prediction, integrated slowly
            innovation = so3_log(T_pred[:3, :3].T @ est.R_vision_world_camera)
            self.gyro.bias = np.clip(self.gyro.bias - c.gyro_bias_gain * innovation / max(t - self._t_last, 1e-3),
                                     -0.2, 0.2)
        self._velocity, self._velocity_dt_s = invert_T(self._T_last) @ T, t - self._t_last
        if self._lost:
            self.recoveries += 1
            log.info("t=%.3f tracking recovered against the kept map after %d lost frames", t, self.lost_in_row)
        self._T_last = T
        self._t_last = t
        self._lost, self.lost_in_row = False, 0
        return OdometryResult(t, T.copy(), False, float(ratio), int(inl.size), int(fi.size), n, self.reset_counter,
                              keyframe, False, len(self.map))

    def _lose(self, t: float, n: int, matches: int, inliers: int, reason: str) -> OdometryResult:
        """Lost: no pose. The last tracked pose stays; the prediction runs on from it by the elapsed time."""
        if not self._lost:
            log.warning("t=%.3f tracking lost: %s", t, reason)
        self._lost = True
        self.lost_in_row += 1
        self.lost_frames += 1
        return OdometryResult(t, None, True, 0.0, inliers, matches, n, self.reset_counter, False, False,
                              len(self.map), reason)

    # ------------------------------------------------------------------ map
    def _add_keyframe(self, T: np.ndarray, feats: Features, fi_in: np.ndarray, mrows_in: np.ndarray) -> None:
        """Key frame: unmatched features become map points; matched ones keep their (refined) positions."""
        c = self.config
        kf_id = self._next_kf_id
        self._next_kf_id += 1
        new = np.ones(feats.uv.shape[0], bool)
        new[fi_in] = False
        n_new = int(new.sum())
        new_ids = np.arange(self._next_point_id, self._next_point_id + n_new, dtype=np.int64)
        self._next_point_id += n_new
        old_ids = self.map.ids[mrows_in]
        m = self.map
        m.last_kf[mrows_in] = kf_id
        if c.average_points and mrows_in.size:
            # matched points: running mean of their depth measurements from every key frame that saw them
            x_new = feats.xyz_c[fi_in] @ T[:3, :3].T + T[:3, 3]
            n_o = m.n_obs[mrows_in][:, None].astype(np.float64)
            m.xyz_w[mrows_in] = (n_o * m.xyz_w[mrows_in] + x_new) / (n_o + 1.0)
            m.n_obs[mrows_in] += 1
        m.ids = np.concatenate([m.ids, new_ids])
        m.xyz_w = np.concatenate([m.xyz_w, feats.xyz_c[new] @ T[:3, :3].T + T[:3, 3]])
        m.desc = np.concatenate([m.desc, feats.desc[new]])
        m.last_kf = np.concatenate([m.last_kf, np.full(n_new, kf_id, np.int64)])
        m.n_obs = np.concatenate([m.n_obs, np.ones(n_new, np.int64)])
        self.keyframes.append(_Keyframe(kf_id, T.copy(), np.concatenate([old_ids, new_ids]),
                                        np.concatenate([feats.uv[fi_in], feats.uv[new]]),
                                        np.concatenate([feats.xyz_c[fi_in, 2], feats.xyz_c[new, 2]])))
        # forget points not seen in the last map_keyframes key frames, then the oldest beyond map_max_points
        # (longer with the gyro: OdometryConfig.map_keyframes_gyro)
        n_kf, n_max = (c.map_keyframes_gyro, c.map_max_points_gyro) if self.gyro_given else (c.map_keyframes,
                                                                                         c.map_max_points)
        keep = m.last_kf > kf_id - n_kf
        if keep.sum() > n_max:
            cut = np.sort(m.last_kf[keep])[-n_max]
            keep &= m.last_kf >= cut
        m.keep(keep)
        self.keyframes = [k for k in self.keyframes if k.kf_id > kf_id - n_kf]

    def _bundle_adjust(self, T_cur: np.ndarray, uv_cur: np.ndarray, z_cur: np.ndarray, mrows_cur: np.ndarray,
                       K: CameraIntrinsics) -> np.ndarray:
        """Local bundle adjustment (§4.1.1, Figure 13 "local bundle adjustment"; RTAB-Map OdomF2M/BundleAdjustment).

        Jointly refines the poses of the last ``ba_keyframes`` key frames plus the current frame and the map
        points they observe, minimising reprojection errors (px) and depth errors (scaled by the depth
        noise sigma(z), ``pnp.depth_sigma_m``: the Kinect's or a stereo camera's) under a Huber loss; the
        oldest key frame of the window is held fixed (gauge). scipy ``least_squares`` (trf) with an analytic
        sparse Jacobian. Updates the map points and key-frame poses in place; returns the refined current pose.
        """
        c = self.config
        window = self.keyframes[-(c.ba_keyframes - 1):] if c.ba_keyframes > 1 else []
        if not window:
            return T_cur
        poses = [kf.T_world_camera for kf in window] + [T_cur]
        obs_ids = [kf.point_ids for kf in window] + [self.map.ids[mrows_cur]]
        obs_uv = [kf.uv for kf in window] + [uv_cur]
        obs_z = [kf.z for kf in window] + [z_cur]
        idx_parts: list[np.ndarray] = []
        row_parts: list[np.ndarray] = []
        uv_parts: list[np.ndarray] = []
        z_parts: list[np.ndarray] = []
        for k, (ids, u, zz) in enumerate(zip(obs_ids, obs_uv, obs_z, strict=True)):
            r, ok = self.map.rows(ids)
            idx_parts.append(np.full(int(ok.sum()), k))
            row_parts.append(r[ok])
            uv_parts.append(u[ok])
            z_parts.append(zz[ok])
        pose_idx = np.concatenate(idx_parts)
        rows = np.concatenate(row_parts)
        uv = np.concatenate(uv_parts)
        z = np.concatenate(z_parts)
        if rows.size < 10:
            return T_cur
        pts_rows, point_idx = np.unique(rows, return_inverse=True)
        n_pose, n_free, n_obs = len(poses), len(poses) - 1, rows.size
        T_cw0 = invert_T(np.array(poses))
        x0 = np.concatenate([
            np.concatenate([rvec_tvec(T_cw0[k])[0].ravel(), T_cw0[k, :3, 3]]) for k in range(1, n_pose)
        ] + [self.map.xyz_w[pts_rows].ravel()])
        sigma = depth_sigma_m(z, K, c)
        fx, fy, cx, cy = K.fx, K.fy, K.cx, K.cy
        free = pose_idx > 0
        col_pose = 6 * (pose_idx[free] - 1)
        col_pt = 6 * n_free + 3 * point_idx

        def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
            R = np.empty((n_pose, 3, 3))
            t = np.empty((n_pose, 3))
            dR = np.zeros((n_pose, 3, 3, 3))  # dR_ij / drvec_a as [a, i, j]
            R[0], t[0] = T_cw0[0, :3, :3], T_cw0[0, :3, 3]
            for k in range(1, n_pose):
                Rk, J = cv2.Rodrigues(x[6 * (k - 1): 6 * (k - 1) + 3])
                R[k], t[k], dR[k] = Rk, x[6 * (k - 1) + 3: 6 * k], J.reshape(3, 3, 3)
            P = x[6 * n_free:].reshape(-1, 3)
            return R, t, dR, P

        def residuals(x: np.ndarray) -> np.ndarray:
            R, t, _, P = unpack(x)
            Pc = np.einsum("nij,nj->ni", R[pose_idx], P[point_idx]) + t[pose_idx]
            Z = np.maximum(Pc[:, 2], 1e-6)
            r = np.empty((n_obs, 3))
            r[:, 0] = fx * Pc[:, 0] / Z + cx - uv[:, 0]
            r[:, 1] = fy * Pc[:, 1] / Z + cy - uv[:, 1]
            r[:, 2] = (Pc[:, 2] - z) / sigma * c.ba_depth_weight
            return r.ravel()

        from scipy.sparse import csr_matrix

        def jacobian(x: np.ndarray) -> csr_matrix:
            R, t, dR, P = unpack(x)
            Pw = P[point_idx]
            Pc = np.einsum("nij,nj->ni", R[pose_idx], Pw) + t[pose_idx]
            Z = np.maximum(Pc[:, 2], 1e-6)
            A = np.zeros((n_obs, 3, 3))  # d residual / d Pc
            A[:, 0, 0] = fx / Z
            A[:, 0, 2] = -fx * Pc[:, 0] / Z**2
            A[:, 1, 1] = fy / Z
            A[:, 1, 2] = -fy * Pc[:, 1] / Z**2
            A[:, 2, 2] = c.ba_depth_weight / sigma
            J_pt = A @ R[pose_idx]  # (n, 3, 3)
            dPc_dr = np.einsum("naij,nj->nia", dR[pose_idx], Pw)  # (n, 3, 3): d Pc_i / d rvec_a
            J_pose = np.concatenate([A @ dPc_dr, A], axis=2)[free]  # (f, 3, 6)
            r_all = np.arange(3 * n_obs).reshape(n_obs, 3)
            rows_pt = np.repeat(r_all, 3, axis=1).ravel()
            cols_pt = (col_pt[:, None, None] + np.arange(3)[None, None, :]).repeat(3, axis=1).ravel()
            rows_po = np.repeat(r_all[free], 6, axis=1).ravel()
            cols_po = (col_pose[:, None, None] + np.arange(6)[None, None, :]).repeat(3, axis=1).ravel()
            data = np.concatenate([J_pt.ravel(), J_pose.ravel()])
            return csr_matrix((data, (np.concatenate([rows_pt, rows_po]), np.concatenate([cols_pt, cols_po]))),
                              shape=(3 * n_obs, x.size))

        from scipy.optimize import least_squares

        sol = least_squares(residuals, x0, jac=jacobian, method="trf", loss="huber", f_scale=c.ba_huber_px,
                            max_nfev=c.ba_max_nfev, x_scale="jac", tr_solver="lsmr")
        R, t, _, P = unpack(sol.x)
        T_wc = invert_T(make_T(R, t))
        for k in range(1, n_pose - 1):
            window[k].T_world_camera = T_wc[k]
        self.map.xyz_w[pts_rows] = P
        return T_wc[-1]
