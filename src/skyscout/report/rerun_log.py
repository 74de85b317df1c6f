"""Optional Rerun recording of a flight (the ``viz`` extra, ``rerun-sdk``): camera frames, the map, the true
and estimated paths, frontiers and the VFF force, on a ``sim_time`` timeline in seconds.

The recording is saved to an ``.rrd`` file (open it with ``rerun file.rrd``); no viewer is spawned, so it
works headless and in campaigns. ``open_rerun(path)`` returns ``None`` (with one log message) when
rerun-sdk is not installed, so callers can write ``logger = open_rerun(p)`` and ``if logger: ...``.

Entity tree (world ENU, metres; camera optical frame x right / y down / z forward):

    world/camera               Transform3D T_world_camera
    world/camera/image         Pinhole (K, resolution, RDF)
    world/camera/image/rgb     Image (JPEG-compressed by default)
    world/camera/image/depth   DepthImage (metres, 0 = invalid)
    world/map                  Points3D occupied voxel centres, coloured by height
    world/path/true            LineStrips3D ground truth
    world/path/estimate        LineStrips3D estimate (non-finite rows dropped)
    world/frontiers/goals      Points3D chosen goals, numbered
    world/frontiers/cells      Points3D frontier cells
    world/vff/force            Arrows3D the VFF force at the vehicle
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Self

import numpy as np

from skyscout.errors import ConfigError, InputError

try:  # the viz extra
    import rerun as rr
except ImportError:  # pragma: no cover - depends on the environment
    rr = None  # type: ignore[assignment]

log = logging.getLogger(__name__)

__all__ = ["RERUN_AVAILABLE", "RerunLogger", "open_rerun"]

RERUN_AVAILABLE = rr is not None
TIMELINE = "sim_time"
_INSTALL_HINT = "rerun-sdk is not installed; install the viz extra: pip install 'skyscout[viz]' (or rerun-sdk)"


def _points(a: Any, dims: int, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, dims))
    if arr.ndim != 2 or arr.shape[1] != dims:
        raise InputError(f"{name} must be (N, {dims}), got shape {arr.shape}")
    return arr


def _vector(a: Any, dims: int, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64).reshape(-1)
    if arr.shape != (dims,):
        raise InputError(f"{name} must have {dims} elements, got shape {np.shape(a)}")
    return arr


def _height_colours(z: np.ndarray) -> np.ndarray:
    """(N,) heights -> (N, 3) uint8, blue (low) to red (high)."""
    if len(z) == 0:
        return np.zeros((0, 3), dtype=np.uint8)
    lo, hi = float(z.min()), float(z.max())
    s = (z - lo) / (hi - lo) if hi > lo else np.full_like(z, 0.5)
    return np.stack([255 * s, 80 + 100 * (1 - np.abs(2 * s - 1)), 255 * (1 - s)], axis=1).astype(np.uint8)


class RerunLogger:
    """Writes one flight to a Rerun ``.rrd`` file; every ``log_*`` call is stamped at ``t`` seconds on the
    ``sim_time`` timeline. Use as a context manager or call ``close()``."""

    def __init__(self, path: Path, application_id: str = "skyscout", jpeg_quality: int | None = 80,
                 frontier_z_m: float = 0.0) -> None:
        if rr is None:
            raise ConfigError(_INSTALL_HINT)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.jpeg_quality = jpeg_quality
        self.frontier_z_m = float(frontier_z_m)
        self._rec = rr.RecordingStream(application_id)
        self._rec.save(str(self.path))
        self._closed = False
        self._rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # -- time
    def _at(self, t: float) -> None:
        if self._closed:
            raise InputError(f"Rerun log {self.path} is closed")
        t = float(t)
        if not np.isfinite(t):
            raise InputError(f"time must be finite, got {t}")
        if hasattr(self._rec, "set_time"):  # rerun >= 0.23
            self._rec.set_time(TIMELINE, duration=t)
        else:  # pragma: no cover - rerun 0.18-0.22
            self._rec.set_time_seconds(TIMELINE, t)  # type: ignore[attr-defined]

    # -- items
    def log_frame(self, t: float, rgb: np.ndarray | None, depth_m: np.ndarray | None, T_world_camera: np.ndarray,
                  intrinsics: Any) -> None:
        """One RGB-D frame with its camera pose (4x4, optical frame) and intrinsics (``CameraIntrinsics`` or a
        3x3 K). Either image may be ``None``."""
        self._at(t)
        T = np.asarray(T_world_camera, dtype=np.float64)
        if T.shape != (4, 4):
            raise InputError(f"T_world_camera must be 4x4, got shape {T.shape}")
        K = np.asarray(intrinsics.K if hasattr(intrinsics, "K") else intrinsics, dtype=np.float64)
        if K.shape != (3, 3):
            raise InputError(f"intrinsics must be CameraIntrinsics or a 3x3 K, got shape {K.shape}")
        image = rgb if rgb is not None else depth_m
        if image is None:
            raise InputError("log_frame needs rgb or depth_m")
        if hasattr(intrinsics, "width") and hasattr(intrinsics, "height"):
            width, height = int(intrinsics.width), int(intrinsics.height)
        else:
            height, width = np.shape(image)[:2]
        self._rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        self._rec.log("world/camera/image", rr.Pinhole(image_from_camera=K, resolution=[width, height],
                                                       camera_xyz=rr.ViewCoordinates.RDF))
        if rgb is not None:
            rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
            if rgb.ndim != 3 or rgb.shape[2] != 3:
                raise InputError(f"rgb must be (H, W, 3) uint8, got shape {rgb.shape}")
            img: Any = rr.Image(rgb)  # an Image, or an EncodedImage once compressed
            if self.jpeg_quality is not None and hasattr(img, "compress"):
                img = img.compress(jpeg_quality=int(self.jpeg_quality))
            self._rec.log("world/camera/image/rgb", img)
        if depth_m is not None:
            depth = np.ascontiguousarray(depth_m, dtype=np.float32)
            if depth.ndim != 2:
                raise InputError(f"depth_m must be (H, W), got shape {depth.shape}")
            self._rec.log("world/camera/image/depth", rr.DepthImage(depth, meter=1.0))

    def log_map(self, t: float, occupied_points: np.ndarray, radius_m: float = 0.025) -> None:
        """Occupied voxel centres (N, 3), world ENU; replaces the previous map at this time."""
        self._at(t)
        pts = _points(occupied_points, 3, "occupied_points")
        self._rec.log("world/map", rr.Points3D(pts, colors=_height_colours(pts[:, 2]), radii=float(radius_m)))

    def log_paths(self, t: float, true_xyz: np.ndarray | None, est_xyz: np.ndarray | None) -> None:
        """The paths flown so far, (N, 3) each; rows with non-finite values are dropped."""
        self._at(t)
        for name, arr, colour in (("true", true_xyz, (31, 119, 180)), ("estimate", est_xyz, (255, 127, 14))):
            if arr is None:
                continue
            pts = _points(arr, 3, f"{name}_xyz")
            pts = pts[np.isfinite(pts).all(axis=1)]
            if len(pts) >= 2:
                self._rec.log(f"world/path/{name}", rr.LineStrips3D([pts], colors=[colour], radii=0.01))

    def log_frontiers(self, t: float, goals_xy: np.ndarray | None, frontier_cells_xy: np.ndarray | None) -> None:
        """Chosen goals (K, 2), numbered 1..K in order, and the current frontier cells (M, 2), drawn at
        ``frontier_z_m``."""
        self._at(t)
        if goals_xy is not None:
            g = _points(goals_xy, 2, "goals_xy")
            g3 = np.column_stack([g, np.full(len(g), self.frontier_z_m)])
            self._rec.log("world/frontiers/goals", rr.Points3D(g3, colors=[(214, 39, 40)], radii=0.08,
                                                               labels=[str(k + 1) for k in range(len(g))]))
        if frontier_cells_xy is not None:
            c = _points(frontier_cells_xy, 2, "frontier_cells_xy")
            c3 = np.column_stack([c, np.full(len(c), self.frontier_z_m)])
            self._rec.log("world/frontiers/cells", rr.Points3D(c3, colors=[(148, 103, 189)], radii=0.02))

    def log_force(self, t: float, position: np.ndarray, force: np.ndarray) -> None:
        """The VFF resultant force (3,) drawn as an arrow from the vehicle position (3,)."""
        self._at(t)
        p = _vector(position, 3, "position")
        f = _vector(force, 3, "force")
        self._rec.log("world/vff/force", rr.Arrows3D(origins=[p], vectors=[f], colors=[(44, 160, 44)]))

    def close(self) -> None:
        """Flush and finish the ``.rrd`` file; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._rec.flush()
        if hasattr(self._rec, "disconnect"):
            self._rec.disconnect()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_rerun(path: Path) -> RerunLogger | None:
    """A ``RerunLogger`` saving to ``path``, or ``None`` (logged) when rerun-sdk is not installed."""
    if rr is None:
        log.warning("Rerun log %s not written: %s", path, _INSTALL_HINT)
        return None
    return RerunLogger(Path(path))
