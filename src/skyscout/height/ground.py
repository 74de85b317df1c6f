"""The ground plane from the rangefinder points (§4.2.2): Hough (or RANSAC) + take-off prior + refinement.

``plane(t)`` is, in order:

1. the reference plane: while the points have not spread out horizontally (a vertical take-off puts
   every point at one x, y, where any plane through them fits equally well, §5.2.1), a level floor at the
   points' median z (``takeoff_prior``); afterwards the Hough peak (§4.2.2) or the RANSAC fit;
2. (``refine``) a least-squares fit of the points within ``refine_band_m`` of it, then again within
   ``refine_tight_band_m`` of that fit: sub-bin accuracy, objects excluded.

In ``paper`` mode only the Hough peak, every 200 ms.
"""

from __future__ import annotations

import math

import numpy as np

from skyscout.height.config import HeightConfig
from skyscout.height.hough import HoughAccumulator
from skyscout.height.plane import Plane, PlaneFit, PointBuffer, fit_plane_lsq
from skyscout.height.ransac import RansacPlaneEstimator


class GroundPlane:
    """Points in, floor plane out. ``config`` is an effective ``HeightConfig`` (see ``effective()``)."""

    def __init__(self, config: HeightConfig) -> None:
        self.config = c = config
        self.backend: HoughAccumulator | RansacPlaneEstimator
        if c.baseline == "hough":
            self.backend = HoughAccumulator(c.hough)
        else:
            self.backend = RansacPlaneEstimator(c.ransac, c.max_points)
        self._points = PointBuffer(c.max_points)
        self._origin: np.ndarray | None = None  # spread sums are taken about the first point
        self._sums = np.zeros(6)  # n, sx, sy, sxx, sxy, syy
        self._plane: Plane | None = None
        self.slope_cov = np.zeros((2, 2))  # of the refined plane's slopes (dz/dx, dz/dy); 0 when unrefined
        self._last_ref: Plane | None = None
        self._last_fit: PlaneFit | None = None
        self._t_plane = -math.inf
        self.source = "none"  # where the last plane came from: prior / hough / ransac
        self._noise_m = math.hypot(c.kalman.range_std_m, c.kalman.odometry_std_m)

    @property
    def current(self) -> Plane | None:
        """The last plane ``plane(t)`` returned, without re-estimating."""
        return self._plane

    @property
    def n_points(self) -> int:
        return len(self._points)

    def _spread_add(self, p: np.ndarray, sign: float) -> None:
        if self._origin is None:
            self._origin = p[:2].copy()
        x, y = p[0] - self._origin[0], p[1] - self._origin[1]
        self._sums += sign * np.array([1.0, x, y, x * x, x * y, y * y])

    @property
    def spread_m(self) -> float:
        """2 sigma of the points along their widest horizontal direction."""
        n, sx, sy, sxx, sxy, syy = self._sums
        if n < 2:
            return 0.0
        mx, my = sx / n, sy / n
        cxx, cxy, cyy = sxx / n - mx * mx, sxy / n - mx * my, syy / n - my * my
        lam = 0.5 * (cxx + cyy) + math.sqrt(max(0.25 * (cxx - cyy) ** 2 + cxy * cxy, 0.0))
        return 2.0 * math.sqrt(max(lam, 0.0))

    def add_point(self, p_world: np.ndarray) -> None:
        """A ground-point candidate votes (objects too: the floor wins by majority, §4.2.2)."""
        p = np.asarray(p_world, dtype=np.float64)
        self.backend.add_point(p)
        self._spread_add(p, 1.0)
        old = self._points.push(p)
        if old is not None:  # sliding window: the oldest point withdraws its vote
            self.backend.remove_point(old)
            self._spread_add(old, -1.0)

    def plane(self, t: float) -> Plane | None:
        """The floor plane at time ``t`` (re-estimated every ``plane_period_s``; 0 = every call)."""
        c = self.config
        if self._plane is not None and t - self._t_plane < c.plane_period_s:
            return self._plane
        ref = self._reference()
        if ref is None:
            return self._plane
        fit = self._refine(ref) if c.refine else None
        self._plane, self._t_plane = (fit.plane if fit else ref), t
        self.slope_cov = fit.slope_cov if fit else np.zeros((2, 2))
        return self._plane

    def _reference(self) -> Plane | None:
        c = self.config
        if c.takeoff_prior and self.spread_m < c.takeoff_spread_m and self.n_points > 0:
            self.source = "prior"  # §5.2.1 fix: level floor until the plane is well posed
            return Plane.level(float(np.median(self._points.points()[:, 2])))
        self.source = c.baseline
        return self.backend.plane()

    def _refine(self, ref: Plane) -> PlaneFit | None:
        c = self.config
        P = self._points.points()
        # the wide pass finds the floor around the coarse reference; while the reference stays the same,
        # the previous fit is the better start and the tight pass alone suffices
        fit = self._last_fit if self._last_ref is not None and _same_plane(ref, self._last_ref) else None
        if fit is None:
            fit = self._fit_band(P, ref, c.refine_band_m)
        plane = fit.plane if fit else ref
        # never tighter than 3 sigma of the points (odometry noise may exceed the rangefinder's)
        tight = c.refine_tight_band_m if fit is None else max(c.refine_tight_band_m, 3.0 * fit.residual_std_m)
        fit = self._fit_band(P, plane, min(tight, c.refine_band_m)) or fit
        self._last_ref, self._last_fit = ref, fit
        return fit

    def _fit_band(self, P: np.ndarray, plane: Plane, band_m: float) -> PlaneFit | None:
        n = plane.normal
        inliers = np.abs(P @ n - plane.rho_m) <= band_m * n[2]  # vertical distance <= band
        if np.count_nonzero(inliers) < 3:
            return None
        return fit_plane_lsq(P[inliers], math.radians(self.config.prior_tilt_std_deg), self._noise_m)


def _same_plane(a: Plane, b: Plane) -> bool:
    return a.rho_m == b.rho_m and bool(np.array_equal(a.normal, b.normal))
