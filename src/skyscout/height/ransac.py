"""RANSAC plane fit on the same ground points: the baseline beside the Hough transform (§4.2.2).

Fischler & Bolles (1981): planes through random point triples, the one with most points within
``inlier_threshold_m`` wins, then a total-least-squares fit of its inliers. Same interface as the Hough
side (``add_point``, ``remove_point``, ``plane``) so the estimator can run either.
"""

from __future__ import annotations

import numpy as np

from skyscout.height.config import RansacConfig
from skyscout.height.plane import Plane, PointBuffer


def ransac_plane(points_m: np.ndarray, config: RansacConfig, rng: np.random.Generator) -> Plane | None:
    """Best plane of ``config.iterations`` random triples (vectorised over the triples), refitted."""
    P = np.asarray(points_m, dtype=np.float64)
    if P.shape[0] < 3:
        return None
    if P.shape[0] > config.max_points:
        P = P[rng.choice(P.shape[0], config.max_points, replace=False)]
    tri = rng.integers(0, P.shape[0], size=(config.iterations, 3))
    a, b, c = P[tri[:, 0]], P[tri[:, 1]], P[tri[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    # non-degenerate triples whose plane is near level (floor candidates)
    ok = (norm > 1e-12) & (np.abs(n[:, 2]) >= np.cos(np.radians(config.max_tilt_deg)) * norm)
    if not ok.any():
        return None
    n = n[ok] / norm[ok, None]
    rho = np.einsum("ij,ij->i", n, a[ok])
    inliers = np.abs(P @ n.T - rho) <= config.inlier_threshold_m  # (N, K)
    best = int(np.argmax(inliers.sum(axis=0)))
    Q = P[inliers[:, best]]
    if Q.shape[0] < 3:
        return Plane(n[best], rho[best])
    mean = Q.mean(axis=0)
    normal = np.linalg.svd(Q - mean, full_matrices=False)[2][-1]  # total least squares
    if abs(normal[2]) < np.cos(np.radians(config.max_tilt_deg)):  # inliers on a line: keep the triple's plane
        return Plane(n[best], rho[best])
    return Plane(normal, float(normal @ mean))


class RansacPlaneEstimator:
    """Keeps its points (FIFO, like the Hough's sliding window) and fits on demand."""

    def __init__(self, config: RansacConfig, capacity: int = 0) -> None:
        self.config = config
        self._points = PointBuffer(capacity)
        self._rng = np.random.default_rng(config.seed)

    @property
    def n_points(self) -> int:
        return len(self._points)

    def add_point(self, p_world: np.ndarray) -> None:
        self._points.push(np.asarray(p_world, dtype=np.float64))

    def remove_point(self, p_world: np.ndarray) -> None:
        """No-op: the buffer drops its oldest point itself (the caller evicts oldest-first too)."""

    def plane(self) -> Plane | None:
        return ransac_plane(self._points.points(), self.config, self._rng)
