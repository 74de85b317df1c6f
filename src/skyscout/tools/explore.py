"""``skyscout explore``: the whole dissertation system (§4.3-4.5, §5.2.2) flown closed loop in the simulator.

The runner feeds the NavStack from the simulator, sends the stack's pose to the simulated flight controller
(which sees only what the stack sends it), runs the mission, and writes the run folder: ``metrics.json``,
``trajectory.csv``, ``goals.jsonl``, ``waypoints.csv``, ``timings.csv``, ``map.*``, ``groundtruth_map.*``,
``map.bt`` and ``report.html``.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import resource
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from skyscout.config import Settings
from skyscout.errors import AutopilotError, InputError, SceneError
from skyscout.flight import SimFlight, SimSource, SimVisionLink, groundtruth_vision
from skyscout.geometry import matrix_to_euler, yaw_of
from skyscout.loop import EverySteps, SensorStep, run_loop
from skyscout.messages import GroundTruth, PoseEstimate, RgbdFrame
from skyscout.metrics.mission_log import MissionLog, pose_rmse
from skyscout.mission import Mission, Phase
from skyscout.runs import RunFolder
from skyscout.sim.groundtruth import distance_to_boxes, object_boxes, observable_surface_voxels, occupancy_grid
from skyscout.sim.scene import Scene, load_scene
from skyscout.stack import Estimator, FrameOutput, NavStack, PlanningPose

log = logging.getLogger(__name__)

def check_takeoff(scene: Scene, altitude_m: float, radius_m: float) -> None:
    """SceneError when something is within ``radius_m`` (the vehicle's, ``planning.vff.vehicle_radius_m``)
    of the vertical climb above the spawn."""
    z = np.linspace(0.15, altitude_m + 0.3, 12)
    pts = np.column_stack([np.full_like(z, scene.spawn.x), np.full_like(z, scene.spawn.y), z])
    d = distance_to_boxes(pts, object_boxes(scene))
    if np.min(d) < radius_m:
        k = int(np.argmin(d))
        raise SceneError(f"scene '{scene.name}': the drone cannot take off at the spawn ({scene.spawn.x}, "
                         f"{scene.spawn.y}): an obstacle is {d[k]:.2f} m from the climb at z = {z[k]:.2f} m "
                         f"(needs {radius_m} m)")


class _Progress:
    """A rich progress line on a terminal; a plain log line every 10 simulated seconds otherwise."""

    def __init__(self, max_time_s: float) -> None:
        self._tty = sys.stderr.isatty()
        self._next = 0.0
        self._bar = None
        if self._tty:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._bar = Progress(TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(), transient=True)
            self._task = self._bar.add_task("explore", total=max_time_s)
            self._bar.start()

    def update(self, t: float, phase: str, coverage: float | None) -> None:
        cov = "-" if coverage is None else f"{100 * coverage:.0f} %"
        text = f"{phase:<8} coverage {cov:>5}  t = {t:6.1f} s"
        if self._bar is not None:
            self._bar.update(self._task, completed=t, description=text)
        elif t >= self._next:
            self._next = t + 10.0
            log.info("%s", text)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


class _ExploreRecorder:
    """What an explore run keeps while it flies: the mission log at 10 Hz (truth, the pose planned from, the
    fusion's and the SLAM's), the height block's error, the 2-D coverage once a second, the progress line and
    the optional rerun views."""

    def __init__(self, source: Any, stack: NavStack, mission_now: Callable[[], Mission | None], settings: Settings,
                 gt_slice: Any, max_time_s: float, rr: Any = None) -> None:
        self.source, self.stack, self.mission_now, self.rr, self.gt_slice = source, stack, mission_now, rr, gt_slice
        self.estimator = stack.estimator
        self.log = MissionLog()
        self.height_err: list[float] = []
        self.progress = _Progress(max_time_s)
        self.coverage: float | None = None
        self._every = max(1, round(settings.sim.physics_rate_hz / 10.0))  # 10 Hz rows

    def on_frame(self, step: SensorStep, frame: RgbdFrame, out: FrameOutput) -> None:
        if self.rr is not None and step.groundtruth is not None:
            self.rr.log_frame(frame.t, frame.rgb, frame.depth_m, step.groundtruth.T_world_body @
                              self.stack.T_body_camera, frame.intrinsics)

    def on_step(self, step: SensorStep, pose: PlanningPose | None) -> None:
        k = step.index
        if pose is None or k % self._every:
            return
        stack, mission = self.stack, self.mission_now()
        if mission is None:  # waiting for the vehicle to be ready
            return
        T_true = self.source.truth().T_world_body
        self.log.append(**_record(step.t, T_true, pose, stack, self.estimator))
        h = stack.last_height
        if h is not None and abs(h.t - step.t) < 0.1 and mission.phase in (Phase.EXPLORE, Phase.RETURN):
            self.height_err.append(h.height_m - T_true[2, 3])
        if stack.grid is not None and k % (self._every * 10) == 0:
            from skyscout.metrics.maps import align_grid

            aligned = align_grid(stack.grid, self.gt_slice).data
            inside = self.gt_slice.inside
            self.coverage = float((aligned[inside] != -1).sum()) / max(int(inside.sum()), 1)
        if self.rr is not None and k % (self._every * 10) == 0:
            _log_rerun(self.rr, step.t, stack, mission, self.log, map_too=k % (self._every * 20) == 0)
        self.progress.update(step.t, mission.phase.value, self.coverage)


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C during a flight, after the partial run was evaluated and written to ``run_dir``."""

    def __init__(self, run_dir: Path, t_s: float) -> None:
        super().__init__(f"interrupted at t = {t_s:.1f} s")
        self.run_dir, self.t_s = run_dir, t_s


@dataclass
class _Parts:
    """The loop's parts for one flight controller, and what the evaluation needs of them."""

    source: Any  # SensorSource
    link: Any  # VisionLink
    mission: Any  # LoopMission
    schedule: EverySteps
    sim: Any  # the Simulator (crash, time)
    mission_now: Callable[[], Mission | None]  # the §5.2.2 mission once it exists
    close: Callable[[], None]
    extra: Callable[[], dict[str, Any]]  # metrics of the flight controller
    autopilot: Any = None  # a MavlinkAutopilot (ArduPilot): landed after the loop if still armed


def _sim_parts(scene: Scene, settings: Settings, run: RunFolder, stack: NavStack, max_time_s: float) -> _Parts:
    """The simulated flight controller (autopilot/sim.py) on the simulator's physics."""
    mc = settings.mission

    def vision(gt: GroundTruth) -> PoseEstimate | None:
        return stack.pose_for_autopilot(gt.t)

    flight = SimFlight(scene, settings, run=run, render=True,
                       vision=groundtruth_vision if stack.estimator == "groundtruth" else vision)
    home = np.array([scene.spawn.x, scene.spawn.y, mc.takeoff_altitude_m])
    mission = Mission(stack, flight.autopilot, mc, home, math.radians(scene.spawn.yaw_deg), on_event=run.event)
    every = EverySteps(max(1, round(settings.sim.physics_rate_hz / 100.0)))  # the mission at 100 Hz
    return _Parts(SimSource(flight, max_time_s), SimVisionLink(flight), mission, every, flight.sim,
                  lambda: mission, flight.close, dict)


def _ardupilot_parts(scene: Scene, settings: Settings, run: RunFolder, stack: NavStack, max_time_s: float,
                     sitl_binary_path: Path | None) -> _Parts:
    """ArduPilot SITL on the simulator's physics (JSON, lock-step), the pose as ODOMETRY over MAVLink, the
    mission's commands as GUIDED targets: ArduPilot's EKF3, position controller and failsafes fly."""
    from skyscout.autopilot.ardupilot_sitl import start_sitl_flight
    from skyscout.tools.fly_live import ReadyGate

    def vision(step: SensorStep) -> PoseEstimate | None:
        if stack.estimator == "groundtruth":
            return PoseEstimate(step.t, step.groundtruth.T_world_body) if step.groundtruth is not None else None
        return stack.pose_for_autopilot(step.t)

    sf = start_sitl_flight(scene, settings, run.path, max_time_s, sitl_binary_path, vision)
    mc = settings.mission
    home = np.array([scene.spawn.x, scene.spawn.y, mc.takeoff_altitude_m])
    made: list[Mission] = []

    def make_mission() -> Mission:
        made.append(Mission(stack, sf.autopilot, mc, home, math.radians(scene.spawn.yaw_deg), on_event=run.event))
        return made[0]

    gate = ReadyGate(sf.autopilot, stack, settings, "explore", run, make_mission=make_mission, relative_clock=False)
    return _Parts(sf.source, sf.link, gate, EverySteps(max(1, round(settings.sim.physics_rate_hz / 100.0))),
                  sf.source.sim, lambda: made[0] if made else None, sf.close, sf.metrics, autopilot=sf.autopilot)


def run_explore(scene_name: str, settings: Settings, *, estimator: Estimator = "full", use_height: bool = True,
                max_time_s: float = 600.0, rerun_path: Path | None = None, report: bool = True,
                autopilot: Literal["sim", "ardupilot"] = "sim", sitl_binary: Path | None = None) -> dict[str, Any]:
    """Fly the mission; return ``metrics.json``'s object (also written into ``runs/explore-<UTC>/``).

    ``autopilot``: the simulated flight controller, or ArduPilot SITL on the simulator's physics
    (``sitl_binary``, else $SKYSCOUT_SITL_BINARY)."""
    if not max_time_s > 0:
        raise InputError(f"--max-time must be more than 0 simulated seconds, not {max_time_s:g}")
    scene = load_scene(scene_name)
    mc = settings.mission
    check_takeoff(scene, mc.takeoff_altitude_m, settings.planning.vff.vehicle_radius_m)
    if autopilot == "ardupilot":
        from skyscout.autopilot.ardupilot_sitl import sitl_binary as find_binary

        find_binary(sitl_binary)  # a missing binary fails before a run folder exists
    sim_cfg = settings.sim.model_copy(update={"camera": settings.sim.camera.model_copy(
        update={"rate_hz": mc.camera_rate_hz})})  # the mission's camera rate (see MissionConfig)
    if autopilot == "ardupilot":  # the physics at SITL's frame rate (lock-step: one MuJoCo step per frame)
        sim_cfg = sim_cfg.model_copy(update={"physics_rate_hz": float(settings.hardware.sitl.rate_hz)})
    settings = settings.model_copy(update={"autopilot": settings.autopilot.model_copy(
        update={"max_speed_m_s": mc.speed_m_s}), "sim": sim_cfg})  # the documented speed limit of the mission
    run = RunFolder(settings.run.runs_dir, "explore", settings)
    run.event(0.0, "start", scene=scene.name, seed=settings.run.seed, estimator=estimator, height_block=use_height,
              autopilot=autopilot)
    stack = NavStack(settings, estimator=estimator, use_height=use_height)
    from skyscout.explore.frontiers import warmup
    from skyscout.planning.route import warmup as warmup_route

    warmup()  # compile the WFD kernel before the clock matters
    warmup_route()  # and the route's wavefront
    rr = None
    if rerun_path is not None:
        from skyscout.report.rerun_log import open_rerun

        rr = open_rerun(rerun_path)
    try:
        parts = (_sim_parts(scene, settings, run, stack, max_time_s) if autopilot == "sim"
                 else _ardupilot_parts(scene, settings, run, stack, max_time_s, sitl_binary))
    except BaseException as exc:  # noqa: BLE001 - the run folder records why it ended, then the error goes on
        run.event(0.0, "error", detail=str(exc), type=type(exc).__name__)
        stack.close()
        run.close()
        raise
    gt_slice = occupancy_grid(scene, mc.takeoff_altitude_m, settings.slam.mapping.resolution_m)
    recorder = _ExploreRecorder(parts.source, stack, parts.mission_now, settings, gt_slice, max_time_s, rr)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    interrupted_at: float | None = None
    try:  # fly
        try:
            run_loop(parts.source, stack, link=parts.link, mission=parts.mission, schedule=parts.schedule,
                     recorder=recorder)
        except KeyboardInterrupt:  # Ctrl-C: keep what was flown (map, metrics, report), then say so
            interrupted_at = float(parts.sim.t)
            log.warning("interrupted at t = %.1f s: evaluating and writing the partial run", interrupted_at)
            run.event(interrupted_at, "interrupted")
        ap = parts.autopilot
        if ap is not None and interrupted_at is None and ap.state().armed and parts.sim.crash is None:  # land
            log.info("mission over while armed: LAND")
            ap.land()
            ap.wait_disarmed()
    finally:
        recorder.progress.close()
        if parts.autopilot is not None:
            for e in parts.autopilot.event_log:
                run.event(e.t, e.kind, detail=e.detail)  # ArduPilot's modes, STATUSTEXTs, failsafes
        parts.close()
        if rr is not None:
            rr.close()
    wall_s = time.perf_counter() - wall0
    cpu_s = time.process_time() - cpu0
    final_map = stack.finish()  # evaluate
    from skyscout.slam.mapping import project_grid

    grid = project_grid(final_map) if final_map.tree.size() > 0 else None  # one projection for metrics and files
    mission = parts.mission_now()
    if mission is None:
        raise AutopilotError("the vehicle never became ready: no mission was flown (events.jsonl has why)")
    flown = _Flown(scene, settings, parts.sim, mission, stack, final_map, grid, recorder.log, recorder.height_err,
                   wall_s, cpu_s)
    metrics = {**_metrics(flown), **parts.extra()}
    if interrupted_at is not None:
        metrics["interrupted_at_s"] = interrupted_at
    _write_files(run, stack, mission, grid, final_map, recorder.log, gt_slice)  # write
    # after the flight: the final map re-assembly (full mode), the evaluation and the files, not in wall_time_s
    metrics["post_flight_s"] = time.perf_counter() - wall0 - wall_s
    stack.close()
    run.write_json("metrics.json", metrics)
    run.close()
    if report:
        try:
            from skyscout.report.mission import write_mission_report

            write_mission_report(run.path)
        except ImportError:
            log.warning("report.html not written: skyscout.report.mission is not available")
    metrics["run_dir"] = str(run.path)
    if interrupted_at is not None:
        raise RunInterrupted(run.path, interrupted_at)
    return metrics


def _record(t: float, T_world_body: np.ndarray, pose: PlanningPose, stack: NavStack,
            estimator: str) -> dict[str, float]:
    """One ``MissionLog`` row: the truth, the pose the mission planned from (no position before the fusion
    starts), the fused roll and pitch (full estimator) and the last SLAM pose given to the fusion."""
    roll, pitch, _ = matrix_to_euler(T_world_body[:3, :3])
    row = {"t": t, "x_true": T_world_body[0, 3], "y_true": T_world_body[1, 3], "z_true": T_world_body[2, 3],
           "yaw_true": yaw_of(T_world_body), "roll_true": roll, "pitch_true": pitch}
    pos = pose.position_m
    if pos is not None:
        row.update(x_est=pos[0], y_est=pos[1], z_est=pos[2], yaw_est=pose.yaw_rad)
    fused = stack.fused_state(t) if estimator == "full" else None
    if fused is not None:
        r, p, _ = fused.euler_rad
        row.update(roll_est=r, pitch_est=p)
    v = stack.last_vision
    if v is not None:
        row.update(x_slam=v.T_world_body[0, 3], y_slam=v.T_world_body[1, 3], z_slam=v.T_world_body[2, 3],
                   yaw_slam=yaw_of(v.T_world_body))
    return row


def _log_rerun(rr: Any, t: float, stack: NavStack, mission: Mission, log_: MissionLog, *,
               map_too: bool) -> None:
    """Once a second: the paths so far, chosen goals, frontier cells and the VFF force; every 2 s the 3-D map."""
    est = log_.rows(("x_est", "y_est", "z_est"))
    rr.log_paths(t, log_.rows(("x_true", "y_true", "z_true")), est)
    goals = np.array([g["goal_xy"] for g in mission.counters.goals], dtype=np.float64).reshape(-1, 2)
    cells = None
    fr, grid = stack.last_frontiers, stack.grid
    if fr is not None and grid is not None and fr.frontiers:
        rc = np.concatenate([f.cells for f in fr.frontiers])
        xs, ys = grid.cell_centres()
        cells = np.column_stack([xs[rc[:, 1]], ys[rc[:, 0]]])
    rr.log_frontiers(t, goals, cells)
    step = stack.last_vff
    if step is not None and len(est) and np.all(np.isfinite(est[-1])):
        rr.log_force(t, est[-1], step.force)
    if map_too:
        rr.log_map(t, stack.map3d.occupied_centres())


@dataclass(frozen=True)
class _Flown:
    """Everything an explore run's evaluation reads, by name."""

    scene: Scene
    settings: Settings
    sim: Any  # the Simulator: crash, flight time
    mission: Mission
    stack: NavStack
    final_map: Any  # OccupancyMap3D, maximum likelihood
    grid: Any  # its 2-D projection (OccupancyGrid2D), None for an empty map
    log: MissionLog
    height_err: list[float]  # height block minus truth, m, while exploring and returning
    wall_s: float
    cpu_s: float


def _metrics(f: _Flown) -> dict[str, Any]:
    """metrics.json's object: the §5.1 map and pose figures, the mission's counters, compute time."""
    from skyscout.metrics.maps import compare_with_ground_truth, completeness

    scene, settings, sim_, mission, stack, final_map, grid, log_ = (f.scene, f.settings, f.sim, f.mission,
                                                                    f.stack, f.final_map, f.grid, f.log)
    estimator, use_height, height_err, wall_s, cpu_s = (stack.estimator, stack.use_height, f.height_err, f.wall_s,
                                                        f.cpu_s)

    mc, m = settings.mission, settings.slam.mapping
    z = mc.takeoff_altitude_m
    c = mission.counters
    sim: dict[str, float | bool | None] = {"similarity": None, "complete": False, "completeness": None,
                                           "completeness_2vox": None, "coverage_2d": None}
    if grid is not None:
        cmp = compare_with_ground_truth(grid, occupancy_grid(scene, z, m.resolution_m))
        truth = observable_surface_voxels(scene, max(m.z_min_m, z - 0.5), z + 0.5, m.resolution_m)
        occupied = final_map.occupied_centres()  # one pass over the leaves for both figures
        comp = completeness(occupied, truth, m.resolution_m)
        loose = completeness(occupied, truth, m.resolution_m, tolerance_m=2 * m.resolution_m)
        from skyscout.metrics.maps import align_grid

        gt_slice = occupancy_grid(scene, z, m.resolution_m)
        inside = gt_slice.inside
        seen = align_grid(grid, gt_slice).data[inside] != -1
        sim = {"similarity": cmp.similarity.metres, "complete": comp.complete(0.95), "completeness": comp.ratio,
               # beside the strict one-voxel figure: two voxels (a map 5-10 cm off by SLAM drift still counts),
               # and the share of the interior's 2-D cells the final grid has observed (free or occupied)
               "completeness_2vox": loose.ratio, "coverage_2d": float(seen.sum()) / max(int(inside.sum()), 1)}
    rmse_cm: dict[str, float | None] = {"x": None, "y": None, "z": None}
    rmse_deg: dict[str, float | None] = {"roll": None, "pitch": None, "yaw": None}
    if estimator == "full":  # Table 4 is the full estimator's; the groundtruth mode plans from the truth
        rmse_cm, rmse_deg = pose_rmse(log_)
    blocks: dict[str, list[float]] = {}
    for _, name, ms in stack.timings:
        blocks.setdefault(name, []).append(ms)
    crash = sim_.crash
    done = c.explore_done_s
    return {
        "scene": scene.name,
        "seed": settings.run.seed,
        "estimator": estimator,
        "height_block": use_height,
        "exploration_time_s": None if done is None or c.explore_started_s is None else done - c.explore_started_s,
        "complete": bool(sim["complete"]),
        "completeness": sim["completeness"],
        "completeness_2vox": sim["completeness_2vox"],
        "coverage_2d": sim["coverage_2d"],
        "similarity": sim["similarity"],
        "crashed": crash is not None,
        "crash_reason": None if crash is None else crash.reason,
        "rmse_cm": rmse_cm,
        "rmse_deg": rmse_deg,
        "height_error_cm": float(100 * np.sqrt(np.mean(np.square(height_err)))) if height_err else None,
        "block_ms": {k: statistics.median(v) for k, v in sorted(blocks.items())},
        "block_ms_p95": {k: float(np.percentile(v, 95)) for k, v in sorted(blocks.items())},
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "cpu_percent": 100.0 * cpu_s / wall_s if wall_s > 0 else None,
        "flight_time_s": sim_.t,
        "wall_time_s": wall_s,
        "mission_phase": mission.phase.value,
        "returned_home": mission.phase == Phase.DONE and c.explore_done_s is not None,
        "frontiers_chosen": len(c.goals),
        "routes_failed": mission.routes_failed,
        "unreachable_goals": len(mission.selector.unreachable_goals),
        "goals_given_up": c.given_up,
        "exploration_complete": c.exploration_complete,
        "frontiers_abandoned": c.frontiers_abandoned,
        "frontiers_unreachable": [f for f in c.frontiers_left if f["status"] == "unreachable"],
        "goals_unreachable_on_way": c.unreachable_on_way,
        "goal_timeouts": c.goal_timeouts,
        "reactive_stops": c.reactive_stops,
        "reactive_stops_per_min": 60.0 * c.reactive_stops / sim_.t if sim_.t > 0 else None,
        "stalls": stack.vff.stats.stalls,
        "escapes": stack.vff.stats.escapes,
        "odometry_losses": c.odometry_losses,
        "odometry_flaky_holds": c.flaky_holds,
        "odometry_lost_frames": None if stack.slam is None else stack.slam.odometry.lost_frames,
        "odometry_resets": None if stack.slam is None else stack.slam.odometry.reset_counter,
        "odometry_recoveries": None if stack.slam is None else stack.slam.odometry.recoveries,
        "odometry_recovered": c.recovered,
        "landed_on_odometry_loss": c.landed_on_loss,
        "loop_closures": None if stack.slam is None else stack.slam.stats.loops_accepted,
        "loop_closures_unconfirmed": None if stack.slam is None else stack.slam.loops.unconfirmed,  # rule V3
        "speed_limit_m_s": settings.mission.speed_m_s,
        "cores": len(os.sched_getaffinity(0)),
    }


def _write_files(run: RunFolder, stack: NavStack, mission: Mission, grid: Any, final_map: Any,
                 log_: MissionLog, gt_slice: Any) -> None:
    from skyscout.metrics.maps import ground_truth_grid
    from skyscout.slam.mapping import save_grid_png, save_map_server

    p = run.path
    with open(p / "trajectory.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        names = ["x_true", "y_true", "z_true", "yaw_true", "x_est", "y_est", "z_est", "yaw_est",
                 "x_slam", "y_slam", "z_slam", "yaw_slam"]  # est = the fused pose sent to the autopilot
        w.writerow(["t", *names])
        for t, *values in log_.rows(["t", *names]):
            w.writerow([f"{t:.3f}"] + ["" if not math.isfinite(v) else f"{v:.4f}" for v in values])
    with open(p / "goals.jsonl", "w") as fh:
        for g in mission.counters.goals:
            fh.write(json.dumps(g) + "\n")
    with open(p / "waypoints.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "x", "y", "z", "yaw", "status"])
        for t, x, y, z, yaw, status in mission.counters.waypoints:
            w.writerow([f"{t:.3f}", f"{x:.4f}", f"{y:.4f}", f"{z:.4f}", f"{yaw:.4f}", status])
    with open(p / "timings.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "block", "ms"])
        for t, name, ms in stack.timings:
            w.writerow([f"{t:.3f}", name, f"{ms:.4f}"])
    save_map_server(ground_truth_grid(gt_slice), p / "groundtruth_map")
    if stack.grid is not None:  # the planner's own grid at the end: what the last frontiers and routes saw
        save_map_server(stack.grid, p / "planner_grid")
    if grid is not None:
        save_map_server(grid, p / "map")
        save_grid_png(grid, p / "map.png")
        final_map.save_bt(p / "map.bt")
