"""A real flight controller over MAVLink 2 (pymavlink): ArduPilot Copter fed by skyscout's external navigation.

This is the dissertation's pose injection (§4.3: the fused pose into the Pixhawk's EKF; §5.3: waypoint flight)
without ROS/MAVROS. The link runs one background thread that reads every message, sends our HEARTBEAT,
watches the vehicle's HEARTBEAT (a silent link is closed and re-opened: a reboot drops a TCP link) and
notices when no pose has been sent for ``vision_loss_s`` while armed. Commands block the caller until they
are acknowledged, each wait bounded by a timeout whose ``AutopilotError`` says what to do.

Frames: the Protocol speaks ENU/FLU (docs/design.md); NED/FRD exist only here and in ``mavlink_frames``. The pose
sent is that of the camera mount (``rig.camera``, FLU) with the body's attitude; ArduPilot removes
the lever arm itself (VISO_POS_X/Y/Z, see ``skyscout autopilot-setup``).

External navigation is ``ODOMETRY`` (frame_id MAV_FRAME_LOCAL_FRD, child MAV_FRAME_BODY_FRD: ArduPilot drops
other frames silently) or ``VISION_POSITION_ESTIMATE``. A pose with negative or non-finite quality (a lost
odometry frame) or one not newer than the last is never sent; ``reset_counter`` goes up by one whenever the
stack's reset counter changes (an odometry reset or a pose jump).
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink picks its wire protocol

from pymavlink import mavutil  # noqa: E402

from skyscout.autopilot.base import Autopilot, AutopilotEvent, AutopilotState, FlightMode  # noqa: E402
from skyscout.autopilot.config import MavlinkConfig  # noqa: E402
from skyscout.autopilot.mavlink_frames import (  # noqa: E402
    pose_enu_to_ned,
    vector_enu_to_ned,
    vector_flu_to_frd,
    vector_ned_to_enu,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from skyscout.errors import AutopilotError, ConfigError  # noqa: E402
from skyscout.messages import PoseEstimate, RangeSample, RangeStatus  # noqa: E402

log = logging.getLogger(__name__)

mavutil.set_dialect("ardupilotmega")
mav = mavutil.mavlink  # the MAVLink 2 ardupilotmega dialect: constants and message classes

#: ArduPilot Copter custom modes
COPTER_MODES: dict[str, int] = {"STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
                                "LAND": 9, "POSHOLD": 16, "BRAKE": 17}
_MODE_NAMES = {v: k for k, v in COPTER_MODES.items()}

#: EKF_STATUS_REPORT flags that must all be set before arming, and flags that must be clear
EKF_REQUIRED = (mav.EKF_ATTITUDE | mav.EKF_VELOCITY_HORIZ | mav.EKF_VELOCITY_VERT | mav.EKF_POS_HORIZ_REL
                | mav.EKF_POS_HORIZ_ABS | mav.EKF_POS_VERT_ABS)
EKF_FORBIDDEN = mav.EKF_CONST_POS_MODE | mav.EKF_UNINITIALIZED
#: SET_POSITION_TARGET_LOCAL_NED: position + yaw only
POSITION_YAW_MASK = (mav.POSITION_TARGET_TYPEMASK_VX_IGNORE | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
                     | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
                     | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                     | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
_NAN_COV21 = [math.nan] + [0.0] * 20  # MAVLink: NaN in the first element = covariance unknown
#: Telemetry skyscout reads, at what rate (Hz). ArduPilot sends none of it until asked: its SRn_* stream rates
#: default to 0 (only HEARTBEAT, STATUSTEXT, PARAM_VALUE and TIMESYNC arrive), so every link-up requests these.
TELEMETRY_HZ: dict[str, float] = {"SYS_STATUS": 2.0, "EKF_STATUS_REPORT": 4.0, "LOCAL_POSITION_NED": 20.0,
                                  "ATTITUDE": 20.0, "DISTANCE_SENSOR": 20.0}
#: what is asked for again until it arrives (DISTANCE_SENSOR exists only with a rangefinder: asked for once)
TELEMETRY_REPEATED = ("SYS_STATUS", "EKF_STATUS_REPORT", "LOCAL_POSITION_NED", "ATTITUDE")
#: what every ArduPilot sends once asked (LOCAL_POSITION_NED only once the EKF has a position)
TELEMETRY_REQUIRED = ("SYS_STATUS", "EKF_STATUS_REPORT", "ATTITUDE")
#: REQUEST_DATA_STREAM groups carrying each message on ArduPilot (the fallback when SET_MESSAGE_INTERVAL fails)
DATA_STREAM_OF: dict[str, int] = {"SYS_STATUS": mav.MAV_DATA_STREAM_EXTENDED_STATUS,
                                  "LOCAL_POSITION_NED": mav.MAV_DATA_STREAM_POSITION,
                                  "ATTITUDE": mav.MAV_DATA_STREAM_EXTRA1,
                                  "EKF_STATUS_REPORT": mav.MAV_DATA_STREAM_EXTRA3,
                                  "DISTANCE_SENSOR": mav.MAV_DATA_STREAM_EXTRA3}
_LISTEN_ALL = ("0.0.0.0", "::", "")


# --- pure helpers ---------------------------------------------------------------------------------


def check_connection_string(url: str, allow_all_interfaces: bool = False) -> str:
    """Validate a pymavlink connection string; refuse listening on all interfaces unless allowed.

    ``udpin:HOST:PORT`` / ``udp:HOST:PORT`` and ``tcpin:HOST:PORT`` listen on HOST; ``udpout:``, ``tcp:``
    connect; anything else is a serial device (``/dev/ttyACM0``, ``COM3``).
    """
    url = url.strip()
    if not url:
        raise ConfigError("hardware.mavlink.connection is empty: give e.g. tcp:127.0.0.1:5760 or /dev/ttyACM0")
    kind, _, rest = url.partition(":")
    if kind in ("udpin", "udp", "tcpin", "udpout", "tcp", "udpbcast"):
        host, _, port = rest.rpartition(":")
        if not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"MAVLink connection '{url}': expected {kind}:HOST:PORT")
        if kind == "udpbcast":
            raise ConfigError(f"MAVLink connection '{url}': broadcast links are not supported (name one peer)")
        if kind in ("udpin", "udp", "tcpin") and host in _LISTEN_ALL:
            if not allow_all_interfaces:
                raise ConfigError(f"MAVLink connection '{url}' would listen on all interfaces; name the interface "
                                  f"(e.g. {kind}:127.0.0.1:{port}) or set hardware.mavlink.allow_all_interfaces")
            log.warning("MAVLink: listening on all interfaces (%s); anyone on the network can talk to skyscout",
                        url)
    return url


def load_signing_key(path: Path) -> bytes:
    """A 32-byte MAVLink 2 signing key: the file's raw 32 bytes, or the SHA-256 of its text (a passphrase,
    as MAVProxy's ``signing setup``)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read the MAVLink signing key {path}: {exc}") from exc
    if len(data) == 32:
        return data
    text = data.strip()
    if not text:
        raise ConfigError(f"MAVLink signing key file {path} is empty")
    return hashlib.sha256(text).digest()


def range_from_distance_sensor(t: float, current_cm: int, min_cm: int, max_cm: int) -> RangeSample | None:
    """A downward DISTANCE_SENSOR reading -> ``RangeSample`` (None when it holds no reading).

    ArduPilot reports ``max_distance + 1`` cm (or more) when nothing is in range: that is NO_TARGET (+inf).
    """
    if max_cm <= 0 or current_cm <= 0 or current_cm == 0xFFFF:
        return None
    lo, hi = 0.01 * min_cm, 0.01 * max_cm
    if current_cm > max_cm:
        return RangeSample(t, math.inf, RangeStatus.NO_TARGET, lo, hi)
    return RangeSample(t, 0.01 * current_cm, RangeStatus.VALID, lo, hi)


@dataclass(frozen=True)
class ExternalNav:
    """What one pose becomes on the wire (NED/FRD), before packing."""

    time_usec: int
    position_ned_m: np.ndarray
    quat_wxyz: np.ndarray
    rpy_rad: np.ndarray
    velocity_frd_m_s: np.ndarray
    reset_counter: int
    quality_percent: int


def external_nav_of(pose: PoseEstimate, sensor_offset_flu_m: np.ndarray, velocity_world_enu_m_s: np.ndarray,
                    reset_counter: int) -> ExternalNav:
    """The wire form of ``pose`` (body in world ENU/FLU): the sensor point in NED, the body attitude in FRD,
    the velocity in the body FRD frame (ODOMETRY's child frame), quality as a 0-100 percentage."""
    T = np.asarray(pose.T_world_body, dtype=np.float64).copy()
    R = T[:3, :3]
    T[:3, 3] = T[:3, 3] + R @ np.asarray(sensor_offset_flu_m, dtype=np.float64)
    p_ned, q_wxyz, rpy = pose_enu_to_ned(T)
    v_frd = vector_flu_to_frd(R.T @ np.asarray(velocity_world_enu_m_s, dtype=np.float64))
    quality = int(round(100.0 * min(max(float(pose.quality), 0.0), 1.0)))
    return ExternalNav(int(round(pose.t * 1e6)), p_ned, q_wxyz, rpy, v_frd, reset_counter % 256, quality)


# --- the autopilot -----------------------------------------------------------------------------------


@dataclass
class LinkStats:
    """Counters of the link (for logs, tests and the fly summary)."""

    connects: int = 0
    reconnects: int = 0
    link_losses: int = 0
    poses_sent: int = 0
    poses_lost_not_sent: int = 0  # lost (quality < 0) or non-finite
    poses_stale_not_sent: int = 0  # not newer than the last sent
    poses_link_down: int = 0
    vision_losses: int = 0
    statustexts: int = 0
    statustexts_repeated: int = 0  # identical texts within ``statustext_repeat_s`` (logged once, counted here)
    telemetry_requests: int = 0  # rounds of SET_MESSAGE_INTERVAL (and REQUEST_DATA_STREAM from the second on)
    ekf_failsafes: int = 0  # "EKF Failsafe" STATUSTEXTs
    send_times: deque = field(default_factory=lambda: deque(maxlen=400))  # monotonic seconds of sent poses


@dataclass(frozen=True)
class Readiness:
    """Whether the vehicle can arm on external navigation, and if not, why (an actionable sentence)."""

    link: bool
    origin: bool
    ekf: bool
    prearm: bool
    ekf_flags: int
    reason: str

    @property
    def ready(self) -> bool:
        return self.link and self.origin and self.ekf and self.prearm


class MavlinkAutopilot:
    """Implements the Autopilot Protocol over a MAVLink 2 link to ArduPilot Copter.

    ``clock`` gives the run's time in seconds (used to stamp DISTANCE_SENSOR readings); timeouts use the
    monotonic wall clock because they are about a real vehicle. Call ``close()`` (or use ``with``).
    """

    def __init__(self, config: MavlinkConfig, *, clock: Callable[[], float] = time.monotonic,
                 connect: bool = True, camera_position_m: tuple[float, float, float] = (0.10, 0.0, 0.0),
                 idle: Callable[[], None] | None = None) -> None:
        self.cfg = config
        # called over and over while a command waits: a lock-stepped SITL only runs (and answers) while its
        # physics is stepped, so the waits step it (skyscout.sitl)
        self._idle = idle
        self.camera_position_m = np.asarray(camera_position_m, dtype=np.float64)  # rig.camera, body FLU
        self.url = check_connection_string(config.connection, config.allow_all_interfaces)
        self.clock = clock
        self._key = None if config.signing_key_path is None else load_signing_key(config.signing_key_path)
        self.stats = LinkStats()
        self._conn: Any = None
        self._tx = threading.Lock()  # pymavlink's packer (sequence numbers, signing) is not thread-safe
        self._cv = threading.Condition()  # guards everything the reader updates
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # vehicle state (under _cv)
        self._last_heartbeat: float | None = None
        self._link_up = False
        self._custom_mode: int | None = None
        self._armed = False
        self._autopilot_type: int | None = None
        self._ekf_flags = 0
        self._sensors_health = 0
        self._sensors_present = 0
        self._origin = False
        self._origin_llh: tuple[float, float, float] | None = None  # what GPS_GLOBAL_ORIGIN said (deg, deg, m)
        self._origin_wanted = False  # set_origin() was called: (re)confirm the origin after every link-up
        self._origin_tries = 0
        self._next_origin = 0.0
        self._rx: dict[str, float] = {}  # last arrival (monotonic) of each TELEMETRY_HZ message since link-up
        self._link_up_at: float | None = None
        self._telemetry_round = 0
        self._next_telemetry = 0.0
        self._interval_refused = False
        self._text_seen: dict[str, tuple[float, int]] = {}  # STATUSTEXT -> (last logged, repeats since)
        self._position_ned = np.full(3, np.nan)
        self._velocity_ned = np.zeros(3)
        self._yaw_ned = 0.0
        self._acks: dict[int, tuple[int, float]] = {}
        self._params: dict[str, tuple[float, int]] = {}
        self._texts: deque[tuple[float, int, str]] = deque(maxlen=20)
        self._ranges: deque[RangeSample] = deque(maxlen=1000)
        self._boot_offset_s: float | None = None
        self._events: list[AutopilotEvent] = []
        self.event_log: list[AutopilotEvent] = []  # every event of the session (state() drains only _events)
        # what we sent
        self._phase = FlightMode.DISARMED
        self.target_m: np.ndarray | None = None  # in skyscout's world
        self._target_vehicle_m: np.ndarray | None = None  # the same target in the vehicle's EKF (baro height)
        self._last_pose: PoseEstimate | None = None
        self._last_sent_mono: float | None = None
        self._vision_lost = False
        self._velocity_enu = np.zeros(3)
        self._stack_reset: int | None = None
        self._reset_counter = 0
        self._next_open = 0.0
        self._next_heartbeat = 0.0
        self._open_error = ""
        if connect:
            self.connect()

    # --- context manager -----------------------------------------------------------------------
    def __enter__(self) -> MavlinkAutopilot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the link ------------------------------------------------------------------------------
    def connect(self, timeout_s: float | None = None) -> None:
        """Open the link and wait for the vehicle's first HEARTBEAT."""
        if self._thread is None:
            try:
                self._open()
            except ConnectionError as exc:  # not there yet (booting): the I/O thread keeps trying
                self._open_error = str(exc)
                self._next_open = time.monotonic() + self.cfg.reconnect_interval_s
            self._thread = threading.Thread(target=self._io_loop, name="mavlink-io", daemon=True)
            self._thread.start()
        timeout = self.cfg.connect_timeout_s if timeout_s is None else timeout_s
        up = self._wait_for(lambda: self._link_up, timeout)
        if not up:
            self.close()
            why = f" (last error: {self._open_error})" if self._open_error else ""
            raise AutopilotError(
                f"no HEARTBEAT from system {self.cfg.target_system} on {self.url} within {timeout:.0f} s{why}: "
                "check the cable/address, the baud rate (hardware.mavlink.baud) and that the flight "
                "controller streams MAVLink on that port (SERIALn_PROTOCOL=2)")

    def close(self) -> None:
        """Stop the I/O thread and close the link (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close_conn()

    @property
    def link_up(self) -> bool:
        with self._cv:
            return self._link_up

    def _open(self) -> None:
        kwargs: dict[str, Any] = {"source_system": self.cfg.source_system,
                                  "source_component": self.cfg.source_component, "dialect": "ardupilotmega",
                                  "autoreconnect": False}
        if self.url.startswith("tcp:"):
            kwargs.update(retries=0, reconnect_delay=0.1)
        elif ":" not in self.url or self.url.startswith(("/", "COM")):
            kwargs["baud"] = self.cfg.baud
        try:
            conn = mavutil.mavlink_connection(self.url, **kwargs)
        except Exception as exc:  # noqa: BLE001 - sockets and serial ports fail in many types
            raise ConnectionError(str(exc)) from exc
        conn.mav.robust_parsing = True

        def _dropped() -> None:
            raise ConnectionError("link closed by the peer")

        conn.handle_eof = _dropped  # pymavlink would reconnect (blocking) and print; we reconnect ourselves
        conn.handle_disconnect = _dropped
        if self._key is not None:
            conn.setup_signing(self._key, sign_outgoing=True,
                               allow_unsigned_callback=(lambda _mav, _msgid: self.cfg.allow_unsigned))
        with self._tx:
            self._conn = conn
        self.stats.connects += 1
        log.info("MAVLink: opened %s%s", self.url, " (signed)" if self._key is not None else "")

    def _close_conn(self) -> None:
        with self._tx:
            conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.close()
            except Exception:  # noqa: BLE001 - closing a broken socket
                pass

    def _link_down(self, why: str) -> None:
        with self._cv:
            was_up = self._link_up
            self._link_up = False
            self._last_heartbeat = None
        self._close_conn()
        self._next_open = time.monotonic() + self.cfg.reconnect_interval_s
        if was_up:
            self.stats.link_losses += 1
            self._event("link_lost", why)
            log.warning("MAVLink: link lost (%s); reconnecting every %.1f s", why, self.cfg.reconnect_interval_s)

    def _io_loop(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            if self._conn is None:
                if now < self._next_open:
                    self._stop.wait(min(0.05, self._next_open - now))
                    continue
                try:
                    self._open()
                    self.stats.reconnects += 1
                except ConnectionError as exc:
                    self._open_error = str(exc)
                    log.debug("MAVLink: reopen failed: %s", exc)
                    self._next_open = now + self.cfg.reconnect_interval_s
                    continue
            if now >= self._next_heartbeat:
                self._next_heartbeat = now + 1.0 / self.cfg.heartbeat_hz
                self._send("heartbeat_send", mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                           mav.MAV_STATE_ACTIVE)
            conn = self._conn  # a failed send on another thread may close it meanwhile
            if conn is None:
                continue
            try:
                msg = conn.recv_match(blocking=True, timeout=0.02)
                while msg is not None:
                    self._handle(msg)
                    msg = conn.recv_msg()
            except (ConnectionError, OSError) as exc:
                self._link_down(str(exc) or type(exc).__name__)
                continue
            except Exception as exc:  # noqa: BLE001 - a parser error must not kill the link thread
                log.debug("MAVLink: receive error: %s", exc)
            self._watchdogs(time.monotonic())

    def _watchdogs(self, now: float) -> None:
        self._request_telemetry(now)
        self._confirm_origin(now)
        with self._cv:
            hb = self._last_heartbeat
            up, armed = self._link_up, self._armed
        if up and hb is not None and now - hb > self.cfg.link_timeout_s:
            self._link_down(f"no HEARTBEAT for {now - hb:.1f} s")
        sent = self._last_sent_mono
        if armed and sent is not None and now - sent > self.cfg.vision_loss_s and not self._vision_lost:
            self._vision_lost = True
            self.stats.vision_losses += 1
            self._event("vision_lost", f"no pose sent for {now - sent:.1f} s")
            log.warning("MAVLink: vision lost (no pose for %.1f s); stale poses are not sent, the autopilot "
                        "lands by itself after its EKF failsafe timeout (about 7 s on ArduPilot)", now - sent)

    def _request_telemetry(self, now: float) -> None:
        """Ask for every TELEMETRY_HZ message not arriving: SET_MESSAGE_INTERVAL each, and from the second round
        on (or when the vehicle refused one) REQUEST_DATA_STREAM for their stream groups too."""
        c = self.cfg
        with self._cv:
            if not self._link_up or now < self._next_telemetry:
                return
            first = self._telemetry_round == 0
            stale = now - c.telemetry_timeout_s
            missing = [k for k in TELEMETRY_HZ if self._rx.get(k, -math.inf) < stale
                       and (first or k in TELEMETRY_REPEATED)]
            fallback = not first or self._interval_refused
            if not missing:
                return
            self._telemetry_round += 1
            self._next_telemetry = now + c.telemetry_timeout_s
            since = now - (self._link_up_at or now)
        for name in missing:
            msg_id = getattr(mav, f"MAVLINK_MSG_ID_{name}")
            self._send("command_long_send", c.target_system, c.target_component, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                       0, msg_id, 1e6 / TELEMETRY_HZ[name], 0, 0, 0, 0, 0)
        if fallback:
            for stream in sorted({DATA_STREAM_OF[k] for k in missing}):
                hz = max(TELEMETRY_HZ[k] for k in missing if DATA_STREAM_OF[k] == stream)
                self._send("request_data_stream_send", c.target_system, c.target_component, stream,
                           int(math.ceil(hz)), 1)
        self.stats.telemetry_requests += 1
        silent = [k for k in missing if k in TELEMETRY_REQUIRED]
        if not first and silent:
            log.warning("MAVLink: %s not received %.0f s after the link came up; asked again with "
                        "SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM", ", ".join(silent), since)

    def _confirm_origin(self, now: float) -> None:
        """After set_origin() and after every link-up: ask for GPS_GLOBAL_ORIGIN (MAV_CMD_REQUEST_MESSAGE); from
        the second try on, send SET_GPS_GLOBAL_ORIGIN too. ArduPilot echoes the origin only when it sets it and
        ignores the message once an origin exists (an earlier session on the same boot), so asking comes first."""
        c = self.cfg
        with self._cv:
            if not (self._origin_wanted and self._link_up) or self._origin or now < self._next_origin:
                return
            tries = self._origin_tries
            self._origin_tries += 1
            self._next_origin = now + 1.0
        if tries > 0:
            self._send("set_gps_global_origin_send", c.target_system, int(round(c.origin_lat_deg * 1e7)),
                       int(round(c.origin_lon_deg * 1e7)), int(round(c.origin_alt_m * 1e3)),
                       int(time.time() * 1e6))
        self._send("command_long_send", c.target_system, c.target_component, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                   mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0)

    def telemetry_missing(self) -> list[str]:
        """The required telemetry messages not received since the link came up."""
        with self._cv:
            return [k for k in TELEMETRY_REQUIRED if k not in self._rx]

    @property
    def origin_llh(self) -> tuple[float, float, float] | None:
        """The EKF origin the vehicle reported (lat deg, lon deg, alt m), None before GPS_GLOBAL_ORIGIN."""
        with self._cv:
            return self._origin_llh

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        src = msg.get_srcSystem()
        if src != self.cfg.target_system:
            return
        now = time.monotonic()
        with self._cv:
            if kind in TELEMETRY_HZ:
                self._rx[kind] = now
            if kind == "HEARTBEAT":
                if msg.autopilot == mav.MAV_AUTOPILOT_INVALID or msg.get_srcComponent() != self.cfg.target_component:
                    return  # a GCS or another companion, not the flight controller
                if not self._link_up:
                    log.info("MAVLink: vehicle %d is up (autopilot type %d)", src, msg.autopilot)
                    self._link_up = True
                    self._link_up_at = now
                    self._rx = {}  # a reboot resets the vehicle's stream rates: ask again (the I/O thread)
                    self._telemetry_round, self._next_telemetry = 0, now
                    self._origin, self._origin_tries, self._next_origin = False, 0, now  # re-confirmed below
                    self._push(AutopilotEvent(self.clock(), "link_up", self.url))
                self._last_heartbeat = now
                self._autopilot_type = msg.autopilot
                armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
                if msg.custom_mode != self._custom_mode:
                    name = _MODE_NAMES.get(msg.custom_mode, str(msg.custom_mode))
                    self._push(AutopilotEvent(self.clock(), "mode", name))
                    log.info("MAVLink: mode %s", name)
                if armed != self._armed:
                    self._push(AutopilotEvent(self.clock(), "armed" if armed else "disarmed"))
                    log.info("MAVLink: %s", "armed" if armed else "disarmed")
                    if not armed:
                        self._phase = FlightMode.DISARMED
                self._custom_mode, self._armed = msg.custom_mode, armed
            elif kind == "EKF_STATUS_REPORT":
                self._ekf_flags = int(msg.flags)
            elif kind == "SYS_STATUS":
                self._sensors_health = int(msg.onboard_control_sensors_health)
                self._sensors_present = int(msg.onboard_control_sensors_present)
            elif kind == "GPS_GLOBAL_ORIGIN":
                llh = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
                if not self._origin:
                    log.info("MAVLink: EKF origin (%.7f, %.7f, %.1f m)", *llh)
                self._origin, self._origin_llh = True, llh
            elif kind == "LOCAL_POSITION_NED":
                self._position_ned = np.array([msg.x, msg.y, msg.z])
                self._velocity_ned = np.array([msg.vx, msg.vy, msg.vz])
            elif kind == "ATTITUDE":
                self._yaw_ned = float(msg.yaw)
            elif kind == "COMMAND_ACK":
                self._acks[int(msg.command)] = (int(msg.result), now)
                if msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL and msg.result != mav.MAV_RESULT_ACCEPTED:
                    self._interval_refused = True  # older firmware: REQUEST_DATA_STREAM from the next round
            elif kind == "PARAM_VALUE":
                name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else str(msg.param_id)
                self._params[name] = (float(msg.param_value), int(msg.param_type))
            elif kind == "STATUSTEXT":
                text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else str(msg.text)
                self._texts.append((now, int(msg.severity), text))
                self.stats.statustexts += 1
                self.stats.ekf_failsafes += int("EKF Failsafe" in text and "Cleared" not in text)
                last, repeats = self._text_seen.get(text, (-math.inf, 0))
                if now - last < self.cfg.statustext_repeat_s:  # e.g. "Field Elevation Set: 0m" once a second
                    self._text_seen[text] = (last, repeats + 1)
                    self.stats.statustexts_repeated += 1
                    log.debug("autopilot (repeated): %s", text)
                else:
                    self._text_seen[text] = (now, 0)
                    if repeats:
                        text = f"{text} (repeated {repeats} times in the {now - last:.0f} s before)"
                    level = (logging.ERROR if msg.severity <= 3 else logging.WARNING if msg.severity == 4
                             else logging.INFO)
                    log.log(level, "autopilot: %s", text)
                    self._push(AutopilotEvent(self.clock(), "statustext", text))
            elif kind == "DISTANCE_SENSOR":
                arrival = self.clock()
                if msg.orientation == mav.MAV_SENSOR_ROTATION_PITCH_270 and math.isfinite(arrival):  # downward
                    boot_s = 1e-3 * msg.time_boot_ms
                    off = arrival - boot_s
                    self._boot_offset_s = off if self._boot_offset_s is None else min(self._boot_offset_s, off)
                    r = range_from_distance_sensor(boot_s + self._boot_offset_s, msg.current_distance,
                                                   msg.min_distance, msg.max_distance)
                    if r is not None:
                        self._ranges.append(r)
            else:
                return
            self._cv.notify_all()

    def _send(self, method: str, *args: Any, **kwargs: Any) -> bool:
        """Pack and write one message; False (and the link marked down) when that fails."""
        with self._tx:
            conn = self._conn
            if conn is None:
                return False
            try:
                getattr(conn.mav, method)(*args, **kwargs)
                return True
            except (ConnectionError, OSError) as exc:
                err = exc
        self._link_down(f"send failed: {err}")
        return False

    def _event(self, kind: str, detail: str = "") -> None:
        with self._cv:
            self._push(AutopilotEvent(self.clock(), kind, detail))

    def _push(self, event: AutopilotEvent) -> None:
        """Queue an event for ``state()`` and keep it in ``event_log`` (call with ``_cv`` held)."""
        self._events.append(event)
        self.event_log.append(event)

    def _last_text(self, since: float) -> str:
        """The newest STATUSTEXT since ``since`` (monotonic), a warning or worse first (a refusal's reason, not
        the "Field Elevation Set" chatter around it)."""
        with self._cv:
            texts = [(sev, t) for (when, sev, t) in self._texts if when >= since]
        serious = [t for sev, t in texts if sev <= mav.MAV_SEVERITY_WARNING]
        return serious[-1] if serious else texts[-1][1] if texts else ""

    # --- readiness -------------------------------------------------------------------------------
    def set_origin(self, timeout_s: float | None = None) -> None:
        """Make sure the EKF has an origin and wait until the vehicle confirms it with GPS_GLOBAL_ORIGIN.

        Without an origin ArduPilot refuses to arm ("AHRS: waiting for home") even with healthy EKF flags. The
        I/O thread first asks for the origin (an origin already set, e.g. by an earlier session on the same boot,
        is accepted as it is), then sends SET_GPS_GLOBAL_ORIGIN (``hardware.mavlink.origin_*``) and asks again
        every second; it does the same after every reconnection."""
        timeout = self.cfg.origin_timeout_s if timeout_s is None else timeout_s
        with self._cv:
            self._origin_wanted = True
            self._cv.notify_all()
        ok = self._wait_for(lambda: self._origin, timeout)
        with self._cv:
            tries = self._origin_tries
        if not ok:
            raise AutopilotError(f"the EKF origin was not confirmed within {timeout:.0f} s (no GPS_GLOBAL_ORIGIN "
                                 f"after {tries} requests and SET_GPS_GLOBAL_ORIGIN; {self.readiness().reason}): "
                                 "check that EK3 is enabled (AHRS_EKF_TYPE=3) and that GPS1_TYPE=0 "
                                 "(skyscout autopilot-setup)")
        llh = self.origin_llh
        c = self.cfg
        if llh is not None and (abs(llh[0] - c.origin_lat_deg) > 1e-6 or abs(llh[1] - c.origin_lon_deg) > 1e-6):
            log.info("MAVLink: the vehicle keeps its existing EKF origin (%.7f, %.7f), not (%.7f, %.7f): any fixed "
                     "point will do indoors", llh[0], llh[1], c.origin_lat_deg, c.origin_lon_deg)

    def readiness(self) -> Readiness:
        """What the vehicle reports now (non-blocking)."""
        with self._cv:
            link, origin, flags = self._link_up, self._origin, self._ekf_flags
            prearm = bool(self._sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK)
            silent = [k for k in ("EKF_STATUS_REPORT", "SYS_STATUS") if k not in self._rx]
            up_s = 0.0 if self._link_up_at is None else time.monotonic() - self._link_up_at
            rounds = self._telemetry_round
        ekf = (flags & EKF_REQUIRED) == EKF_REQUIRED and not flags & EKF_FORBIDDEN and not silent
        prearm = prearm and not silent
        if not link:
            reason = f"no HEARTBEAT from the vehicle on {self.url}"
        elif silent:
            reason = (f"no telemetry: {' and '.join(silent)} not received in the {up_s:.0f} s since the link came "
                      f"up, although requested {rounds} times (SET_MESSAGE_INTERVAL"
                      f"{', REQUEST_DATA_STREAM' if rounds > 1 else ''}); the EKF state is unknown, not bad: check "
                      "that this port carries MAVLink (SERIALn_PROTOCOL=2) and that nothing forces its SRn_* "
                      "stream rates to 0")
        elif not origin:
            reason = "no EKF origin yet (SET_GPS_GLOBAL_ORIGIN not confirmed)"
        elif not ekf:
            missing = EKF_REQUIRED & ~flags
            reason = (f"EKF not ready (flags 0x{flags:04x}, missing 0x{missing:04x}): is skyscout sending poses "
                      "and is EK3_SRC1_POSXY=6 (skyscout autopilot-setup --apply, then reboot)?")
        elif not prearm:
            text = self._last_text(0.0)
            reason = "pre-arm checks failing" + (f" (last message: '{text}')" if text else "") + \
                     "; ArduPilot reports 'Accels/Gyros inconsistent' for ~17 s after the EKF is ready"
        else:
            reason = "ready"
        return Readiness(link, origin, ekf, prearm, flags, reason)

    def _wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` (wall clock) for ``predicate`` (read under the lock); with an ``idle`` hook,
        call it between looks instead of sleeping."""
        if self._idle is None:
            with self._cv:
                return self._cv.wait_for(predicate, timeout_s)
        deadline = time.monotonic() + timeout_s
        while True:
            with self._cv:
                if predicate():
                    return True
            if time.monotonic() >= deadline:
                return False
            self._idle()

    def wait_ready(self, timeout_s: float | None = None, keep_alive: Callable[[], None] | None = None) -> None:
        """Wait for the EKF flags and the pre-arm health bit. ``keep_alive`` is called about every 20 ms while
        waiting (it must keep sending poses: the EKF only becomes ready on external navigation)."""
        timeout = self.cfg.ready_timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout
        while True:
            r = self.readiness()
            if r.ready:
                return
            if time.monotonic() >= deadline:
                raise AutopilotError(f"vehicle not ready to arm after {timeout:.0f} s: {r.reason}")
            if keep_alive is not None:
                keep_alive()
            self._wait_for(lambda: False, 0.02)

    def prepare(self, keep_alive: Callable[[], None] | None = None) -> None:
        """The whole readiness sequence: origin, then EKF flags and pre-arm."""
        self.set_origin()
        self.wait_ready(keep_alive=keep_alive)

    # --- commands ----------------------------------------------------------------------------
    def command(self, command: int, *params: float, timeout_s: float | None = None, what: str = "") -> int:
        """COMMAND_LONG, re-sent every second until its COMMAND_ACK; returns MAV_RESULT (raises on timeout)."""
        timeout = self.cfg.command_timeout_s if timeout_s is None else timeout_s
        p = list(params) + [0.0] * (7 - len(params))
        start = time.monotonic()
        deadline = start + timeout
        with self._cv:
            self._acks.pop(command, None)
        confirmation, send = 0, True
        while True:
            if send:  # re-sent with confirmation + 1 after a second without an ACK (MAVLink command protocol)
                self._send("command_long_send", self.cfg.target_system, self.cfg.target_component, command,
                           confirmation, *p)
                confirmation = min(confirmation + 1, 255)
            got = self._wait_for(lambda: command in self._acks, min(1.0, max(0.0, deadline - time.monotonic())))
            with self._cv:
                result = self._acks.pop(command)[0] if got else None
            if result is not None and result != mav.MAV_RESULT_IN_PROGRESS:
                return result
            send = result is None  # IN_PROGRESS: the final ACK follows, do not send again
            if time.monotonic() >= deadline:
                raise AutopilotError(f"no COMMAND_ACK for {what or command} within {timeout:.1f} s: is the link up "
                                     f"({self.readiness().reason})?")

    def _require(self, command: int, what: str, *params: float) -> None:
        since = time.monotonic()
        result = self.command(command, *params, what=what)
        if result != mav.MAV_RESULT_ACCEPTED:
            name = mav.enums["MAV_RESULT"][result].name if result in mav.enums["MAV_RESULT"] else str(result)
            self._wait_for(lambda: False, 0.05)  # the STATUSTEXT explaining a refusal follows the ACK
            text = self._last_text(since - 0.5)
            raise AutopilotError(f"{what} refused ({name})" + (f": autopilot says '{text}'" if text else "")
                                 + f"; readiness: {self.readiness().reason}")

    def set_mode(self, name: str, timeout_s: float | None = None) -> None:
        """Switch to an ArduPilot Copter mode (GUIDED, LAND, RTL, ...) and wait for the HEARTBEAT to show it."""
        if name not in COPTER_MODES:
            raise AutopilotError(f"unknown Copter mode '{name}' (known: {', '.join(COPTER_MODES)})")
        mode = COPTER_MODES[name]
        self._require(mav.MAV_CMD_DO_SET_MODE, f"mode {name}", mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)
        timeout = self.cfg.command_timeout_s if timeout_s is None else timeout_s
        if not self._wait_for(lambda: self._custom_mode == mode, timeout):
                raise AutopilotError(f"mode {name} acknowledged but not shown in HEARTBEAT within {timeout:.1f} s")

    @property
    def mode_name(self) -> str | None:
        with self._cv:
            return None if self._custom_mode is None else _MODE_NAMES.get(self._custom_mode, str(self._custom_mode))

    @property
    def armed(self) -> bool:
        with self._cv:
            return self._armed

    # --- the Autopilot Protocol ----------------------------------------------------------------
    def arm(self) -> None:
        """GUIDED, then arm; the vehicle's refusal ("PreArm: ...") is raised as AutopilotError with its reason."""
        if self.mode_name != "GUIDED":
            self.set_mode("GUIDED")
        self._require(mav.MAV_CMD_COMPONENT_ARM_DISARM, "arming", 1.0)
        if not self._wait_for(lambda: self._armed, self.cfg.command_timeout_s):
                raise AutopilotError("arming acknowledged but the HEARTBEAT does not show the vehicle armed")
        self._phase = FlightMode.ARMED

    def takeoff(self, altitude_m: float) -> None:
        """MAV_CMD_NAV_TAKEOFF to ``altitude_m`` above the current position (GUIDED, armed)."""
        if not self.armed:
            raise AutopilotError("take-off refused: the vehicle is not armed (arm first)")
        if not (math.isfinite(altitude_m) and 0.2 <= altitude_m <= 20.0):
            raise AutopilotError(f"take-off altitude {altitude_m!r} m outside 0.2-20 m")
        self._require(mav.MAV_CMD_NAV_TAKEOFF, "take-off", 0, 0, 0, math.nan, 0, 0, float(altitude_m))
        p = self.position_enu_m()
        base = p if np.all(np.isfinite(p)) else np.zeros(3)
        self._target_vehicle_m = np.array([base[0], base[1], base[2] + altitude_m])
        self.target_m = self._target_vehicle_m - [0.0, 0.0, self.height_offset_m()]
        self._phase = FlightMode.TAKEOFF

    def goto(self, position_m: np.ndarray, yaw_rad: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (position + yaw) from a world ENU target."""
        target = np.asarray(position_m, dtype=np.float64)
        if target.shape != (3,) or not np.all(np.isfinite(target)) or not math.isfinite(yaw_rad):
            raise AutopilotError(f"invalid position target {position_m!r}, yaw {yaw_rad!r}")
        if not self.armed:
            raise AutopilotError("position target refused: the vehicle is not armed")
        if self.mode_name != "GUIDED":
            raise AutopilotError(f"position target refused in mode {self.mode_name}: GUIDED needed")
        vehicle_target = target + [0.0, 0.0, self.height_offset_m()]
        p = vector_enu_to_ned(vehicle_target)
        if not self._send("set_position_target_local_ned_send", int(1e3 * time.monotonic()) & 0xFFFFFFFF,
                          self.cfg.target_system, self.cfg.target_component, mav.MAV_FRAME_LOCAL_NED,
                          POSITION_YAW_MASK, float(p[0]), float(p[1]), float(p[2]), 0, 0, 0, 0, 0, 0,
                          yaw_enu_to_ned(float(yaw_rad)), 0):
            raise AutopilotError(f"position target not sent: the MAVLink link {self.url} is down")
        self.target_m, self._target_vehicle_m = target.copy(), vehicle_target
        self._phase = FlightMode.GUIDED

    def land(self) -> None:
        """LAND mode: descend where the vehicle believes it is; it disarms on touchdown."""
        self.set_mode("LAND")
        self._phase = FlightMode.LAND

    def wait_disarmed(self, timeout_s: float | None = None, keep_alive: Callable[[], None] | None = None) -> None:
        """Wait for touchdown (the vehicle disarms itself after LAND/RTL)."""
        timeout = self.cfg.land_timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout
        while self.armed:
            if time.monotonic() >= deadline:
                raise AutopilotError(f"still armed {timeout:.0f} s after landing was commanded: take over with "
                                     "the RC transmitter")
            if keep_alive is not None:
                keep_alive()
            self._wait_for(lambda: False, 0.02)

    def send_vision_pose(self, pose: PoseEstimate) -> None:
        """External navigation: ODOMETRY or VISION_POSITION_ESTIMATE; lost, non-finite or stale poses are not
        sent (counted in ``stats``)."""
        st = self.stats
        if not (math.isfinite(pose.quality) and pose.quality >= 0.0 and np.all(np.isfinite(pose.T_world_body))):
            st.poses_lost_not_sent += 1
            return
        last = self._last_pose
        if last is not None and pose.t <= last.t:
            st.poses_stale_not_sent += 1
            return
        if self._stack_reset is not None and pose.reset_counter != self._stack_reset:
            self._reset_counter += 1  # an odometry reset or a pose jump: tell the EKF
            self._velocity_enu = np.zeros(3)
            last = None
        self._stack_reset = pose.reset_counter
        if last is not None:
            dt = pose.t - last.t
            if 0.0 < dt <= 0.5:
                v = (pose.T_world_body[:3, 3] - last.T_world_body[:3, 3]) / dt
                self._velocity_enu = 0.5 * self._velocity_enu + 0.5 * v
        nav = external_nav_of(pose, self.camera_position_m, self._velocity_enu, self._reset_counter)
        p, v = nav.position_ned_m, nav.velocity_frd_m_s
        if self.cfg.message == "ODOMETRY":
            ok = self._send("odometry_send", nav.time_usec, mav.MAV_FRAME_LOCAL_FRD, mav.MAV_FRAME_BODY_FRD,
                            float(p[0]), float(p[1]), float(p[2]), [float(x) for x in nav.quat_wxyz],
                            float(v[0]), float(v[1]), float(v[2]), math.nan, math.nan, math.nan,
                            _NAN_COV21, _NAN_COV21, nav.reset_counter, mav.MAV_ESTIMATOR_TYPE_VIO,
                            nav.quality_percent)
        else:
            r = nav.rpy_rad
            ok = self._send("vision_position_estimate_send", nav.time_usec, float(p[0]), float(p[1]), float(p[2]),
                            float(r[0]), float(r[1]), float(r[2]), _NAN_COV21, nav.reset_counter)
        if not ok:
            st.poses_link_down += 1
            return
        now = time.monotonic()
        self._last_pose = pose
        self._last_sent_mono = now
        st.poses_sent += 1
        st.send_times.append(now)
        if self._vision_lost:
            self._vision_lost = False
            self._event("vision_recovered")
            log.info("MAVLink: vision recovered")

    def position_enu_m(self) -> np.ndarray:
        """The vehicle's own position estimate (LOCAL_POSITION_NED) in world ENU (NaN before the first)."""
        with self._cv:
            return vector_ned_to_enu(self._position_ned)

    def state(self) -> AutopilotState:
        with self._cv:
            events, self._events = tuple(self._events), []
            armed, mode = self._armed, self._custom_mode
            p, v, yaw = self._position_ned.copy(), self._velocity_ned.copy(), self._yaw_ned
        if not armed:
            fm = FlightMode.DISARMED
        elif mode in (COPTER_MODES["LAND"], COPTER_MODES["RTL"]):
            fm = FlightMode.LAND
        else:
            fm = self._phase if self._phase != FlightMode.DISARMED else FlightMode.ARMED
        if fm == FlightMode.TAKEOFF and self.at_target():  # ArduPilot holds in GUIDED once the climb is done
            self._phase = fm = FlightMode.GUIDED
            self._event("takeoff_complete")
        age = math.inf if self._last_sent_mono is None else time.monotonic() - self._last_sent_mono
        return AutopilotState(t=self.clock(), mode=fm, armed=armed, position_m=vector_ned_to_enu(p),
                              velocity_m_s=vector_ned_to_enu(v), yaw_rad=yaw_ned_to_enu(yaw),
                              target_m=None if self.target_m is None else self.target_m.copy(),
                              vision_age_s=age, events=events)

    def at_target(self, radius_m: float | None = None) -> bool:
        """True when the vehicle's estimate is within the radius of the last target and nearly still."""
        target = self._target_vehicle_m
        if target is None:
            return False
        r = self.cfg.waypoint_radius_m if radius_m is None else radius_m
        with self._cv:
            p, v = vector_ned_to_enu(self._position_ned), vector_ned_to_enu(self._velocity_ned)
        return bool(np.all(np.isfinite(p)) and np.linalg.norm(p - target) < r and np.linalg.norm(v) < 0.15)

    def height_offset_m(self) -> float:
        """The vehicle's EKF height minus skyscout's, both of the body now (0 when either is older than 0.5 s or
        the EKF's height is the poses themselves). With the barometer as the EKF's height reference the two part
        by the baro's drift (weather, doors, air conditioning: decimetres in minutes); targets are shifted by it
        so the vehicle flies at skyscout's (rangefinder-fused) height."""
        if self.cfg.position_source_z == "external_nav":
            return 0.0
        pose, sent = self._last_pose, self._last_sent_mono
        now = time.monotonic()
        with self._cv:
            z_vehicle, rx = -float(self._position_ned[2]), self._rx.get("LOCAL_POSITION_NED", -math.inf)
        if pose is None or sent is None or now - sent > 0.5 or now - rx > 0.5 or not math.isfinite(z_vehicle):
            return 0.0
        return z_vehicle - float(pose.T_world_body[2, 3])

    def drain_ranges(self) -> list[RangeSample]:
        """Downward DISTANCE_SENSOR readings since the last call, on the run clock."""
        with self._cv:
            out, self._ranges = list(self._ranges), deque(maxlen=1000)
        return out

    # --- parameters ----------------------------------------------------------------------------
    def get_param(self, name: str, timeout_s: float | None = None) -> float:
        """PARAM_REQUEST_READ and wait for its PARAM_VALUE."""
        timeout = self.cfg.command_timeout_s if timeout_s is None else timeout_s
        with self._cv:
            self._params.pop(name, None)
        deadline = time.monotonic() + timeout
        while True:
            self._send("param_request_read_send", self.cfg.target_system, self.cfg.target_component,
                       name.encode(), -1)
            if self._wait_for(lambda: name in self._params, min(1.0, max(0.0, deadline - time.monotonic()))):
                with self._cv:
                    return self._params[name][0]
            if time.monotonic() >= deadline:
                raise AutopilotError(f"parameter {name}: no PARAM_VALUE within {timeout:.1f} s (does this firmware "
                                     "have it? ArduPilot before 4.5 calls GPS1_TYPE GPS_TYPE)")

    def set_param(self, name: str, value: float, timeout_s: float | None = None) -> float:
        """PARAM_SET and verify the PARAM_VALUE echo; returns the value the vehicle holds."""
        timeout = self.cfg.command_timeout_s if timeout_s is None else timeout_s
        with self._cv:
            ptype = self._params.get(name, (0.0, mav.MAV_PARAM_TYPE_REAL32))[1]
            self._params.pop(name, None)
        deadline = time.monotonic() + timeout
        while True:
            self._send("param_set_send", self.cfg.target_system, self.cfg.target_component, name.encode(),
                       float(value), ptype)
            if self._wait_for(lambda: name in self._params, min(1.0, max(0.0, deadline - time.monotonic()))):
                with self._cv:
                    got = self._params[name][0]
                    if abs(got - float(value)) > 1e-4 * max(1.0, abs(float(value))):
                        raise AutopilotError(f"parameter {name}: set to {value} but the vehicle holds {got} "
                                             "(out of range for this firmware?)")
                    return got
            if time.monotonic() >= deadline:
                raise AutopilotError(f"parameter {name}: no PARAM_VALUE after PARAM_SET within {timeout:.1f} s")


def _is_an_autopilot(ap: MavlinkAutopilot) -> Autopilot:
    """For mypy: MavlinkAutopilot implements the Autopilot Protocol (a missing or mistyped method fails `make lint`)."""
    return ap
