"""``skyscout sim fly``: a scripted flight with a run folder, a picture and an optional bag."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from skyscout.config import Settings
from skyscout.errors import InputError
from skyscout.flight import FlightResult, fly_waypoints, parse_waypoints
from skyscout.loop import SensorStep
from skyscout.messages import Message, PoseEstimate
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


def check_waypoints_in_scene(scene: Scene, waypoints_m: np.ndarray) -> None:
    """InputError naming the first waypoint (N, 3) outside the scene's floor or above its walls."""
    (cx, cy), (sx, sy) = scene.floor.centre, scene.floor.size
    for i, (x, y, z) in enumerate(waypoints_m):
        if not (abs(x - cx) <= sx / 2 and abs(y - cy) <= sy / 2):
            raise InputError(f"waypoint {i + 1} ({x:g}, {y:g}, {z:g}) is outside scene '{scene.name}' (its floor "
                             f"spans x {cx - sx / 2:g}..{cx + sx / 2:g}, y {cy - sy / 2:g}..{cy + sy / 2:g})")
        if z >= scene.wall_height_m:
            raise InputError(f"waypoint {i + 1} ({x:g}, {y:g}, {z:g}) is above the walls of scene '{scene.name}' "
                             f"({scene.wall_height_m:g} m)")


def recorder(write: Callable[[Message], None]) -> Callable[[list[Message]], None]:
    """A flight callback that records each sensor step's messages with its ground truth (>= IMU rate)."""

    def on_messages(msgs: list[Message]) -> None:
        for m in msgs:
            write(m)

    return on_messages


@dataclass(frozen=True)
class _Phase:
    value: str


class WaypointMission:
    """The scripted flight as a loop mission (for a flight controller driven through skyscout.loop, ArduPilot):
    arm, take off to the first waypoint's height, visit each facing along the leg and hold ``hold_s`` there
    (the truth's distance to the waypoint while holding is ``max_hold_error_m``), land."""

    def __init__(self, autopilot: Any, waypoints_m: np.ndarray, hold_s: float, truth: Callable[[], np.ndarray],
                 yaw_rad: float, on_event: Callable[..., None]) -> None:
        self.ap, self.wps, self.hold_s, self.truth, self.yaw = autopilot, waypoints_m, hold_s, truth, yaw_rad
        self._event = on_event
        self.phase = _Phase("preflight")
        self.index, self.reached, self.max_hold_error_m = -1, 0, 0.0
        self._held, self._t = 0.0, 0.0

    def step(self, t: float, position_m: np.ndarray | None, yaw_rad: float, lost: bool) -> None:
        ap, p = self.ap, self.phase.value
        dt, self._t = t - self._t, t
        if p == "preflight" and t >= 0.5:
            ap.arm()
            ap.takeoff(float(self.wps[0, 2]))
            self._event(t, "takeoff", altitude_m=float(self.wps[0, 2]))
            self.phase = _Phase("takeoff")
        elif p in ("takeoff", "waypoints") and ap.at_target():
            if p == "waypoints":
                err = float(np.linalg.norm(self.truth() - self.wps[self.index]))
                self.max_hold_error_m = max(self.max_hold_error_m, err)
            self._held += dt
            if self._held >= (self.hold_s if p == "waypoints" else 0.5):
                self._held = 0.0
                if p == "waypoints":
                    self.reached += 1
                    self._event(t, "waypoint", index=self.index, position_m=self.wps[self.index].tolist())
                self.index += 1
                if self.index >= len(self.wps):
                    ap.land()
                    self.phase = _Phase("land")
                else:
                    here = ap.state().position_m
                    d = self.wps[self.index, :2] - here[:2]
                    self.yaw = math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) > 0.3 else self.yaw
                    ap.goto(self.wps[self.index], self.yaw)
                    self.phase = _Phase("waypoints")
        elif p in ("takeoff", "waypoints"):
            self._held = 0.0
        elif p == "land" and not ap.state().armed:
            self.phase = _Phase("done")


class _TrackRecorder:
    """Truth and the flight controller's own position at 50 Hz (the trajectory plot), and the bag."""

    def __init__(self, autopilot: Any, write: Callable[[Message], None] | None, every: int) -> None:
        self.ap, self.write, self.every = autopilot, write, every
        self.trajectory: list[list[float]] = []
        self.estimate: list[list[float]] = []

    def on_frame(self, step: SensorStep, frame: Any, out: Any) -> None:
        pass

    def on_step(self, step: SensorStep, pose: Any) -> None:
        if self.write is not None and step.messages and step.groundtruth is not None:
            for m in (*step.messages, step.groundtruth):
                self.write(m)
        if step.index % self.every == 0 and step.groundtruth is not None:
            self.trajectory.append([step.t, *step.groundtruth.T_world_body[:3, 3]])
            self.estimate.append([step.t, *self.ap.state().position_m])


def _fly_ardupilot(scene: Scene, settings: Settings, wps: np.ndarray, run: RunFolder,
                   on_messages: Callable[[list[Message]], None] | None, max_time_s: float,
                   sitl_binary: Path | None) -> FlightResult:
    """``fly_waypoints`` with ArduPilot SITL flying the MuJoCo vehicle (vision: the ground truth)."""
    from skyscout.autopilot.ardupilot_sitl import start_sitl_flight
    from skyscout.loop import EverySteps, run_loop
    from skyscout.stack import NavStack
    from skyscout.tools.fly_live import ReadyGate

    settings = settings.model_copy(update={"sim": settings.sim.model_copy(
        update={"physics_rate_hz": float(settings.hardware.sitl.rate_hz)})})

    def vision(step: SensorStep) -> PoseEstimate | None:
        return None if step.groundtruth is None else PoseEstimate(step.t, step.groundtruth.T_world_body)

    sf = start_sitl_flight(scene, settings, run.path, max_time_s, sitl_binary, vision, render=on_messages is not None)
    stack = NavStack(settings, estimator="groundtruth")  # the loop's stack: no estimation in a scripted flight
    src = sf.source
    mission = WaypointMission(sf.autopilot, wps, 1.0, lambda: src.truth().T_world_body[:3, 3],
                              math.radians(scene.spawn.yaw_deg), run.event)
    gate = ReadyGate(sf.autopilot, stack, settings, "fly", run, make_mission=lambda: mission, relative_clock=False)
    rate = settings.sim.physics_rate_hz
    track = _TrackRecorder(sf.autopilot, None if on_messages is None else (lambda m: on_messages([m])),
                           max(1, round(rate / 50.0)))
    try:
        run_loop(src, stack, link=sf.link, mission=gate, schedule=EverySteps(max(1, round(rate / 100.0))),
                 recorder=track)
    finally:
        for e in sf.autopilot.event_log:
            run.event(e.t, e.kind, detail=e.detail)
        landed = mission.phase.value == "done" and not sf.autopilot.state().armed
        sf.close()
    crash = src.sim.crash
    return FlightResult(duration_s=src.t, crashed=crash is not None, crash_reason=None if crash is None else
                        crash.reason, waypoints_reached=mission.reached, waypoints_total=len(wps),
                        landed=landed and crash is None, trajectory=np.array(track.trajectory).reshape(-1, 4),
                        estimate=np.array(track.estimate).reshape(-1, 4), run_dir=run.path,
                        max_hold_error_m=mission.max_hold_error_m)


def run_scripted_flight(
    scene_name: str,
    settings: Settings,
    waypoints: str | None,
    *,
    record: bool = False,
    name: str = "fly",
    max_time_s: float = 600.0,
    autopilot: Literal["sim", "ardupilot"] = "sim",
    sitl_binary: Path | None = None,
) -> dict[str, Any]:
    """Fly, write ``runs/<name>-<UTC>/`` and return the summary (also written as summary.json).

    ``autopilot``: the simulated flight controller, or ArduPilot SITL on the simulator's physics."""
    if not max_time_s > 0:
        raise InputError(f"--max-time must be more than 0 simulated seconds, not {max_time_s:g}")
    scene = load_scene(scene_name)
    wps = parse_waypoints(waypoints) if waypoints else default_waypoints(scene)
    check_waypoints_in_scene(scene, wps)
    if autopilot == "ardupilot":
        from skyscout.autopilot.ardupilot_sitl import sitl_binary as find_binary

        find_binary(sitl_binary)  # a missing binary fails before a run folder exists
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
        if autopilot == "ardupilot":
            result = _fly_ardupilot(scene, settings, wps, run, on_messages, max_time_s, sitl_binary)
        else:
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
        "autopilot": autopilot,
    }
    run.write_json("summary.json", summary)
    log.info("run folder: %s", run.path)
    return summary
