"""Depth images ray-cast from axis-aligned boxes: exact geometry for the planner's and the map's tests."""

from __future__ import annotations

import math

import numpy as np

from skyscout.messages import CameraIntrinsics

Box = tuple[tuple[float, float, float], tuple[float, float, float]]  # (lo, hi) world corners, metres

# the simulator's camera: 640 x 480, 58 deg vertical field of view (sim.camera)
SIM_K = CameraIntrinsics(640, 480, 240 / math.tan(math.radians(29.0)), 240 / math.tan(math.radians(29.0)), 319.5, 239.5)


def R_world_camera(yaw_rad: float) -> np.ndarray:
    """(3, 3) rotation of a level camera facing ENU yaw ``yaw_rad`` (optical frame: x right, y down, z forward)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]])


def render_boxes(boxes: list[Box], cam_xyz: tuple[float, float, float], yaw_rad: float,
                 K: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(depth (H, W) float32 m along the optical axis, R_world_camera) of ``boxes`` seen by a level camera
    at ``cam_xyz`` facing ``yaw_rad``; 0 where no box is hit."""
    R = R_world_camera(yaw_rad)
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    d = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, float)], axis=-1) @ R.T
    o = np.asarray(cam_xyz, float)
    depth = np.full((K.height, K.width), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo, hi in boxes:
            t1 = (np.asarray(lo) - o) / d
            t2 = (np.asarray(hi) - o) / d
            near = np.nanmax(np.minimum(t1, t2), axis=-1)
            far = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (far >= near) & (far > 0)
            depth = np.where(hit & (near < depth), np.maximum(near, 0.0), depth)
    depth[~np.isfinite(depth)] = 0.0  # the ray's optical z is its parameter: d has z = 1
    return depth.astype(np.float32), R


def door_wall(width_m: float, centre_x_m: float = 0.0, y_m: float = 1.0) -> list[Box]:
    """A 0.2 m wall at y in [y_m, y_m + 0.2] with a door x in centre -/+ w/2 up to z = 2.1 m."""
    a, b = centre_x_m - width_m / 2, centre_x_m + width_m / 2
    return [((-6.0, y_m, 0.0), (a, y_m + 0.2, 2.7)), ((b, y_m, 0.0), (6.0, y_m + 0.2, 2.7)),
            ((a, y_m, 2.1), (b, y_m + 0.2, 2.7))]
