"""A fake ArduPilot Copter for the tests, written with pymavlink, on real loopback TCP or UDP sockets.

It follows what real ArduCopter (4.5/4.6 SITL) was observed to do on external navigation, not what would be
convenient for a client:

- **Silent until asked.** Its stream rates (SRn_*) are 0: only HEARTBEAT, STATUSTEXT, PARAM_VALUE and
  COMMAND_ACK arrive until SET_MESSAGE_INTERVAL (per message) or REQUEST_DATA_STREAM (per group) asks for
  SYS_STATUS, EKF_STATUS_REPORT, LOCAL_POSITION_NED, ATTITUDE, DISTANCE_SENSOR. ``refuse_message_interval``
  makes it an older firmware that only knows REQUEST_DATA_STREAM.
- **The origin is echoed once.** SET_GPS_GLOBAL_ORIGIN sets the origin and is answered with GPS_GLOBAL_ORIGIN
  only when none exists; afterwards it is ignored silently. MAV_CMD_REQUEST_MESSAGE(GPS_GLOBAL_ORIGIN) sends
  the origin when one is set. With an origin altitude of 0 it says "Field Elevation Set: 0m" every
  ``field_elevation_period_s``.
- **The EKF needs poses.** Its flags become healthy after ``ekf_converge_s`` of fresh poses (about 3 s on
  ArduPilot) with an origin; the pre-arm checks pass ``prearm_delay_s`` later ("Accels inconsistent" before;
  17-21 s on SITL). ODOMETRY other than MAV_FRAME_LOCAL_FRD / MAV_FRAME_BODY_FRD is dropped silently.
- **It flies its estimate.** The kinematic vehicle moves its EKF estimate towards the target; the truth is the
  estimate minus the estimate's error. While poses arrive the error is 0. When they stop, the horizontal error
  grows at ``drift_m_s`` (about 2 m in 8 s on SITL) and, when the height source EK3_SRC1_POSZ is the poses (6),
  the vertical estimate falls away at ``no_height_accel_m_s2`` (no height reference: in LAND the vehicle then
  climbs, as it did on SITL); with the barometer (1) or a rangefinder (2) the height stays right.
- **EKF failsafe.** ``vision_timeout_s`` after the last pose in flight (7-8 s on ArduPilot) it switches to
  LAND ("EKF Failsafe: changed to LAND Mode"); on touchdown it disarms.
- **Reboot** (``reboot``) drops a TCP link, answers nobody for a while and forgets streams, origin and mode.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from skyscout.autopilot.mavlink_frames import T_enu_flu_of  # noqa: E402
from skyscout.geometry import euler_to_matrix, make_T, matrix_to_quat_wxyz, quat_wxyz_to_matrix  # noqa: E402
from skyscout.messages import PoseEstimate  # noqa: E402

m = mavlink2
GUIDED, LAND, RTL, STABILIZE = 4, 9, 6, 0

#: the messages it can stream, and the REQUEST_DATA_STREAM groups that carry them on ArduPilot Copter
STREAMABLE = ("SYS_STATUS", "EKF_STATUS_REPORT", "LOCAL_POSITION_NED", "ATTITUDE", "DISTANCE_SENSOR")
STREAM_GROUPS = {m.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS",),
                 m.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED",),
                 m.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
                 m.MAV_DATA_STREAM_EXTRA3: ("EKF_STATUS_REPORT", "DISTANCE_SENSOR")}
_ID_NAME = {getattr(m, f"MAVLINK_MSG_ID_{n}"): n for n in STREAMABLE}


WAIT_SLACK = 3.0  # shared CI machines: a wait that is met returns at once, one that is not fails 3x later


def wait_for(pred, timeout_s: float = 5.0, what: str = "condition") -> None:
    """Poll ``pred`` until true; AssertionError after ``timeout_s`` x ``WAIT_SLACK`` (the fake runs in real time)."""
    deadline = time.monotonic() + timeout_s * WAIT_SLACK
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


class FakeArduPilot:
    """An ArduPilot Copter stand-in on 127.0.0.1 (TCP server, or UDP answering its last peer)."""

    def __init__(self, transport: str = "tcp", *, prearm_delay_s: float = 0.4, ekf_converge_s: float = 0.3,
                 vision_timeout_s: float = 0.6, signing_key: bytes | None = None, speed_m_s: float = 2.0,
                 refuse_takeoff: bool = False, refuse_message_interval: bool = False, mute: bool = False,
                 drift_m_s: float = 0.25, no_height_accel_m_s2: float = 0.5, heartbeat_period_s: float = 0.1,
                 field_elevation_period_s: float = 1.0) -> None:
        self.transport = transport
        self.refuse_takeoff, self.refuse_message_interval, self.mute = refuse_takeoff, refuse_message_interval, mute
        self.prearm_delay_s, self.ekf_converge_s, self.vision_timeout_s = prearm_delay_s, ekf_converge_s, \
            vision_timeout_s
        self.speed, self.drift_m_s, self.no_height_accel = speed_m_s, drift_m_s, no_height_accel_m_s2
        self.heartbeat_period_s, self.field_elevation_period_s = heartbeat_period_s, field_elevation_period_s
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            self.mav.signing.allow_unsigned_callback = lambda _m, _id: False
        self.lock = threading.RLock()
        self.t0 = time.monotonic()
        self.params: dict[str, float] = {"VISO_TYPE": 0.0, "EK3_SRC1_POSXY": 3.0, "EK3_SRC1_VELXY": 3.0,
                                         "EK3_SRC1_POSZ": 1.0, "EK3_SRC1_VELZ": 3.0, "EK3_SRC1_YAW": 1.0,
                                         "GPS1_TYPE": 1.0, "VISO_POS_X": 0.0, "VISO_POS_Y": 0.0, "VISO_POS_Z": 0.0,
                                         "AHRS_EKF_TYPE": 3.0, "EK3_ENABLE": 1.0, "EK2_ENABLE": 0.0,
                                         "COMPASS_USE": 1.0, "ARMING_CHECK": 1.0, "FS_EKF_ACTION": 1.0,
                                         "RNGFND1_TYPE": 0.0}
        self._boot()
        # what it saw (kept across reboots)
        self.odometry: list[tuple[float, object]] = []  # (monotonic arrival, message) accepted
        self.vpe: list[object] = []
        self.dropped_odometry = 0
        self.commands: list[tuple[int, int]] = []  # (command, result)
        self.position_targets: list[object] = []
        self.received_types: list[str] = []
        self.sent_types: list[str] = []
        self.origin_sets = 0  # SET_GPS_GLOBAL_ORIGIN that set the origin
        self.bad_signature = 0
        self.texts: list[str] = []
        self.peak_altitude_m = 0.0  # the highest true altitude since the last reset_peak()
        self.baro_offset_m = 0.0  # with EK3_SRC1_POSZ=1 the EKF's height is the truth + this (NED: + is low)
        # sockets
        self._stop = threading.Event()
        self._peer = None
        self._client: socket.socket | None = None
        self._down_until = 0.0
        if transport == "tcp":
            self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._server.bind(("127.0.0.1", 0))
            self._server.listen(1)
            self._server.settimeout(0.02)
        else:
            self._server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._server.bind(("127.0.0.1", 0))
            self._server.settimeout(0.02)
        self.port = self._server.getsockname()[1]
        self.url = f"{'tcp' if transport == 'tcp' else 'udpout'}:127.0.0.1:{self.port}"
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _boot(self) -> None:
        """The state a (re)boot starts from."""
        self.true_ned = np.zeros(3)
        self.true_vel_ned = np.zeros(3)
        self.true_yaw_ned = math.radians(90.0)  # facing east = ENU yaw 0
        self.err_ned = np.zeros(3)  # EKF estimate minus truth
        self.err_vz = 0.0
        self.ekf_q = np.array([1.0, 0, 0, 0])
        self.target_ned: np.ndarray | None = None  # in the estimate's frame
        self.target_yaw: float | None = None
        self.mode, self.armed, self.origin, self.origin_alt_mm = STABILIZE, False, False, 0
        self.last_vision: float | None = None
        self.vision_since: float | None = None
        self.ekf_healthy_since: float | None = None
        self.intervals: dict[str, float] = {}  # message -> period (s); SRn_* = 0: nothing streams
        self._next_send: dict[str, float] = {}
        self._next_field_elevation = 0.0

    # --- test controls ------------------------------------------------------------------------------
    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for s in (self._client, self._server):
            if s is not None:
                s.close()

    def drop_link(self, down_s: float) -> None:
        """The TCP connection closes and nobody answers for ``down_s`` (the vehicle keeps its state)."""
        with self.lock:
            if self._client is not None:
                self._client.close()
                self._client = None
            self._down_until = time.monotonic() + down_s

    def reboot(self, down_s: float) -> None:
        """A reboot: the link drops, and streams, origin, mode and EKF start again from nothing."""
        with self.lock:
            self.drop_link(down_s)
            self._boot()

    @property
    def ekf_ned(self) -> np.ndarray:
        return self.true_ned + self.err_ned

    def true_pose_enu(self, t: float, reset_counter: int = 0) -> PoseEstimate:
        """What a perfect camera at VISO_POS would report: the body pose in ENU/FLU."""
        with self.lock:
            T_ned_frd = make_T(euler_to_matrix(0.0, 0.0, self.true_yaw_ned), self.true_ned)
        return PoseEstimate(t, T_enu_flu_of(T_ned_frd), 0.9, reset_counter)

    def odometry_rate_hz(self, window_s: float = 1.0) -> float:
        with self.lock:
            times = [a for a, _ in self.odometry]
        recent = [a for a in times if a >= times[-1] - window_s]
        return (len(recent) - 1) / (recent[-1] - recent[0])

    def reset_peak(self) -> None:
        with self.lock:
            self.peak_altitude_m = -self.true_ned[2]

    # --- wire -------------------------------------------------------------------------------------
    def _send(self, msg) -> None:
        with self.lock:
            buf = msg.pack(self.mav)
            try:
                if self.transport == "tcp" and self._client is not None:
                    self._client.sendall(buf)
                elif self.transport == "udp" and self._peer is not None:
                    self._server.sendto(buf, self._peer)
                else:
                    return
                self.sent_types.append(msg.get_type())
            except OSError:
                pass

    def _text(self, severity: int, text: str) -> None:
        self.texts.append(text)
        self._send(self.mav.statustext_encode(severity, text.encode()))

    def _receive(self) -> bytes:
        now = time.monotonic()
        if now < self._down_until:
            if self.transport == "tcp":
                try:  # refuse: accept and close at once, like a port nobody serves
                    c, _ = self._server.accept()
                    c.close()
                except OSError:
                    pass
            time.sleep(0.01)
            return b""
        try:
            if self.transport == "tcp":
                if self._client is None:
                    c, _ = self._server.accept()
                    c.settimeout(0.02)
                    with self.lock:
                        self._client = c
                    return b""
                data = self._client.recv(4096)
                if not data:
                    with self.lock:
                        self._client.close()
                        self._client = None
                return data
            data, self._peer = self._server.recvfrom(65536)
            return data
        except (TimeoutError, socket.timeout, BlockingIOError):
            return b""
        except OSError:
            return b""

    def _loop(self) -> None:
        last_tick = time.monotonic()
        next_hb = 0.0
        while not self._stop.is_set():
            data = self._receive()
            if data:
                try:
                    msgs = self.mav.parse_buffer(data) or []
                except mavlink2.MAVError:
                    self.bad_signature += 1
                    msgs = []
                for msg in msgs:
                    if msg.get_type() == "BAD_DATA":
                        if "signature" in str(getattr(msg, "reason", "")).lower():
                            self.bad_signature += 1
                        continue
                    with self.lock:
                        self._handle(msg)
            now = time.monotonic()
            with self.lock:
                self._physics(now - last_tick, now)
                if now < self._down_until:
                    last_tick = now
                    continue
                if now >= next_hb:
                    next_hb = now + self.heartbeat_period_s
                    self._send(self.mav.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                         m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                                         | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0),
                                                         self.mode, m.MAV_STATE_ACTIVE if self.armed
                                                         else m.MAV_STATE_STANDBY))
                self._stream(now)
            last_tick = now

    # --- ArduPilot-like behaviour -----------------------------------------------------------------
    def _vision_fresh(self, now: float) -> bool:
        return self.last_vision is not None and now - self.last_vision < 0.3

    def _ekf_flags(self, now: float) -> int:
        converged = self.vision_since is not None and now - self.vision_since >= self.ekf_converge_s
        if not (self._vision_fresh(now) and converged):
            return m.EKF_ATTITUDE | m.EKF_CONST_POS_MODE
        flags = (m.EKF_ATTITUDE | m.EKF_VELOCITY_HORIZ | m.EKF_VELOCITY_VERT | m.EKF_POS_HORIZ_REL
                 | m.EKF_POS_VERT_ABS)
        return flags | (m.EKF_POS_HORIZ_ABS if self.origin else 0)

    def _prearm_ok(self, now: float) -> bool:
        return (self.origin and self.ekf_healthy_since is not None
                and now - self.ekf_healthy_since >= self.prearm_delay_s)

    def _encode(self, name: str, now: float):
        boot_ms = int(1e3 * (now - self.t0))
        if name == "SYS_STATUS":
            health = m.MAV_SYS_STATUS_PREARM_CHECK if self._prearm_ok(now) else 0
            return self.mav.sys_status_encode(m.MAV_SYS_STATUS_PREARM_CHECK, m.MAV_SYS_STATUS_PREARM_CHECK, health,
                                              0, 12000, 0, 100, 0, 0, 0, 0, 0, 0)
        if name == "EKF_STATUS_REPORT":
            return self.mav.ekf_status_report_encode(self._ekf_flags(now), 0.1, 0.1, 0.1, 0, 0)
        if name == "LOCAL_POSITION_NED":
            if self.last_vision is None:
                return None  # no position before the first pose
            p, v = self.ekf_ned, self.true_vel_ned
            return self.mav.local_position_ned_encode(boot_ms, p[0], p[1], p[2], v[0], v[1], v[2])
        if name == "ATTITUDE":
            R = quat_wxyz_to_matrix(self.ekf_q)
            return self.mav.attitude_encode(boot_ms, 0, 0, math.atan2(R[1, 0], R[0, 0]), 0, 0, 0)
        if name == "DISTANCE_SENSOR":
            height_cm = int(round(100 * max(0.0, -self.true_ned[2])))
            return self.mav.distance_sensor_encode(boot_ms, 4, 400, max(height_cm, 5), 0, 0,
                                                   m.MAV_SENSOR_ROTATION_PITCH_270, 0)
        if name == "GPS_GLOBAL_ORIGIN":
            return self.mav.gps_global_origin_encode(514779000, -15000, self.origin_alt_mm) if self.origin else None
        raise KeyError(name)

    def _stream(self, now: float) -> None:
        for name, period in self.intervals.items():
            if now >= self._next_send.get(name, 0.0):
                self._next_send[name] = now + period
                msg = self._encode(name, now)
                if msg is not None:
                    self._send(msg)
        if self.origin and self.origin_alt_mm == 0 and now >= self._next_field_elevation:
            self._next_field_elevation = now + self.field_elevation_period_s
            self._text(m.MAV_SEVERITY_INFO, "Field Elevation Set: 0m")

    def _physics(self, dt: float, now: float) -> None:
        fresh = self._vision_fresh(now)
        if not fresh:
            self.vision_since = None
        healthy = self._ekf_flags(now) & m.EKF_POS_HORIZ_ABS
        if healthy and self.ekf_healthy_since is None:
            self.ekf_healthy_since = now
        if not healthy:
            self.ekf_healthy_since = None
        flying = self.armed and self.true_ned[2] < -0.05
        if flying and self.last_vision is not None and not fresh:  # dead reckoning: the estimate wanders off
            d = np.zeros(3)
            d[:2] = self.drift_m_s * dt * np.array([0.6, 0.8])
            if self.params["EK3_SRC1_POSZ"] == 6:  # no height reference left: the estimate falls away
                self.err_vz += self.no_height_accel * dt
                d[2] = self.err_vz * dt
            self.err_ned += d
            self.true_ned = self.true_ned - d  # the controller holds the estimate: the truth moves instead
        if flying and self.mode != LAND and self.last_vision is not None \
                and now - self.last_vision > self.vision_timeout_s and self.params["FS_EKF_ACTION"] != 0:
            self.mode = LAND  # ArduPilot's EKF failsafe
            self._text(m.MAV_SEVERITY_CRITICAL, "EKF Failsafe: changed to LAND Mode")
        if not self.armed:
            return
        est = self.ekf_ned
        if self.mode == LAND:
            self.target_ned = np.array([est[0], est[1], est[2] + 10.0])  # descend until the ground stops it
        elif self.mode == RTL and self.target_ned is not None:
            self.target_ned = np.array([0.0, 0.0, est[2]])
            if np.linalg.norm(est[:2]) < 0.05:
                self.mode = LAND
        self.true_vel_ned = np.zeros(3)
        if self.target_ned is not None and dt > 0:
            d = self.target_ned - est
            speed = 0.5 if self.mode == LAND else self.speed
            step = min(float(np.linalg.norm(d)), speed * dt)
            if step > 0:
                self.true_ned = self.true_ned + d / np.linalg.norm(d) * step
        if self.target_yaw is not None and self.mode == GUIDED:
            e = (self.target_yaw - self.true_yaw_ned + math.pi) % (2 * math.pi) - math.pi
            self.true_yaw_ned += float(np.clip(e, -3.0 * dt, 3.0 * dt))
        if dt > 0:
            self.true_vel_ned = (self.true_ned - (est - self.err_ned)) / dt
        self.peak_altitude_m = max(self.peak_altitude_m, -self.true_ned[2])
        if self.true_ned[2] >= -1e-3 and self.mode == LAND:
            self.true_ned[2] = 0.0  # touchdown
            self.armed = False
            self.target_ned = None
            self._text(m.MAV_SEVERITY_INFO, "Disarming motors")

    def _ack(self, command: int, result: int) -> None:
        self.commands.append((command, result))
        self._send(self.mav.command_ack_encode(command, result))

    def _handle(self, msg) -> None:
        if self.mute:
            return
        kind = msg.get_type()
        self.received_types.append(kind)
        now = time.monotonic()
        if kind == "ODOMETRY":
            if msg.frame_id != m.MAV_FRAME_LOCAL_FRD or msg.child_frame_id != m.MAV_FRAME_BODY_FRD:
                self.dropped_odometry += 1  # ArduPilot drops these silently
                return
            self.odometry.append((now, msg))
            self._vision(now, np.array([msg.x, msg.y, msg.z]), np.array(msg.q))
        elif kind == "VISION_POSITION_ESTIMATE":
            self.vpe.append(msg)
            self._vision(now, np.array([msg.x, msg.y, msg.z]),
                         matrix_to_quat_wxyz(euler_to_matrix(msg.roll, msg.pitch, msg.yaw)))
        elif kind == "SET_GPS_GLOBAL_ORIGIN":
            if not self.origin:  # once an origin exists the message is ignored, without an answer
                self.origin, self.origin_alt_mm = True, int(msg.altitude)
                self.origin_sets += 1
                self._send(self._encode("GPS_GLOBAL_ORIGIN", now))
        elif kind == "REQUEST_DATA_STREAM":
            names = STREAMABLE if msg.req_stream_id == m.MAV_DATA_STREAM_ALL else \
                STREAM_GROUPS.get(msg.req_stream_id, ())
            for name in names:
                if msg.start_stop and msg.req_message_rate > 0:
                    self.intervals[name] = 1.0 / msg.req_message_rate
                else:
                    self.intervals.pop(name, None)
        elif kind == "COMMAND_LONG":
            self._command(msg, now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if self.mode == GUIDED and self.armed and msg.coordinate_frame == m.MAV_FRAME_LOCAL_NED:
                self.position_targets.append(msg)
                self.target_ned = np.array([msg.x, msg.y, msg.z])
                if not msg.type_mask & m.POSITION_TARGET_TYPEMASK_YAW_IGNORE:
                    self.target_yaw = msg.yaw
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id.rstrip("\x00")
            if name in self.params:
                self._param_value(name)
        elif kind == "PARAM_SET":
            name = msg.param_id.rstrip("\x00")
            if name in self.params:
                self.params[name] = float(msg.param_value)
                self._param_value(name)

    def _param_value(self, name: str) -> None:
        names = sorted(self.params)
        self._send(self.mav.param_value_encode(name.encode(), self.params[name], m.MAV_PARAM_TYPE_REAL32,
                                               len(names), names.index(name)))

    def _vision(self, now: float, p_sensor_ned: np.ndarray, q: np.ndarray) -> None:
        R = quat_wxyz_to_matrix(q)
        off = np.array([self.params["VISO_POS_X"], self.params["VISO_POS_Y"], self.params["VISO_POS_Z"]])
        est = p_sensor_ned - R @ off  # the lever arm, removed as ArduPilot does with VISO_POS_*
        if self.params["EK3_SRC1_POSZ"] == 1:  # the height is the barometer's, with its drift
            est[2] = self.true_ned[2] + self.baro_offset_m
        if not self._vision_fresh(now):
            self.vision_since = now
        self.err_ned, self.err_vz = est - self.true_ned, 0.0  # a pose resets the estimate onto it
        self.ekf_q = q
        self.last_vision = now

    def _command(self, msg, now: float) -> None:
        c = msg.command
        if c == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = _ID_NAME.get(int(msg.param1))
            if self.refuse_message_interval:
                self._ack(c, m.MAV_RESULT_UNSUPPORTED)
                return
            if name is not None:
                if msg.param2 < 0:
                    self.intervals.pop(name, None)
                else:
                    self.intervals[name] = 0.25 if msg.param2 == 0 else 1e-6 * msg.param2
            self._ack(c, m.MAV_RESULT_ACCEPTED if name is not None else m.MAV_RESULT_FAILED)
        elif c == m.MAV_CMD_REQUEST_MESSAGE:
            self._ack(c, m.MAV_RESULT_ACCEPTED)
            if int(msg.param1) == m.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN and self.origin:
                self._send(self._encode("GPS_GLOBAL_ORIGIN", now))
            elif int(msg.param1) in _ID_NAME:
                enc = self._encode(_ID_NAME[int(msg.param1)], now)
                if enc is not None:
                    self._send(enc)
        elif c == m.MAV_CMD_DO_SET_MODE:
            self.mode = int(msg.param2)
            self._ack(c, m.MAV_RESULT_ACCEPTED)
        elif c == m.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1.0:
                if not self.origin:
                    self._ack(c, m.MAV_RESULT_FAILED)
                    self._text(m.MAV_SEVERITY_CRITICAL, "PreArm: AHRS: waiting for home")
                elif not self._prearm_ok(now):
                    self._ack(c, m.MAV_RESULT_FAILED)
                    self._text(m.MAV_SEVERITY_CRITICAL, "PreArm: Accels inconsistent")
                else:
                    self.armed = True
                    self._ack(c, m.MAV_RESULT_ACCEPTED)
            else:
                self.armed = False
                self._ack(c, m.MAV_RESULT_ACCEPTED)
        elif c == m.MAV_CMD_NAV_TAKEOFF:
            if self.refuse_takeoff:
                self._ack(c, m.MAV_RESULT_FAILED)
                self._text(m.MAV_SEVERITY_WARNING, "Takeoff: throttle too low")
            elif self.armed and self.mode == GUIDED:
                est = self.ekf_ned
                self.target_ned = np.array([est[0], est[1], est[2] - msg.param7])
                self._ack(c, m.MAV_RESULT_ACCEPTED)
            else:
                self._ack(c, m.MAV_RESULT_FAILED)
        else:
            self._ack(c, m.MAV_RESULT_UNSUPPORTED)
