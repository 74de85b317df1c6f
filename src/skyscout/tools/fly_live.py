"""``skyscout fly``: a real vehicle over MAVLink, fed by the NavStack on live or replayed sensors (§4.3, §5.3).

One loop, in message order: every sensor message goes into the NavStack, and the fused state is handed to a
``PoseRelay`` thread that sends it to the flight controller as external navigation at a steady
``hardware.mavlink.rate_hz`` (wall clock), carried forward to the present by the fusion's own model. While the
SLAM has lost the latest frame, or when the stack has fallen more than ``hardware.fly.max_pose_age_s`` behind
its sensors, nothing is sent (ArduPilot then lands by itself after its own timeout, and the mission's
odometry-loss rule applies). The
mission (the §5.2.2 exploration, or a hover) starts once the vehicle reports ready: EKF origin set, EKF flags
healthy, pre-arm checks passed.

Sources: ``realsense`` (a live camera; rangefinder + IMU from the microcontroller over UART, or the range from
the autopilot's DISTANCE_SENSOR), ``realsense:FILE.bag`` (the camera's recording) and ``replay:BAG`` (a ROS
1/2 bag, e.g. one ``sim fly --record`` wrote), both paced at ``hardware.fly.replay_speed`` x real time.
"""

from __future__ import annotations

import dataclasses
import heapq
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from skyscout.config import Settings
from skyscout.errors import AutopilotError, InputError
from skyscout.fusion.kalman import FusedState
from skyscout.geometry import wrap_angle
from skyscout.loop import AtRate, SensorStep, run_loop
from skyscout.messages import ImuSample, Message, RangeSample, RgbdFrame
from skyscout.runs import RunFolder, tum_line
from skyscout.stack import FrameOutput, NavStack, PlanningPose

log = logging.getLogger(__name__)

REPLAY_PREFIX = "replay:"
REORDER_WINDOW_S = 0.05  # live streams: longer than the camera's capture-to-arrival latency


# --- sources ---------------------------------------------------------------------------------------


class Pacer:
    """Replays recorded messages no faster than ``speed`` x their own clock; ``now()`` is that clock's present."""

    def __init__(self, messages: Iterator[Message], speed: float) -> None:
        self._messages, self.speed = messages, speed
        self._t0: float | None = None
        self._wall0 = time.monotonic()

    def now(self) -> float:
        """The message clock's present (seconds); -inf before the first message."""
        if self._t0 is None:
            return -math.inf
        return self._t0 + (time.monotonic() - self._wall0) * self.speed

    def __iter__(self) -> Iterator[Message]:
        for m in self._messages:
            if self._t0 is None:
                self._t0, self._wall0 = m.t, time.monotonic()
            delay = self._wall0 + (m.t - self._t0) / self.speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            yield m


def extrapolate(state: FusedState, t: float) -> FusedState:
    """The fused state carried forward to ``t`` by the fusion's own constant-acceleration model (§4.3 eq. 9)."""
    dt = t - state.t
    F = np.array([1.0, dt, 0.5 * dt * dt])
    p = state.position_m * F[0] + state.velocity_m_s * F[1] + state.acceleration_m_s2 * F[2]
    v = state.velocity_m_s + state.acceleration_m_s2 * dt
    e = state.euler_rad + state.euler_rate_rad_s * dt + state.euler_accel_rad_s2 * F[2]
    e = np.asarray(wrap_angle(e))
    r = state.euler_rate_rad_s + state.euler_accel_rad_s2 * dt
    return dataclasses.replace(state, t=t, position_m=p, velocity_m_s=v, euler_rad=e, euler_rate_rad_s=r)


class PoseRelay:
    """Sends the latest fused state to the autopilot at a steady ``rate_hz`` on the wall clock.

    The sensor loop publishes the fused state after every message (None while the SLAM is lost: nothing is
    sent); this thread carries it forward to the source clock's present (``now``) and sends it. A state older
    than ``max_age_s`` there is stale (the stack has fallen behind the sensors) and is not sent either.
    """

    def __init__(self, autopilot: Any, rate_hz: float, now: Callable[[], float], max_age_s: float) -> None:
        self.ap, self.period, self.now, self.max_age_s = autopilot, 1.0 / rate_hz, now, max_age_s
        self._state: FusedState | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.sent: list[tuple[float, np.ndarray]] = []
        self.stale = 0
        self._thread = threading.Thread(target=self._loop, daemon=True, name="pose-relay")
        self._thread.start()

    def publish(self, state: FusedState | None) -> None:
        with self._lock:
            self._state = state

    def _loop(self) -> None:
        due = time.monotonic()
        while not self._stop.is_set():
            due += self.period
            self._stop.wait(max(0.0, due - time.monotonic()))
            if due < time.monotonic() - self.period:
                due = time.monotonic()  # never burst to catch up
            with self._lock:
                state = self._state
            if state is None:
                continue
            t = self.now()
            if not math.isfinite(t) or t - state.t > self.max_age_s:
                self.stale += 1
                continue
            pose = extrapolate(state, max(t, state.t)).to_pose_estimate()
            self.ap.send_vision_pose(pose)
            self.sent.append((pose.t, pose.T_world_body))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def reorder(messages: Iterable[Message], window_s: float) -> Iterator[Message]:
    """Messages of several live streams (camera, UART) in stamp order: each is held until one ``window_s``
    newer has arrived (arrival order differs from capture order by the streams' latencies)."""
    heap: list[tuple[float, int, Message]] = []
    for k, m in enumerate(messages):
        heapq.heappush(heap, (m.t, k, m))
        while heap and heap[0][0] <= m.t - window_s:
            yield heapq.heappop(heap)[2]
    while heap:
        yield heapq.heappop(heap)[2]


class LiveSensors:
    """A live RealSense plus the microcontroller's UART, merged in arrival order (threads into one queue)."""

    def __init__(self, settings: Settings, use_uart: bool, bag: Path | None = None) -> None:
        from skyscout.sources.realsense import RealsenseCamera

        hw = settings.hardware
        self.camera = RealsenseCamera(hw.realsense, bag, settings.sim.camera.max_depth_m)
        self.uart = None
        if use_uart:
            from skyscout.sources.uart import UartReader

            self.uart = UartReader(hw.uart.port, hw.uart.baud, clock=time.time, timeout_s=hw.uart.read_timeout_s)
        self._q: queue.Queue = queue.Queue(maxsize=2000)
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._threads = [threading.Thread(target=self._run_camera, daemon=True, name="realsense")]
        if self.uart is not None:
            self._threads.append(threading.Thread(target=self._run_uart, daemon=True, name="uart"))
        for th in self._threads:
            th.start()

    def _run_camera(self) -> None:
        try:
            for frame in self.camera.frames():
                if self._stop.is_set():
                    break
                self._q.put(frame)
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            self._error = exc
        finally:
            self._q.put(None)

    def _run_uart(self) -> None:
        try:
            assert self.uart is not None  # started only with a UART
            while not self._stop.is_set():
                for m in self.uart.poll():
                    self._q.put(m)
        except BaseException as exc:  # noqa: BLE001
            self._error = exc
            self._q.put(None)

    def __iter__(self) -> Iterator[Message]:
        while True:
            m = self._q.get()
            if m is None:
                if self._error is not None:
                    raise self._error
                return
            yield m

    def close(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)
        self.camera.close()
        if self.uart is not None:
            self.uart.close()


def open_source(settings: Settings, source: str) -> tuple[Iterable[Message], Callable[[], float],
                                                         Callable[[], None], str]:
    """(messages, the source clock's present, close, kind) for ``realsense``, ``realsense:FILE.bag``,
    ``replay:BAG``."""
    fly = settings.hardware.fly
    if source.startswith(REPLAY_PREFIX):
        from skyscout.sources.rosbag import BagReader
        from skyscout.tools.replay import parse_topic_overrides, resolve_bag

        bag = resolve_bag(Path(source[len(REPLAY_PREFIX):]))
        pacer = Pacer(iter(BagReader(bag, parse_topic_overrides(None, settings))), fly.replay_speed)
        return pacer, pacer.now, lambda: None, "replay"
    if source == "realsense" or source.startswith("realsense:"):
        from skyscout.sources.realsense import parse_spec

        recording = parse_spec(source)
        live = LiveSensors(settings, use_uart=fly.rangefinder == "uart" and recording is None, bag=recording)
        if recording is None:  # RealSense global time and UART: the host clock; capture order within 50 ms
            return reorder(live, REORDER_WINDOW_S), time.time, live.close, "realsense"
        pacer = Pacer(iter(live), fly.replay_speed)
        return pacer, pacer.now, live.close, "realsense"
    raise InputError(f"--source '{source}': expected 'realsense', 'realsense:FILE.bag' or 'replay:BAG'")


# --- the hover mission ---------------------------------------------------------------------------------


class HoverMission:
    """Arm, take off to the mission altitude, hold ``hover_s`` where the take-off ended, land.

    The same ``step(t, position_m, yaw_rad, lost)`` as ``Mission``; phases preflight, takeoff, hover, land,
    done."""

    def __init__(self, autopilot: Any, altitude_m: float, hover_s: float, takeoff_timeout_s: float = 20.0) -> None:
        self.ap, self.altitude_m, self.hover_s, self.takeoff_timeout_s = autopilot, altitude_m, hover_s, \
            takeoff_timeout_s
        self.phase = _Phase("preflight")
        self._t_phase = 0.0

    def _set(self, t: float, name: str) -> None:
        log.info("t=%.1f hover mission: %s", t, name)
        self.phase = _Phase(name)
        self._t_phase = t

    def step(self, t: float, position_m: np.ndarray | None, yaw_rad: float, lost: bool) -> None:
        ap, p = self.ap, self.phase.value
        if p == "preflight" and t >= 0.5:
            ap.arm()
            ap.takeoff(self.altitude_m)
            self._set(t, "takeoff")
        elif p == "takeoff" and (ap.at_target() or t - self._t_phase > self.takeoff_timeout_s):
            if not ap.at_target():
                log.warning("take-off target not reached in %.0f s: hovering where the vehicle is",
                            self.takeoff_timeout_s)
            self._set(t, "hover")
        elif p == "hover" and t - self._t_phase >= self.hover_s:
            ap.land()
            self._set(t, "land")
        elif p == "land" and not ap.state().armed:
            self._set(t, "done")


@dataclasses.dataclass(frozen=True)
class _Phase:
    value: str


# --- the loop's parts for a real vehicle -------------------------------------------------------------------


class LiveSource:
    """Live or paced messages as one-message sensor steps (skyscout.loop), until ``max_time_s`` of wall time.

    With the range from the autopilot (``hardware.fly.rangefinder = "autopilot"``) the source's own ranges
    are dropped and the DISTANCE_SENSOR samples the autopilot relayed since the last step join each step."""

    def __init__(self, messages: Iterable[Message], autopilot: Any, *, ranges_from_autopilot: bool,
                 max_time_s: float) -> None:
        self._messages, self.ap, self.max_time_s = messages, autopilot, max_time_s
        self._from_ap = ranges_from_autopilot
        self.ranges_from_autopilot = 0

    def __iter__(self) -> Iterator[SensorStep]:
        wall0 = time.monotonic()
        for k, m in enumerate(self._messages, 1):
            msgs: tuple[Message, ...] = () if self._from_ap and isinstance(m, RangeSample) else (m,)
            if self._from_ap:
                ranges = tuple(self.ap.drain_ranges())
                self.ranges_from_autopilot += len(ranges)
                msgs += ranges
            yield SensorStep(m.t, k, msgs)
            if time.monotonic() - wall0 > self.max_time_s:
                log.warning("fly: max time %.0f s reached: landing", self.max_time_s)
                return

    def truth(self) -> None:
        return None  # a real vehicle has no ground truth

    @property
    def stopped(self) -> str | None:
        return None


class RelayLink:
    """The vision link of a real vehicle: the fused state after every step to the ``PoseRelay`` thread
    (None while the SLAM has lost the latest frame: nothing is sent)."""

    def __init__(self, relay: PoseRelay) -> None:
        self.relay = relay

    def send(self, step: SensorStep, stack: NavStack) -> None:
        self.relay.publish(None if stack.lost else stack.fused_state(step.t))


class ReadyGate:
    """``fly``'s mission: wait until the vehicle reports ready (EKF origin, EKF flags, pre-arm; polled every
    0.2 s of the source clock), then run the named mission on a clock that starts then. An AutopilotError in
    a mission step (a refused command, the vehicle's own failsafe) ends it and is kept in ``error``; not ready
    within ``hardware.mavlink.ready_timeout_s`` of wall time from the first step raises AutopilotError."""

    def __init__(self, autopilot: Any, stack: NavStack, settings: Settings, mission_name: str,
                 run: RunFolder, *, make_mission: Callable[[], Any] | None = None,
                 relative_clock: bool = True) -> None:
        self.ap, self.stack, self.settings, self.name, self.run = autopilot, stack, settings, mission_name, run
        self._make = make_mission or (lambda: _make_mission(mission_name, stack, autopilot, settings))
        self._relative = relative_clock  # the mission's clock starts when ready (else: the source's)
        self.mission: Any = None
        self.ready_since: float | None = None
        self.armed_ever = False
        self.error: str | None = None
        self._first_wall: float | None = None
        self._next_check = -math.inf

    @property
    def phase(self) -> _Phase:
        if self.error is not None:
            return _Phase("done")
        return _Phase("waiting") if self.mission is None else self.mission.phase

    def step(self, t: float, position_m: np.ndarray | None, yaw_rad: float, lost: bool) -> None:
        if self.mission is None:
            self._wait_ready(t)
            return
        assert self.ready_since is not None  # the mission starts when the vehicle is ready
        try:
            self.mission.step(t - self.ready_since if self._relative else t, position_m, yaw_rad, lost)
        except AutopilotError as exc:
            self.error = str(exc)
            log.error("mission stopped: %s", exc)
            self.run.event(t, "mission_error", detail=self.error)
        self.armed_ever = self.armed_ever or self.ap.state().armed

    def _wait_ready(self, t: float) -> None:
        now = time.monotonic()
        if self._first_wall is None:
            self._first_wall = now  # the EKF's readiness counts from the first sensor data
        if t < self._next_check:
            return
        self._next_check = t + 0.2
        timeout_s = self.settings.hardware.mavlink.ready_timeout_s
        r = self.ap.readiness()
        if r.ready:
            self.ready_since = t
            self.mission = self._make()
            self.run.event(t, "ready")
            log.info("vehicle ready after %.1f s: starting the %s mission", now - self._first_wall, self.name)
        elif now - self._first_wall > timeout_s:
            raise AutopilotError(f"vehicle not ready to arm after {timeout_s:.0f} s: {r.reason}")


class _LiveRecorder:
    """Counts what the stack was fed (for summary.json) and the last step's time (for error events)."""

    def __init__(self) -> None:
        self.counts = {"imu": 0, "range": 0, "frames": 0, "frames_lost": 0}
        self.t = 0.0

    def on_frame(self, step: SensorStep, frame: RgbdFrame, out: FrameOutput) -> None:
        self.counts["frames"] += 1
        self.counts["frames_lost"] += int(out.lost)

    def on_step(self, step: SensorStep, pose: PlanningPose | None) -> None:
        self.t = step.t
        for m in step.messages:
            if isinstance(m, ImuSample):
                self.counts["imu"] += 1
            elif isinstance(m, RangeSample):
                self.counts["range"] += 1


# --- the runner ----------------------------------------------------------------------------------------


def run_fly_live(settings: Settings, source: str, mission_name: str = "hover", *,
                 autopilot: Any = None) -> dict[str, Any]:
    """Fly; write ``runs/fly-live-<UTC>/`` (config, events, estimate.tum, summary.json) and return the summary."""
    from skyscout.autopilot.mavlink import MavlinkAutopilot

    hw = settings.hardware
    messages, now, close_source, kind = open_source(settings, source)
    run = RunFolder(settings.run.runs_dir, "fly-live", settings)
    run.event(0.0, "start", source=source, mission=mission_name, connection=hw.mavlink.connection)
    try:
        ap = autopilot or MavlinkAutopilot(hw.mavlink, clock=now,  # DISTANCE_SENSOR on the source's clock
                                           camera_position_m=settings.rig.camera.position_m)
    except BaseException as exc:  # noqa: BLE001 - the folder records why it ended, then the error goes on
        close_source()
        run.event(0.0, "error", detail=str(exc), type=type(exc).__name__)
        run.write_json("summary.json", {"run_dir": str(run.path), "source": source, "mission": mission_name,
                                        "connection": hw.mavlink.connection, "ready": False, "armed_ever": False,
                                        "error": str(exc)})
        run.close()
        raise
    stack = NavStack(settings, estimator="full")
    relay = PoseRelay(ap, hw.mavlink.rate_hz, now, hw.fly.max_pose_age_s)
    sensors = LiveSource(messages, ap, ranges_from_autopilot=hw.fly.rangefinder == "autopilot",
                         max_time_s=hw.fly.max_time_s)
    gate = ReadyGate(ap, stack, settings, mission_name, run)
    recorder = _LiveRecorder()
    wall0 = time.monotonic()
    error: str | None = None
    failure: BaseException | None = None
    try:
        ap.set_origin()
        run_loop(sensors, stack, link=RelayLink(relay), mission=gate, schedule=AtRate(hw.fly.mission_rate_hz),
                 recorder=recorder)  # fly
        error = gate.error
        if ap.state().armed:  # the source ended, time is up or the mission stopped: land
            log.info("mission over while armed: LAND")
            if ap.mode_name not in ("LAND", "RTL"):
                ap.land()
            ap.wait_disarmed()
    except BaseException as exc:  # noqa: BLE001 - every exit path writes the record below, then re-raises
        failure = exc
        error = gate.error or str(exc) or type(exc).__name__
        run.event(recorder.t, "error", detail=error, type=type(exc).__name__)
        _land_if_armed(ap)
    finally:
        relay.close()
        close_source()
        stack.close()
        stats = ap.stats
        if autopilot is None:
            ap.close()
    st = ap.state()  # write
    with open(run.path / "estimate.tum", "w") as fh:
        for t_sent, T in relay.sent:
            fh.write(tum_line(t_sent, T))
    for e in getattr(ap, "event_log", []):
        run.event(e.t, e.kind, detail=e.detail)
    sent_times = list(stats.send_times)
    counts = dict(recorder.counts, ranges_from_autopilot=sensors.ranges_from_autopilot)
    counts["range"] -= sensors.ranges_from_autopilot  # the source's own
    summary = {
        "run_dir": str(run.path),
        "source": source,
        "source_kind": kind,
        "mission": mission_name,
        "connection": hw.mavlink.connection,
        "message": hw.mavlink.message,
        "ready": gate.mission is not None,
        "phase": None if gate.mission is None else gate.mission.phase.value,
        "armed_ever": gate.armed_ever,
        "landed": gate.armed_ever and not st.armed,
        "error": error,
        **counts,
        "poses_sent": stats.poses_sent,
        "pose_rate_hz": round((len(sent_times) - 1) / (sent_times[-1] - sent_times[0]), 2)
        if len(sent_times) > 1 and sent_times[-1] > sent_times[0] else 0.0,
        "poses_lost_not_sent": stats.poses_lost_not_sent,
        "poses_stale_not_sent": relay.stale,
        "link_losses": stats.link_losses,
        "reconnects": stats.reconnects,
        "vision_losses": stats.vision_losses,
        "ekf_failsafes": stats.ekf_failsafes,
        "statustexts": stats.statustexts,
        "statustexts_repeated": stats.statustexts_repeated,
        "wall_time_s": round(time.monotonic() - wall0, 3),
    }
    run.write_json("summary.json", summary)
    run.close()
    if failure is not None:
        raise failure
    return summary


def _land_if_armed(ap: Any) -> None:
    """After an error in flight: LAND unless the vehicle is already landing (best effort, never raises)."""
    try:
        if ap.state().armed and ap.mode_name not in ("LAND", "RTL"):
            log.warning("fly: stopped while armed: commanding LAND")
            ap.land()
    except Exception as exc:  # noqa: BLE001 - the link may be what failed
        log.error("fly: LAND after the error failed too (%s): take over with the RC transmitter", exc)


def _make_mission(name: str, stack: Any, ap: Any, settings: Settings) -> Any:
    mc = settings.mission
    if name == "hover":
        return HoverMission(ap, mc.takeoff_altitude_m, settings.hardware.fly.hover_s)
    from skyscout.mission import Mission

    p = stack.fused_state(stack.fusion.t)
    home = np.zeros(3) if p is None else np.array(p.position_m)
    yaw = 0.0 if p is None else float(p.euler_rad[2])
    return Mission(stack, ap, mc, home, yaw)
