"""Reactive stop (dissertation §4.5): an obstacle in the current depth image closer than a threshold in the
corridor ahead stops the vehicle until a new target is given.

§4.5 projects the current depth point cloud into the image; here the same test runs directly on the depth
image: pixel (u, v) with depth z is the camera-frame point x = (u - cx) z / fx, y = (v - cy) z / fy, z
(optical frame: x right, y down, z forward; ``skyscout.slam.mapping.depth_cloud``). It lies in the corridor
when |x| < half_width, |y| < half_height and min_range < z < max_range, i.e. z < z_lim(u, v) with
z_lim = min(max_range, half_width / |xn|, half_height / |yn|) for the normalised coordinates xn, yn of the
pixel. z_lim is computed once per (intrinsics, stride), so a frame costs two comparisons per sampled pixel.
The vehicle stops when at least ``min_points`` corridor points have z < stop_distance_m; the stop latches
until ``new_target()``. The corridor is fixed to the camera: the camera looks along the direction of flight
(the planner yaws along the motion, ``VffConfig.yaw = "motion"``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from skyscout.errors import InputError
from skyscout.messages import CameraIntrinsics, RgbdFrame
from skyscout.planning.config import ReactiveStopConfig

__all__ = ["ReactiveStop", "StopDecision"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class StopDecision:
    """The reactive stop's answer for one depth frame."""

    t: float
    stop: bool  # hold position: triggered now or latched since an earlier frame
    triggered: bool  # this frame alone has an obstacle within stop_distance_m in the corridor
    closest_m: float  # smallest z of the corridor points up to max_range_m (inf: corridor empty)
    n_points: int  # corridor points closer than stop_distance_m (sampled pixels)


class ReactiveStop:
    """Latching reactive stop on depth frames (§4.5)."""

    def __init__(self, config: ReactiveStopConfig | None = None) -> None:
        self.config = config or ReactiveStopConfig()
        self._latched = False
        self.triggers = 0  # stops started (rising edges), for the mission report
        self._cache_key: tuple | None = None
        self._z_limit: np.ndarray | None = None

    @property
    def latched(self) -> bool:
        return self._latched

    def new_target(self) -> None:
        """A new target was given: release the latch (the next frame decides afresh)."""
        if self._latched:
            log.debug("reactive stop released by a new target")
        self._latched = False

    def update(self, frame: RgbdFrame) -> StopDecision:
        """Decide on one ``RgbdFrame`` (its ``depth_m`` and ``intrinsics``)."""
        return self.check_depth(frame.depth_m, frame.intrinsics, frame.t)

    def check_depth(self, depth_m: np.ndarray, intrinsics: CameraIntrinsics, t: float = 0.0) -> StopDecision:
        """Decide on an (H, W) depth image in metres (0 / NaN / inf = invalid)."""
        depth = np.asarray(depth_m)
        if depth.ndim != 2 or depth.shape != (intrinsics.height, intrinsics.width):
            raise InputError(f"depth_m must be ({intrinsics.height}, {intrinsics.width}) to match the "
                             f"intrinsics, got {depth.shape}")
        cfg = self.config
        s = cfg.pixel_stride
        z = depth[::s, ::s]
        z_lim = self._limits(intrinsics, z.dtype)
        inside = (z > cfg.min_range_m) & (z < z_lim)  # NaN compares False: invalid pixels drop out
        zc = z[inside]
        closest = float(zc.min()) if zc.size else math.inf
        n_close = int(np.count_nonzero(zc < cfg.stop_distance_m)) if zc.size else 0
        triggered = n_close >= cfg.min_points
        if triggered and not self._latched:
            self.triggers += 1
            # debug: the mission releases a stop it does not count (not heading there) and says when it holds
            log.debug("reactive stop at t=%.3f s: obstacle %.2f m ahead (%d corridor points)", t, closest, n_close)
        self._latched = self._latched or triggered
        return StopDecision(float(t), self._latched, triggered, closest, n_close)

    def _limits(self, k: CameraIntrinsics, dtype: np.dtype) -> np.ndarray:
        """(H/s, W/s) largest corridor z per sampled pixel: min(max_range, hw / |xn|, hh / |yn|)."""
        cfg = self.config
        key = (k, cfg.pixel_stride, np.dtype(dtype).str)
        if key != self._cache_key:
            s = cfg.pixel_stride
            xn = np.abs((np.arange(0, k.width, s, dtype=np.float64) - k.cx) / k.fx)
            yn = np.abs((np.arange(0, k.height, s, dtype=np.float64) - k.cy) / k.fy)
            with np.errstate(divide="ignore"):
                zx = np.where(xn > 0, cfg.half_width_m / np.maximum(xn, 1e-300), np.inf)
                zy = np.where(yn > 0, cfg.half_height_m / np.maximum(yn, 1e-300), np.inf)
            lim = np.minimum(np.minimum(zy[:, None], zx[None, :]), cfg.max_range_m)
            # strict |x| < hw <=> z < hw / |xn|; the float32 cast may round the limit: nudge it down
            self._z_limit = np.nextafter(lim.astype(dtype), np.asarray(0, dtype=dtype))
            self._cache_key = key
        return self._z_limit  # type: ignore[return-value]
