"""Feature detection and description for the RGB-D odometry and loop closure (§4.1.1, Figure 13 steps 1-2).

GFTT corners where the depth is valid and free of depth edges, ORB descriptors of those corners, each
lifted to a 3-D point in the camera optical frame (x right, y down, z forward) with its measured depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from skyscout.messages import CameraIntrinsics, RgbdFrame
from skyscout.slam.config import OdometryConfig

ORB_PATCH = 31
BORDER = 16  # ORB needs half a patch (+ blur margin) around each corner


@dataclass(frozen=True)
class Features:
    """Features of one frame: ``uv`` (N, 2) float64 pixels, ``xyz_c`` (N, 3) camera points (m),
    ``desc`` (N, 32) uint8 ORB descriptors (256 bits)."""

    uv: np.ndarray
    xyz_c: np.ndarray
    desc: np.ndarray

    def __len__(self) -> int:
        return int(self.uv.shape[0])

    @staticmethod
    def empty() -> Features:
        return Features(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, 32), np.uint8))


class FeatureExtractor:
    """``extract(frame)`` -> ``Features``: masked GFTT + ORB (RTAB-Map Vis/FeatureType GFTT/ORB)."""

    def __init__(self, config: OdometryConfig | None = None) -> None:
        self.config = config or OdometryConfig()
        self._orb = cv2.ORB_create(  # type: ignore[attr-defined]  # missing from OpenCV's stubs
            nfeatures=self.config.max_features, nlevels=1, edgeThreshold=ORB_PATCH, patchSize=ORB_PATCH)
        self._kernel = np.ones((3, 3), np.uint8)

    def valid_mask(self, depth_m: np.ndarray) -> np.ndarray:
        """(H, W) uint8 mask: depth within range, no depth edge in the 3x3 neighbourhood, away from the border."""
        c = self.config
        dmax = cv2.dilate(depth_m, self._kernel)
        dmin = cv2.erode(depth_m, self._kernel)
        tol = c.depth_edge_ratio * depth_m
        if c.depth_edge_quadratic > 0:
            tol = tol + c.depth_edge_quadratic * depth_m * depth_m
        ok = (dmin > c.min_depth_m) & (dmax < c.max_depth_m) & ((dmax - dmin) < tol)
        mask = ok.view(np.uint8)
        h, w = depth_m.shape
        mask[:BORDER] = 0
        mask[h - BORDER:] = 0
        mask[:, :BORDER] = 0
        mask[:, w - BORDER:] = 0
        return mask

    def extract(self, frame: RgbdFrame, K: CameraIntrinsics | None = None) -> Features:
        """GFTT corners on valid, edge-free depth (step 1); ORB descriptors and 3-D points (step 2)."""
        c = self.config
        K = K or frame.intrinsics
        rgb = frame.rgb
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else np.ascontiguousarray(rgb)
        d = frame.depth_m
        mask = self.valid_mask(d)
        if not mask.any():
            return Features.empty()
        corners = cv2.goodFeaturesToTrack(gray, c.max_features, c.gftt_quality, c.gftt_min_distance_px,
                                          mask=mask, blockSize=c.gftt_block_size)
        if corners is None or len(corners) == 0:
            return Features.empty()
        if c.subpixel:
            criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 10, 0.03)
            corners = cv2.cornerSubPix(gray, corners, (3, 3), (-1, -1), criteria)
        pts = corners.reshape(-1, 2)
        kps = cv2.KeyPoint.convert(np.ascontiguousarray(pts, dtype=np.float32), float(ORB_PATCH))  # type: ignore[call-overload]
        kps, desc = self._orb.compute(gray, kps)
        if desc is None or len(kps) == 0:
            return Features.empty()
        h, w = gray.shape
        uv = np.array([kp.pt for kp in kps], dtype=np.float64)
        iu = np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)
        iv = np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1)
        z = d[iv, iu].astype(np.float64)
        good = z > 0
        uv, z, desc = uv[good], z[good], desc[good]
        xyz = np.column_stack([(uv[:, 0] - K.cx) / K.fx * z, (uv[:, 1] - K.cy) / K.fy * z, z])
        return Features(uv, xyz, desc)


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamming distances between paired rows of (N, 32) uint8 descriptors -> (N,) int32."""
    return np.bitwise_count(np.ascontiguousarray(a).view(np.uint64) ^ np.ascontiguousarray(b).view(np.uint64)
                            ).sum(axis=1, dtype=np.int32)
