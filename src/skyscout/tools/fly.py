"""``skyscout sim fly``: a scripted flight with a run folder, a picture and an optional bag."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np

from skyscout.config import Settings
from skyscout.errors import InputError
from skyscout.flight import fly_waypoints, parse_waypoints
from skyscout.messages import Message
from skyscout.report.trajectory import plot_trajectory
from skyscout.runs import RunFolder
from skyscout.sim.groundtruth import occupancy_grid
from skyscout.sim.scene import Scene, load_scene

log = logging.getLogger(__name__)
SURVEY_ALTITUDE_M = 1.0


def default_waypoints(scene: Scene) -> np.ndarray:
    """The scene's ``survey`` path at 1 m (or its first path); raises InputError if it has none."""
    paths = dict(scene.paths or {})
    path = paths.get("survey") or (next(iter(paths.values())) if paths else None)
    if not path:
        raise InputError(f"scene '{scene.name}' has no survey path: give --waypoints 'x,y,z;...'")
    xy = np.asarray(path, dtype=np.float64)
    return np.column_stack([xy, np.full(len(xy), SURVEY_ALTITUDE_M)])


def recorder(write: Callable[[Message], None]) -> Callable[[list[Message]], None]:
    """A flight callback that records each sensor step's messages with its ground truth (>= IMU rate)."""

    def on_messages(msgs: list[Message]) -> None:
        for m in msgs:
            write(m)

    return on_messages


def run_scripted_flight(
    scene_name: str,
    settings: Settings,
    waypoints: str | None,
    *,
    record: bool = False,
    name: str = "fly",
    max_time_s: float = 600.0,
) -> dict[str, Any]:
    """Fly, write ``runs/<name>-<UTC>/`` and return the summary (also written as summary.json)."""
    scene = load_scene(scene_name)
    wps = parse_waypoints(waypoints) if waypoints else default_waypoints(scene)
    run = RunFolder(settings.run.runs_dir, name, settings)
    run.event(0.0, "start", scene=scene.name, seed=settings.run.seed, waypoints=wps.tolist())
    writer = None
    on_messages = None
    if record:
        from skyscout.sources.rosbag import BagWriter

        writer = BagWriter(run.path / "bag")
        writer.__enter__()
        on_messages = recorder(writer.write)
    try:
        result = fly_waypoints(
            scene, settings, wps, run=run, render=record, on_messages=on_messages, max_time_s=max_time_s
        )
    finally:
        if writer is not None:
            writer.__exit__(None, None, None)
        run.close()
    grid = occupancy_grid(scene, SURVEY_ALTITUDE_M, 0.05)
    plot_trajectory(
        run.path / "trajectory.png",
        grid,
        result.trajectory[:, 1:],
        result.estimate[:, 1:],
        wps,
        title=f"{scene.name}: scripted flight, seed {settings.run.seed} (black: obstacles at 1 m, grey: below)",
        low_grid=occupancy_grid(scene, 0.4, 0.05),
    )
    summary = {
        "run_dir": str(run.path),
        "scene": scene.name,
        "seed": settings.run.seed,
        "duration_s": round(result.duration_s, 3),
        "waypoints_reached": result.waypoints_reached,
        "waypoints_total": result.waypoints_total,
        "landed": result.landed,
        "crashed": result.crashed,
        "crash_reason": result.crash_reason,
        "max_hold_error_m": round(result.max_hold_error_m, 4),
        "bag": str(run.path / "bag") if record else None,
    }
    run.write_json("summary.json", summary)
    log.info("run folder: %s", run.path)
    return summary
