"""Reactive stop (dissertation §4.5): an obstacle in the current depth image closer than a threshold in the
corridor ahead stops the vehicle until a new target is given.

§4.5 projects the current depth point cloud into the image; here the same test runs directly on the depth
image: pixel (u, v) with depth z is the camera-frame point x = (u - cx) z / fx, y = (v - cy) z / fy, z
(optical frame: x right, y down, z forward; ``skyscout.slam.mapping.depth_cloud``). It lies in the corridor
when |x| < half_width, |y| < half_height and min_range < z < max_range, i.e. z < z_lim(u, v) with
z_lim = min(max_range, half_width / |xn|, half_height / |yn|) for the normalised coordinates xn, yn of the
pixel. z_lim is computed once per (intrinsics, stride), so a frame costs two comparisons per sampled pixel.
The vehicle stops when at least ``min_points`` corridor points have z < stop_distance_m; the stop latches
until ``new_target()``. That corridor (``corridor = "camera"``) is fixed to the camera, as in §4.5.

Our default (``corridor = "path"``) lays the corridor along the path the vehicle is about to fly instead (a
polyline in the camera frame, given with the frame): a point is in it when its horizontal distance (in the
camera's x-z plane) to the path is below ``half_width_path_m`` and its height (y) within ``half_height_m`` of
the path's, and it stops the vehicle when the path reaches it within ``stop_distance_m`` of path length. A
doorway the route leads through then holds no corridor point (the route keeps ``planning.route.min_clearance_m`` from
every jamb, more than the half width), while anything on the path still stops the vehicle, also while it
turns into the door and the camera still looks at the wall beside it. Without a path the camera corridor
is used.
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
        self.latched_by: str | None = None  # the corridor ("path" / "camera") of the frame that latched it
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

    def update(self, frame: RgbdFrame, path_camera_m: np.ndarray | None = None) -> StopDecision:
        """Decide on one ``RgbdFrame`` (its ``depth_m`` and ``intrinsics``); ``path_camera_m`` as for
        ``check_depth``."""
        return self.check_depth(frame.depth_m, frame.intrinsics, frame.t, path_camera_m)

    def check_depth(self, depth_m: np.ndarray, intrinsics: CameraIntrinsics, t: float = 0.0,
                    path_camera_m: np.ndarray | None = None) -> StopDecision:
        """Decide on an (H, W) depth image in metres (0 / NaN / inf = invalid).

        ``path_camera_m``: (K >= 2, 3) the path about to be flown, from the vehicle on, in the camera optical
        frame (metres); used when ``corridor = "path"``, else (or when None) the camera corridor."""
        depth = np.asarray(depth_m)
        if depth.ndim != 2 or depth.shape != (intrinsics.height, intrinsics.width):
            raise InputError(f"depth_m must be ({intrinsics.height}, {intrinsics.width}) to match the "
                             f"intrinsics, got {depth.shape}")
        cfg = self.config
        s = cfg.pixel_stride
        z = depth[::s, ::s]
        corridor = "path" if cfg.corridor == "path" and path_camera_m is not None else "camera"
        if corridor == "path" and path_camera_m is not None:  # "path" implies a path
            closest, n_close = self._path_corridor(z, intrinsics, _check_path(path_camera_m))
        else:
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
        if triggered and not self._latched:
            self.latched_by = corridor
        self._latched = self._latched or triggered
        return StopDecision(float(t), self._latched, triggered, closest, n_close)

    def _path_corridor(self, z: np.ndarray, k: CameraIntrinsics, path: np.ndarray) -> tuple[float, int]:
        """(closest path distance of a corridor point up to max_range_m, corridor points within
        stop_distance_m of path length) for the sampled depth ``z`` around the polyline ``path``."""
        cfg = self.config
        s = cfg.pixel_stride
        valid = (z > cfg.min_range_m) & (z < cfg.max_range_m)
        rows, cols = np.nonzero(valid)
        if rows.size == 0:
            return math.inf, 0
        pz = z[rows, cols].astype(np.float64)
        px = (cols * s - k.cx) * (pz / k.fx)
        py = (rows * s - k.cy) * (pz / k.fy)
        # the path, its last segment continued to max_range_m (closest_m looks that far along it)
        tail = path[-1] - path[-2]
        path = np.vstack([path, path[-1] + tail / max(float(np.linalg.norm(tail)), 1e-9) * cfg.max_range_m])
        along = np.full(pz.shape, np.inf)
        start = 0.0
        hw2 = cfg.half_width_path_m ** 2
        for a, b in zip(path[:-1], path[1:], strict=True):  # a few segments: one vectorised pass over the points each
            d = b - a
            length = float(np.linalg.norm(d))
            lh2 = float(d[0] ** 2 + d[2] ** 2)  # horizontal: the camera's x-z plane (y is down)
            rx, rz = px - a[0], pz - a[2]
            u = np.clip((rx * d[0] + rz * d[2]) / max(lh2, 1e-12), 0.0, 1.0)
            ox, oz = rx - u * d[0], rz - u * d[2]
            inside = (ox * ox + oz * oz < hw2) & (np.abs(py - a[1] - u * d[1]) < cfg.half_height_m)
            np.minimum(along, np.where(inside, start + u * length, np.inf), out=along)
            start += length
        return float(along.min()), int(np.count_nonzero(along < cfg.stop_distance_m))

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


def _check_path(path_camera_m: np.ndarray) -> np.ndarray:
    path = np.asarray(path_camera_m, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 3 or len(path) < 2 or not np.all(np.isfinite(path)):
        raise InputError(f"path_camera_m must be (K >= 2, 3) finite points, got shape {path.shape}")
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-6])
    path = path[keep]
    if len(path) < 2:
        raise InputError("path_camera_m has no length")
    return path
