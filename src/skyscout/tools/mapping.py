"""``skyscout map``: the whole visual SLAM (§4.1) over a recorded or simulated stream; maps and figures.

The runner owns the source, timing, evaluation and the run folder; the algorithm is ``slam.backend``.
"""

from __future__ import annotations

import json
import logging
import statistics
import time
from typing import Any

import numpy as np

from skyscout.config import Settings
from skyscout.errors import InputError
from skyscout.messages import RgbdFrame
from skyscout.metrics.trajectory import evaluate, optical_to_body, write_tum
from skyscout.runs import RunFolder
from skyscout.slam.backend import SlamBackend, SlamStep
from skyscout.sources.frames import FrameSource, SimFrames, open_frames

log = logging.getLogger(__name__)


def _ate(t: np.ndarray, T: np.ndarray, gt_t: np.ndarray, gt_T: np.ndarray) -> float | None:
    if len(t) < 3 or len(gt_t) < 3:
        return None
    return evaluate(t, optical_to_body(T), gt_t, optical_to_body(gt_T)).ate_rmse_m


def _median(x: list[float]) -> float | None:
    return statistics.median(x) if x else None


def build_map(path: str, settings: Settings, *, max_frames: int | None = None, max_time_s: float = 600.0,
              source: FrameSource | None = None, run: RunFolder | None = None,
              waypoints_m: np.ndarray | None = None) -> tuple[SlamBackend, dict[str, Any]]:
    """Run ``SlamBackend`` over a source; returns the back end (maps in it) and the summary figures."""
    src = source or open_frames(path, settings, max_frames, max_time_s, waypoints_m)
    memory_path = None if run is None else run.path / "memory.db"
    slam = SlamBackend(settings.slam, getattr(src, "intrinsics", None), memory_path)
    steps: list[SlamStep] = []
    loops_log = None if run is None else open(run.path / "loops.jsonl", "a", buffering=1)

    def consume(frame: RgbdFrame, T_world_camera: np.ndarray | None) -> bool:
        if slam.stats.frames == 0 and isinstance(src, SimFrames):
            assert T_world_camera is not None  # the simulator gives its true pose
            slam.start_at(T_world_camera)  # the simulator's world frame: estimates need no alignment
        step = slam.update(frame)
        steps.append(step)
        if step.loop is not None and step.loop.verifications and loops_log is not None:
            loops_log.write(json.dumps({
                "t": round(step.t, 4), "node": step.node_id, "accepted": len(step.loop.links),  # links added
                "candidate": step.loop.candidate_id, "pending": step.loop.pending_id,
                "verified": {str(k): {"inliers": v.inliers, "matches": v.matches, "reason": v.reason}
                             for k, v in step.loop.verifications.items()}}) + "\n")
        return max_frames is None or len(steps) < max_frames

    t0 = time.perf_counter()
    try:
        src.run(consume)
        slam.finish()
    finally:
        if loops_log is not None:
            loops_log.close()
    wall_s = time.perf_counter() - t0
    if not steps:
        raise InputError(f"{path}: no usable RGB-D frames")
    gt_t, gt_T = src.groundtruth()
    node_ids = sorted(slam.node_odometry)
    t_nodes = np.array([slam.node_odometry[i][0] for i in node_ids])
    T_odo = np.array([slam.node_odometry[i][1] for i in node_ids]).reshape(-1, 4, 4)
    poses = slam.memory.poses()
    T_opt = np.array([poses[i] for i in node_ids]).reshape(-1, 4, 4)
    s = slam.stats
    occupied, free = slam.current_map().leaf_counts()
    summary: dict[str, Any] = {
        "frames": len(steps),
        "tracked_ratio": sum(st.pose is not None for st in steps) / len(steps),
        "nodes": len(node_ids),
        "loop_closures": {"hypotheses_verified": s.hypotheses_verified, "accepted": s.loops_accepted,
                          "rejected": s.loops_rejected, "rejections": s.rejections, "pending": s.loops_pending,
                          "unconfirmed": slam.loops.unconfirmed},
        "optimisations": s.optimisations,
        "optimisation_ms_median": _median(s.optimisation_ms),
        "ate_rmse_m_odometry": _ate(t_nodes, T_odo, gt_t, gt_T),
        "ate_rmse_m_optimised": _ate(t_nodes, T_opt, gt_t, gt_T),
        "map_update_ms": _median(s.map_update_ms),
        "map_rebuild_ms_median": _median(s.map_rebuild_ms),
        "node_update_ms_median": _median(s.node_update_ms),
        "working_memory_nodes": len(slam.memory.wm_ids),
        "long_term_memory_nodes": len(slam.memory.ltm_ids),
        "octomap_leaves": {"occupied": occupied, "free": free},
        "occupied_voxels": int(len(slam.current_map().occupied_centres())),
        "similarity": None,
        "completeness": None,
        "wall_s": round(wall_s, 2),
        "source": src.describe(),
    }
    if isinstance(src, SimFrames):
        summary.update(_map_against_groundtruth(slam, src, settings))
    if run is not None:
        write_tum(run.path / "nodes_odometry.tum", t_nodes, T_odo)
        write_tum(run.path / "nodes_optimised.tum", t_nodes, T_opt)
        tracked = [st for st in steps if st.pose is not None]
        if tracked:
            write_tum(run.path / "estimate.tum", np.array([st.t for st in tracked]),
                      np.array([st.pose for st in tracked]))
        if len(gt_t):
            write_tum(run.path / "groundtruth_camera.tum", gt_t, gt_T)
    return slam, summary


def _map_against_groundtruth(slam: SlamBackend, src: SimFrames, settings: Settings) -> dict[str, Any]:
    """Eqs. 17-18 similarity of the 2-D grid and completeness of the 3-D map against the scene's truth."""
    from skyscout.metrics.maps import compare_with_ground_truth, completeness
    from skyscout.sim.groundtruth import observable_surface_voxels, occupancy_grid

    m = settings.slam.mapping
    z = float(np.median(src.waypoints_m[:, 2]))
    cmp = compare_with_ground_truth(slam.grid(), occupancy_grid(src.scene, z, m.resolution_m))
    truth = observable_surface_voxels(src.scene, m.z_min_m, m.z_max_m, m.resolution_m)
    comp = completeness(slam.current_map(), truth, m.resolution_m)
    return {
        "similarity": cmp.similarity.metres,
        "similarity_cells": cmp.similarity.cells,
        "grid_occupied_recall": cmp.occupied_recall,
        "grid_false_occupied": cmp.false_occupied,
        "grid_known_interior": cmp.known_interior,
        "completeness": comp.ratio,
        "completeness_basis": f"observable surface voxels in the {m.z_min_m}-{m.z_max_m} m band",
    }


def run_map(path: str, settings: Settings, *, max_frames: int | None = None, max_time_s: float = 600.0,
            waypoints_m: np.ndarray | None = None) -> dict[str, Any]:
    """``skyscout map``: build and write the maps into ``runs/map-<UTC>/``; return the summary."""
    from skyscout.slam.mapping import save_grid_png, save_map_server

    source = open_frames(path, settings, max_frames, max_time_s, waypoints_m)  # a bad path fails before a folder
    run = RunFolder(settings.run.runs_dir, "map", settings)
    try:
        slam, summary = build_map(path, settings, max_frames=max_frames, max_time_s=max_time_s, run=run,
                                  source=source)
        slam.current_map().save_bt(run.path / "map.bt")
        grid = slam.grid()
        save_map_server(grid, run.path / "map")
        save_grid_png(grid, run.path / "map.png")
        slam.close()
        summary["run_dir"] = str(run.path)
        run.write_json("summary.json", summary)
    finally:
        run.close()
    return summary


