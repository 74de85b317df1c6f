"""``skyscout odometry``: run the F2M visual odometry on a TUM folder, a recorded bag or a simulated flight.

The runner owns the data source, timing, evaluation and output; the algorithm is ``slam.odometry``.
Ground truth is always the pose of the camera's optical frame, ``T_world_camera``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skyscout.config import Settings
from skyscout.errors import InputError
from skyscout.messages import RgbdFrame
from skyscout.metrics.trajectory import evaluate, optical_to_body, write_tum
from skyscout.runs import RunFolder
from skyscout.slam.odometry import OdometryResult, RgbdOdometry
from skyscout.sources.frames import FrameSource, SimFrames, open_frames

log = logging.getLogger(__name__)


@dataclass
class OdometryTrack:
    """What the odometry produced over a stream, with the time spent in it and in the whole loop."""

    results: list[OdometryResult] = field(default_factory=list)
    odometry_s: float = 0.0
    odometry_cpu_s: float = 0.0  # process CPU time (all threads): a figure a shared machine does not inflate
    loop_s: float = 0.0
    gt_times: list[float] = field(default_factory=list)
    gt_poses: list[np.ndarray] = field(default_factory=list)
    source: dict[str, Any] = field(default_factory=dict)

    def add(self, odo: RgbdOdometry, frame: RgbdFrame) -> OdometryResult:
        t0, c0 = time.perf_counter(), time.process_time()
        r = odo.update(frame)
        self.odometry_s += time.perf_counter() - t0
        self.odometry_cpu_s += time.process_time() - c0
        self.results.append(r)
        return r

    @property
    def tracked(self) -> list[OdometryResult]:
        return [r for r in self.results if r.pose is not None]


def track(path: str, settings: Settings, max_frames: int | None = None, max_time_s: float = 600.0,
          source: FrameSource | None = None, waypoints_m: np.ndarray | None = None) -> OdometryTrack:
    """Run the odometry over a source (``open_frames`` of ``path`` unless ``source`` is given)."""
    src = source or open_frames(path, settings, max_frames, max_time_s, waypoints_m)
    odo = RgbdOdometry(settings.slam.odometry, getattr(src, "intrinsics", None))
    out = OdometryTrack()

    def consume(frame: RgbdFrame, T_world_camera: np.ndarray | None) -> bool:
        if odo.frames == 0 and isinstance(src, SimFrames):
            assert T_world_camera is not None  # the simulator gives its true pose
            odo.start_at(T_world_camera)  # start in the world frame: the estimate needs no alignment
        out.add(odo, frame)
        return max_frames is None or len(out.results) < max_frames

    t0 = time.perf_counter()
    src.run(consume)
    out.loop_s = time.perf_counter() - t0
    times, poses = src.groundtruth()
    out.gt_times, out.gt_poses = list(times), list(poses)
    out.source = src.describe()
    return out


def track_simulation(scene_name: str, settings: Settings, max_frames: int | None = None,
                     waypoints: np.ndarray | None = None, max_time_s: float = 600.0) -> OdometryTrack:
    """Fly the scene's survey path (or ``waypoints``) and track the camera stream online."""
    return track("sim:" + scene_name, settings, max_frames,
                 source=SimFrames(scene_name, settings, waypoints, max_time_s))


def summarize(track: OdometryTrack) -> dict[str, Any]:
    """The issue's figures: frames, tracked_ratio, ATE, RPE, per-axis RMSE, fps, resets (+ extras)."""
    n = len(track.results)
    tracked = track.tracked
    out: dict[str, Any] = {
        "frames": n,
        "tracked_ratio": len(tracked) / n if n else 0.0,
        "ate_rmse_m": None,
        "rpe_trans_m_per_s": None,
        "rpe_rot_deg_per_s": None,
        "rmse_axes": None,
        "alignment": None,  # how the estimate was aligned to the ground truth (metrics.trajectory.evaluate)
        "fps": n / track.odometry_s if track.odometry_s > 0 else None,
        "fps_loop": n / track.loop_s if track.loop_s > 0 else None,
        "fps_cpu": n / track.odometry_cpu_s if track.odometry_cpu_s > 0 else None,
        "resets": tracked[-1].reset_counter if tracked else 0,
        "lost_frames": n - len(tracked),
        "keyframes": sum(r.keyframe for r in track.results),
        "median_inliers": float(np.median([r.inliers for r in tracked])) if tracked else 0.0,
        "source": track.source,
    }
    if track.results:
        out["resets"] = max(r.reset_counter for r in track.results)
    if len(tracked) >= 3 and len(track.gt_times) >= 3:
        # camera poses with FLU axes so roll/pitch/yaw are the vehicle's (Table 4); positions unchanged
        m = evaluate(np.array([r.t for r in tracked]), optical_to_body(np.array([r.pose for r in tracked])),
                     np.array(track.gt_times), optical_to_body(np.array(track.gt_poses)), n_frames=n)
        out.update(
            ate_rmse_m=m.ate_rmse_m,
            ate_max_m=m.ate_max_m,
            rpe_trans_m_per_s=m.rpe_trans_m_s,
            rpe_rot_deg_per_s=m.rpe_rot_deg_s,
            rmse_axes={"x_m": m.rmse_x_m, "y_m": m.rmse_y_m, "z_m": m.rmse_z_m, "roll_deg": m.rmse_roll_deg,
                       "pitch_deg": m.rmse_pitch_deg, "yaw_deg": m.rmse_yaw_deg},
            alignment=m.alignment,
        )
    return out


def run_odometry(path: str, settings: Settings, *, max_frames: int | None = None, write_run: bool = True,
                 max_time_s: float = 600.0, waypoints_m: np.ndarray | None = None) -> dict[str, Any]:
    """Track, evaluate and (by default) write ``runs/odometry-<UTC>/`` with TUM trajectories and summary.json."""
    if max_frames is not None and max_frames < 1:
        raise InputError("--max-frames must be >= 1")
    result = track(path, settings, max_frames, max_time_s, waypoints_m=waypoints_m)
    if not result.results:
        raise InputError(f"{path}: no usable RGB-D frames")
    summary = summarize(result)
    if write_run:
        run = RunFolder(settings.run.runs_dir, "odometry", settings)
        tracked = result.tracked
        if tracked:
            write_tum(run.path / "estimate.tum", np.array([r.t for r in tracked]), np.array([r.pose for r in tracked]))
        if result.gt_times:
            write_tum(run.path / "groundtruth_camera.tum", np.array(result.gt_times), np.array(result.gt_poses))
        with open(run.path / "frames.csv", "w") as fh:  # per-frame quality (inliers, ratio) and loss reasons
            fh.write("t,lost,quality,inliers,matches,features,keyframe,reset_counter,reason\n")
            for r in result.results:
                fh.write(f"{r.t:.6f},{int(r.lost)},{r.quality:.4f},{r.inliers},{r.matches},{r.features},"
                         f"{int(r.keyframe)},{r.reset_counter},{r.reason}\n")
        summary["run_dir"] = str(run.path)
        run.write_json("summary.json", summary)
        run.close()
    return summary
