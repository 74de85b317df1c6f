"""The trajectory over the ground-truth 2-D map: the scripted flight's picture."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from skyscout.sim.groundtruth import GroundTruthGrid  # noqa: E402


def plot_trajectory(
    path: Path,
    grid: GroundTruthGrid,
    trajectory_xyz: np.ndarray,
    estimate_xyz: np.ndarray | None = None,
    waypoints_xyz: np.ndarray | None = None,
    title: str = "",
    low_grid: GroundTruthGrid | None = None,
) -> Path:
    """Write a PNG: obstacles at flight height (black), lower ones (grey, from ``low_grid`` of the same
    extent), true path, estimated path, waypoints. Arrays (N, 3) world ENU."""
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    h, w = grid.occupied.shape
    x0, y0 = grid.origin_xy_m
    r = grid.resolution_m
    image = np.where(grid.occupied, 0.0, 1.0)
    if low_grid is not None and low_grid.occupied.shape == grid.occupied.shape:
        image = np.where(low_grid.occupied & ~grid.occupied, 0.6, image)
    ax.imshow(
        image,
        cmap="gray",
        vmin=0,
        vmax=1,
        origin="lower",
        extent=(x0, x0 + w * r, y0, y0 + h * r),
        interpolation="nearest",
    )
    ax.plot(trajectory_xyz[:, 0], trajectory_xyz[:, 1], "-", color="tab:blue", lw=1.5, label="ground truth")
    if estimate_xyz is not None and len(estimate_xyz):
        ax.plot(estimate_xyz[:, 0], estimate_xyz[:, 1], "--", color="tab:orange", lw=1, label="autopilot estimate")
    if waypoints_xyz is not None and len(waypoints_xyz):
        ax.plot(waypoints_xyz[:, 0], waypoints_xyz[:, 1], "o", color="tab:red", ms=5, label="waypoints")
    if len(trajectory_xyz):
        ax.plot(*trajectory_xyz[0, :2], "^", color="tab:green", ms=9, label="take-off")
    ax.set_xlabel("x [m] (ENU)")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8, framealpha=0.8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
