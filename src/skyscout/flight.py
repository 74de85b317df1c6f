"""The scripted-flight runner: simulator + simulated flight controller + a waypoint script.

A test mode for the simulator itself: the vision poses sent to the autopilot are the simulator's
exact ground truth. The runner owns data flow, timing and output; no algorithm lives here.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skyscout.autopilot.base import AutopilotEvent, FlightMode
from skyscout.autopilot.sim import SimAutopilot
from skyscout.config import Settings
from skyscout.errors import InputError
from skyscout.loop import SensorStep
from skyscout.messages import GroundTruth, ImuSample, Message, PoseEstimate, RgbdFrame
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


def _yaw_towards(frm: np.ndarray, to: np.ndarray, default: float) -> float:
    d = to[:2] - frm[:2]
    return math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) > 0.3 else default


VisionSource = Callable[[GroundTruth], PoseEstimate | None]


def groundtruth_vision(gt: GroundTruth) -> PoseEstimate:
    """The simulator test mode: the vision pose is the exact ground truth."""
    return PoseEstimate(gt.t, gt.T_world_body)


@dataclass
class StepOutput:
    """One physics step: the sensor messages due, the vision pose sent (if any), and ground truth when it was
    computed this step (vision or log steps); ``SimFlight.groundtruth()`` gives it on any step."""

    messages: list[Message]
    vision: PoseEstimate | None
    groundtruth: GroundTruth | None


class SimFlight:
    """The plumbing every simulated flight shares: simulator <-> flight controller, vision, logs, crash.

    Scripts (waypoints, paths, missions) call ``step()`` and command ``autopilot``; this class owns no script.
    """

    def __init__(
        self,
        scene: Scene,
        settings: Settings,
        *,
        run: RunFolder | None = None,
        render: bool = False,
        vision: VisionSource = groundtruth_vision,
        vision_rate_hz: float | None = None,
        profile: bool = False,
        before_vision: Callable[[list[Message], GroundTruth | None], None] | None = None,
    ) -> None:
        self.sim = Simulator(scene, settings.sim, settings.run.seed, render=render, profile=profile, rig=settings.rig)
        self.autopilot = SimAutopilot(settings.autopilot, settings.sim.vehicle)
        self.run = run
        self._vision = vision
        self._before_vision = before_vision  # an onboard stack sees this step's sensors before it sends a pose
        vision_hz = settings.sim.camera.rate_hz if vision_rate_hz is None else vision_rate_hz
        self._vision_every = steps_per_sample(settings.sim.physics_rate_hz, vision_hz, "vision pose")
        self._record_every = max(1, round(settings.sim.physics_rate_hz / 50.0))  # trajectories at 50 Hz
        self.events: list[AutopilotEvent] = []  # everything the flight controller reported
        self.trajectory: list[list[float]] = []
        self.estimate: list[list[float]] = []

    @property
    def t(self) -> float:
        return self.sim.t

    def step(self) -> StepOutput:
        """One physics step: ``sense``, the onboard stack's look at the sensors (``before_vision``), ``actuate``."""
        msgs, gt = self.sense()
        if self._before_vision is not None and msgs:
            self._before_vision(msgs, gt)
        return self.actuate(msgs, gt)

    def sense(self) -> tuple[list[Message], GroundTruth | None]:
        """Physics with the motor commands of the last IMU sample: the sensor messages due, and ground truth on
        vision, recording and camera steps (None on the others; ``sim.ground_truth()`` gives it any time)."""
        sim, ap = self.sim, self.autopilot
        msgs = sim.step(ap.motors_n)
        k = sim.step_index
        gt = sim.ground_truth() if (k % self._vision_every == 0 or k % self._record_every == 0) else None
        if gt is None and any(isinstance(m, RgbdFrame) for m in msgs):
            gt = sim.ground_truth()  # a frame's pose: the take-off pose, or the groundtruth estimator's
        return msgs, gt

    def actuate(self, msgs: list[Message], gt: GroundTruth | None) -> StepOutput:
        """After the onboard stack saw ``msgs``: the vision pose on vision steps (``vision``; None when lost is
        never sent), the IMU into the flight controller, the logs and the events of this step."""
        sim, ap = self.sim, self.autopilot
        k = sim.step_index
        pose = None
        if k % self._vision_every == 0:
            assert gt is not None  # taken by sense() on every vision step
            pose = self._vision(gt)  # the stack's pose (None when lost: never sent)
            if pose is not None:
                ap.send_vision_pose(pose)
        for m in msgs:
            if isinstance(m, ImuSample):
                ap.on_imu(m)  # the flight controller runs on its IMU
        if sim.step_index % self._record_every == 0:
            assert gt is not None  # taken by sense() on every recording step
            self.trajectory.append([gt.t, *gt.T_world_body[:3, 3]])
            if ap.estimator.initialised:
                self.estimate.append([gt.t, *ap.estimator.position_m])
            if self.run is not None:
                self.run.pose(gt.t, gt.T_world_body)
        for e in ap.drain_events():
            self.events.append(e)
            log.info("t=%.2f %s %s", e.t, e.kind, e.detail)
            self.event(e.t, e.kind, detail=e.detail)
        if sim.crash is not None and sim.crash.t == sim.t:
            log.warning("crash at t=%.2f: %s", sim.crash.t, sim.crash.reason)
            self.event(sim.crash.t, "crash", reason=sim.crash.reason, position_m=list(sim.crash.position_m))
        return StepOutput(msgs, pose, gt)

    def groundtruth(self, out: StepOutput) -> GroundTruth:
        """This step's ground truth (reusing the one already computed)."""
        return out.groundtruth if out.groundtruth is not None else self.sim.ground_truth()

    def event(self, t: float, kind: str, **fields) -> None:
        if self.run is not None:
            self.run.event(t, kind, **fields)

    def close(self) -> None:
        self.sim.close()

    def result(self, reached: int, total: int, landed: bool, max_hold_err: float = 0.0) -> FlightResult:
        crash = self.sim.crash
        return FlightResult(
            duration_s=self.sim.t,
            crashed=crash is not None,
            crash_reason=None if crash is None else crash.reason,
            waypoints_reached=reached,
            waypoints_total=total,
            landed=landed and crash is None and self.autopilot.mode == FlightMode.DISARMED,
            trajectory=np.array(self.trajectory).reshape(-1, 4),
            estimate=np.array(self.estimate).reshape(-1, 4),
            run_dir=None if self.run is None else self.run.path,
            max_hold_error_m=max_hold_err,
        )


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

    ``on_messages`` receives each step's sensor messages plus that step's ground truth (for recording).
    Vision poses go to the autopilot at ``vision_rate_hz`` (default: the camera rate, as from visual odometry).
    """
    wps = np.asarray(waypoints_m, dtype=np.float64)
    if wps.ndim != 2 or wps.shape[1] != 3 or len(wps) == 0:
        raise InputError("waypoints must be an (N, 3) array")
    flight = SimFlight(scene, settings, run=run, render=render, vision_rate_hz=vision_rate_hz)
    ap = flight.autopilot
    index, held, reached, max_hold_err = -1, 0.0, 0, 0.0
    phase = "preflight"
    yaw = math.radians(scene.spawn.yaw_deg)
    try:
        while flight.t < max_time_s:
            out = flight.step()
            if on_messages is not None and out.messages:
                on_messages(out.messages + [flight.groundtruth(out)])
            if flight.sim.crash is not None:
                break
            if phase == "preflight" and flight.t >= 0.5:
                ap.arm()
                ap.takeoff(float(wps[0, 2]))
                flight.event(flight.t, "takeoff", altitude_m=float(wps[0, 2]))
                phase, index = "takeoff", -1
            elif phase in ("takeoff", "waypoints") and ap.at_target():
                if phase == "waypoints":
                    err = float(np.linalg.norm(flight.groundtruth(out).T_world_body[:3, 3] - wps[index]))
                    max_hold_err = max(max_hold_err, err)
                held += flight.sim.dt
                if held >= (hold_s if phase == "waypoints" else 0.5):
                    held = 0.0
                    if phase == "waypoints":
                        reached += 1
                        flight.event(flight.t, "waypoint", index=index, position_m=wps[index].tolist())
                    index += 1
                    if index >= len(wps):
                        ap.land()
                        phase = "land"
                    else:
                        yaw = _yaw_towards(ap.estimator.position_m, wps[index], yaw)
                        ap.goto(wps[index], yaw)
                        phase = "waypoints"
            elif phase in ("takeoff", "waypoints"):
                held = 0.0
            if phase != "preflight" and ap.mode == FlightMode.DISARMED:
                break
    finally:
        flight.close()
    return flight.result(reached, len(wps), landed=phase == "land", max_hold_err=max_hold_err)


class SimSource:
    """The simulator as a ``SensorSource`` (skyscout.loop): one sensor step per physics step until
    ``max_time_s``; it stops after a crash. Ground truth not computed for a step is computed on demand."""

    def __init__(self, flight: SimFlight, max_time_s: float) -> None:
        self.flight, self.max_time_s = flight, max_time_s
        self._gt: GroundTruth | None = None

    def __iter__(self) -> Iterator[SensorStep]:
        flight = self.flight
        while flight.t < self.max_time_s:
            msgs, self._gt = flight.sense()
            yield SensorStep(flight.t, flight.sim.step_index, tuple(msgs), self._gt)

    def truth(self) -> GroundTruth:
        if self._gt is None or self._gt.t != self.flight.t:
            self._gt = self.flight.sim.ground_truth()
        return self._gt

    @property
    def stopped(self) -> str | None:
        crash = self.flight.sim.crash
        return None if crash is None else f"crash: {crash.reason}"


class SimVisionLink:
    """The simulated flight controller's side of a step (``SimFlight.actuate``): the vision pose on vision
    steps (from the flight's ``vision`` source), then the step's IMU into its estimator and control."""

    def __init__(self, flight: SimFlight) -> None:
        self.flight = flight

    def send(self, step: SensorStep, stack: object) -> None:
        self.flight.actuate(list(step.messages), step.groundtruth)
