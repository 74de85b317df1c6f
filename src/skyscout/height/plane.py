"""Planes in Hesse normal form (§4.2.2, eq. 3), the least-squares refinement and the plane-error measures.

A plane is ``n . p = rho`` with ``n`` a unit normal; we keep ``n_z >= 0`` so that "above" means +z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Plane:
    """``normal . p = rho_m`` in the world (odometry) frame; ``normal`` is unit length with ``normal[2] >= 0``."""

    normal: np.ndarray
    rho_m: float

    def __post_init__(self) -> None:
        n = np.array(self.normal, dtype=np.float64, copy=True).reshape(3)
        norm = float(np.linalg.norm(n))
        if not math.isfinite(norm) or norm == 0.0:
            raise ValueError(f"plane normal must be finite and non-zero, got {n}")
        rho = float(self.rho_m) / norm
        n /= norm
        if n[2] < 0.0:  # the same plane: (theta, phi) and its antipode both vote for it
            n, rho = -n, -rho
        n.flags.writeable = False
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "rho_m", rho)

    @classmethod
    def from_angles(cls, theta_rad: float, phi_rad: float, rho_m: float) -> Plane:
        """eq. 3: n = (cos theta sin phi, sin theta sin phi, cos phi)."""
        st = math.sin(phi_rad)
        return cls(np.array([math.cos(theta_rad) * st, math.sin(theta_rad) * st, math.cos(phi_rad)]), rho_m)

    @classmethod
    def level(cls, z_m: float) -> Plane:
        """The horizontal plane z = z_m."""
        return cls(np.array([0.0, 0.0, 1.0]), z_m)

    def z_at(self, x_m: float, y_m: float) -> float:
        """eq. 3 solved for z; NaN for a vertical plane (no z at a given x, y)."""
        n = self.normal
        if n[2] < 1e-9:
            return math.nan
        return (self.rho_m - n[0] * x_m - n[1] * y_m) / n[2]

    def height_above_m(self, p_m: np.ndarray) -> float:
        """Vertical height of ``p_m`` above the plane: p_z - z_at(p_x, p_y) = (n . p - rho) / n_z."""
        n = self.normal
        if n[2] < 1e-9:
            return math.nan
        return (float(n @ np.asarray(p_m, dtype=np.float64)) - self.rho_m) / n[2]

    @property
    def foot_point_m(self) -> np.ndarray:
        """rho * n: the origin of the normal vector in Figure 25."""
        return self.rho_m * self.normal


def plane_angle_deg(a: Plane, b: Plane) -> float:
    """Figure 25 "Angle": the angle between the two normals, degrees."""
    c = abs(float(a.normal @ b.normal))
    return math.degrees(math.acos(min(1.0, c)))


def plane_distance_m(a: Plane, b: Plane) -> float:
    """Figure 25 "Distance": the offset between the normal vectors' origins (foot points rho * n), metres."""
    return float(np.linalg.norm(a.foot_point_m - b.foot_point_m))


@dataclass(frozen=True, slots=True)
class PlaneFit:
    """A least-squares plane with the posterior covariance of its slopes (a, b) in z = c + a x + b y."""

    plane: Plane
    slope_cov: np.ndarray  # (2, 2)
    residual_std_m: float
    n_points: int


def fit_plane_lsq(points_m: np.ndarray, prior_tilt_std_rad: float, noise_std_m: float) -> PlaneFit | None:
    """Least-squares plane z = c + a x + b y through (N, 3) points with a zero-mean prior on the slopes.

    The prior (ridge term noise^2 / tan(tilt)^2) keeps the fit level along any horizontal direction the
    points do not span, e.g. a vertical take-off (all points share one x, y) or a straight flight line;
    with points spread over metres it weighs nothing. Vertical residuals: floors are within a few degrees
    of level, where they equal the perpendicular ones to cos(tilt). ``noise_std_m`` is the points' noise
    when there are too few points to measure it from the residuals.
    """
    P = np.asarray(points_m, dtype=np.float64)
    n = P.shape[0]
    if n < 1:
        return None
    # centred second moments from one 3 x 3 product (no per-point residual pass)
    mean = P.mean(axis=0)
    d = P - mean
    C = d.T @ d
    lam = (noise_std_m / math.tan(prior_tilt_std_rad)) ** 2
    M = C[:2, :2] + lam * np.eye(2)
    Minv = np.linalg.inv(M)
    ab = Minv @ C[:2, 2]
    a, b = float(ab[0]), float(ab[1])
    ss = C[2, 2] - 2.0 * float(ab @ C[:2, 2]) + float(ab @ C[:2, :2] @ ab)  # sum of squared residuals
    sigma = math.sqrt(max(ss, 0.0) / (n - 3)) if n > 10 else noise_std_m
    c = float(mean[2] - a * mean[0] - b * mean[1])
    # z - a x - b y = c  ->  n ~ (-a, -b, 1), rho = c
    return PlaneFit(Plane(np.array([-a, -b, 1.0]), c), sigma * sigma * Minv, sigma, n)


class PointBuffer:
    """The ground points, first in first out: ``capacity`` newest points (0 = keep all, growing)."""

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self._data = np.empty((self.capacity or 1024, 3))
        self._n = 0
        self._head = 0  # next slot to overwrite once full

    def __len__(self) -> int:
        return self._n

    def push(self, p_m: np.ndarray) -> np.ndarray | None:
        """Store ``p_m``; returns the evicted oldest point when the buffer was full."""
        if self.capacity == 0 and self._n == self._data.shape[0]:
            self._data = np.concatenate([self._data, np.empty_like(self._data)])
        if self.capacity == 0 or self._n < self.capacity:
            self._data[self._n] = p_m
            self._n += 1
            return None
        old = self._data[self._head].copy()
        self._data[self._head] = p_m
        self._head = (self._head + 1) % self.capacity
        return old

    def points(self) -> np.ndarray:
        """(N, 3) view of the stored points, in no particular order."""
        return self._data[: self._n]
