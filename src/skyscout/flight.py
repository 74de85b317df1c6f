"""The scripted-flight runner: simulator + simulated flight controller + a waypoint script.

A test mode for the simulator itself: the vision poses sent to the autopilot are the simulator's
exact ground truth. The runner owns data flow, timing and output; no algorithm lives here.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from skyscout.autopilot.base import FlightMode
from skyscout.autopilot.sim import SimAutopilot
from skyscout.config import Settings
from skyscout.errors import InputError
from skyscout.messages import ImuSample, Message, PoseEstimate
from skyscout.runs import RunFolder
from skyscout.sim.scene import Scene
from skyscout.sim.world import Simulator, steps_per_sample

log = logging.getLogger(__name__)


def parse_waypoints(text: str) -> np.ndarray:
    """``"x,y,z;x,y,z"`` -> (N, 3) metres; raises InputError naming the bad waypoint."""
    items = [s for s in text.replace(" ", "").split(";") if s]
    if not items:
        raise InputError("no waypoints given: use 'x,y,z;x,y,z;...'")
    out = []
    for i, item in enumerate(items):
        parts = item.split(",")
        if len(parts) != 3:
            raise InputError(f"waypoint {i + 1} '{item}' must have three numbers x,y,z")
        try:
            xyz = [float(p) for p in parts]
        except ValueError:
            raise InputError(f"waypoint {i + 1} '{item}' is not numeric") from None
        if not all(math.isfinite(v) for v in xyz):
            raise InputError(f"waypoint {i + 1} '{item}' is not finite")
        if not 0.2 <= xyz[2] <= 10.0:
            raise InputError(f"waypoint {i + 1} '{item}': z must be within 0.2-10 m")
        out.append(xyz)
    return np.array(out)


@dataclass
class FlightResult:
    """What a scripted flight did; ``trajectory`` rows are t, x, y, z (ground truth)."""

    duration_s: float
    crashed: bool
    crash_reason: str | None
    waypoints_reached: int
    waypoints_total: int
    landed: bool
    trajectory: np.ndarray
    estimate: np.ndarray
    run_dir: Path | None = None
    max_hold_error_m: float = 0.0
    extra: dict = field(default_factory=dict)


def _yaw_towards(frm: np.ndarray, to: np.ndarray, default: float) -> float:
    d = to[:2] - frm[:2]
    return math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) > 0.3 else default


def fly_waypoints(
    scene: Scene,
    settings: Settings,
    waypoints_m: np.ndarray,
    *,
    run: RunFolder | None = None,
    render: bool = False,
    on_messages: Callable[[list[Message]], None] | None = None,
    hold_s: float = 1.0,
    max_time_s: float = 600.0,
    vision_rate_hz: float | None = None,
) -> FlightResult:
    """Take off, visit each waypoint (facing along the leg), hold ``hold_s`` at each, land.

    ``on_messages`` receives every step's sensor messages plus ground truth (for recording).
    Vision poses go to the autopilot at ``vision_rate_hz`` (default: the camera rate, as from visual odometry).
    """
    wps = np.asarray(waypoints_m, dtype=np.float64)
    if wps.ndim != 2 or wps.shape[1] != 3 or len(wps) == 0:
        raise InputError("waypoints must be an (N, 3) array")
    sim = Simulator(scene, settings.sim, settings.run.seed, render=render)
    ap = SimAutopilot(settings.autopilot, settings.sim.vehicle)
    vision_hz = settings.sim.camera.rate_hz if vision_rate_hz is None else vision_rate_hz
    vision_every = steps_per_sample(settings.sim.physics_rate_hz, vision_hz, "vision pose")
    record_every = max(1, round(settings.sim.physics_rate_hz / 50.0))  # ground truth logged at 50 Hz
    traj, est = [], []
    index, held, reached, max_hold_err = -1, 0.0, 0, 0.0
    phase = "preflight"
    yaw = math.radians(scene.spawn.yaw_deg)
    try:
        while sim.t < max_time_s:
            msgs = sim.step(ap.motors_n)
            k = sim.step_index
            gt = sim.ground_truth() if (k % vision_every == 0 or k % record_every == 0 or on_messages) else None
            if k % vision_every == 0:
                ap.send_vision_pose(PoseEstimate(gt.t, gt.T_world_body))
            for m in msgs:
                if isinstance(m, ImuSample):
                    ap.on_imu(m)
            if on_messages is not None:
                on_messages(msgs + [gt])
            if k % record_every == 0:
                traj.append([gt.t, *gt.T_world_body[:3, 3]])
                if ap.estimator.initialised:
                    est.append([gt.t, *ap.estimator.position_m])
                if run is not None:
                    run.pose(gt.t, gt.T_world_body)
            state = ap.state()
            for e in state.events:
                log.info("t=%.2f %s %s", e.t, e.kind, e.detail)
                if run is not None:
                    run.event(e.t, e.kind, detail=e.detail)
            if sim.crash is not None:
                log.warning("crash at t=%.2f: %s", sim.crash.t, sim.crash.reason)
                if run is not None:
                    run.event(sim.crash.t, "crash", reason=sim.crash.reason, position_m=list(sim.crash.position_m))
                break
            # --- the script ---
            if phase == "preflight" and sim.t >= 0.5:
                ap.arm()
                ap.takeoff(float(wps[0, 2]))
                if run is not None:
                    run.event(sim.t, "takeoff", altitude_m=float(wps[0, 2]))
                phase, index = "takeoff", -1
            elif phase in ("takeoff", "waypoints") and ap.at_target():
                if phase == "waypoints":
                    err = float(np.linalg.norm(gt.T_world_body[:3, 3] - wps[index])) if gt is not None else 0.0
                    max_hold_err = max(max_hold_err, err)
                held += sim.dt
                if held >= (hold_s if phase == "waypoints" else 0.5):
                    held = 0.0
                    if phase == "waypoints":
                        reached += 1
                        if run is not None:
                            run.event(sim.t, "waypoint", index=index, position_m=wps[index].tolist())
                    index += 1
                    if index >= len(wps):
                        ap.land()
                        phase = "land"
                    else:
                        here = ap.estimator.position_m
                        yaw = _yaw_towards(here, wps[index], yaw)
                        ap.goto(wps[index], yaw)
                        phase = "waypoints"
            elif phase in ("takeoff", "waypoints"):
                held = 0.0
            if phase == "land" and ap.mode == FlightMode.DISARMED:
                break
            if phase != "preflight" and ap.mode == FlightMode.DISARMED:
                break
    finally:
        sim.close()
    crash = sim.crash
    return FlightResult(
        duration_s=sim.t,
        crashed=crash is not None,
        crash_reason=None if crash is None else crash.reason,
        waypoints_reached=reached,
        waypoints_total=len(wps),
        landed=ap.mode == FlightMode.DISARMED and crash is None and phase == "land",
        trajectory=np.array(traj).reshape(-1, 4),
        estimate=np.array(est).reshape(-1, 4),
        run_dir=None if run is None else run.path,
        max_hold_error_m=max_hold_err,
    )
