"""MavlinkAutopilot against a fake ArduPilot written with pymavlink, over real loopback TCP and UDP sockets.

The fake behaves as ArduPilot Copter is documented to on external navigation: its EKF follows the vision
poses it accepts (ODOMETRY only in MAV_FRAME_LOCAL_FRD / MAV_FRAME_BODY_FRD, others dropped silently; the
VISO_POS lever arm removed), it refuses to arm before an EKF origin ("AHRS: waiting for home") and before its
pre-arm checks pass (which happens ``prearm_delay_s`` after the EKF is healthy; ~17 s on a real vehicle), it
flies a kinematic vehicle in GUIDED, and it lands by itself when vision stops for ``vision_timeout_s``
(about 7 s on ArduPilot; short here so the test is fast). It is not ArduPilot: SITL is not available here.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from skyscout.autopilot.base import Autopilot, FlightMode  # noqa: E402
from skyscout.autopilot.mavlink import (  # noqa: E402
    MavlinkAutopilot,
    check_connection_string,
    external_nav_of,
    load_signing_key,
    range_from_distance_sensor,
)
from skyscout.autopilot.mavlink_frames import (  # noqa: E402
    T_enu_flu_of,
    T_ned_frd_of,
    pose_enu_to_ned,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from skyscout.autopilot.params import ardupilot_parameters, parameter_table  # noqa: E402
from skyscout.errors import AutopilotError, ConfigError  # noqa: E402
from skyscout.geometry import euler_to_matrix, make_T, quat_wxyz_to_matrix  # noqa: E402
from skyscout.hardware_config import MavlinkConfig  # noqa: E402
from skyscout.messages import PoseEstimate, RangeStatus  # noqa: E402

m = mavlink2
GUIDED, LAND, RTL, STABILIZE = 4, 9, 6, 0


def _wait(pred, timeout_s: float = 5.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


class FakeArduPilot:
    """A pymavlink ArduPilot Copter stand-in on 127.0.0.1 (TCP server, or UDP answering its last peer)."""

    def __init__(self, transport: str = "tcp", *, prearm_delay_s: float = 0.4, vision_timeout_s: float = 0.6,
                 signing_key: bytes | None = None, speed_m_s: float = 2.0, refuse_takeoff: bool = False) -> None:
        self.transport = transport
        self.refuse_takeoff = refuse_takeoff
        self.prearm_delay_s, self.vision_timeout_s, self.speed = prearm_delay_s, vision_timeout_s, speed_m_s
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
        # vehicle
        self.true_ned = np.zeros(3)
        self.true_vel_ned = np.zeros(3)
        self.true_yaw_ned = math.radians(90.0)  # facing east = ENU yaw 0
        self.ekf_ned = np.full(3, np.nan)
        self.ekf_q = np.array([1.0, 0, 0, 0])
        self.target_ned: np.ndarray | None = None
        self.target_yaw: float | None = None
        self.mode, self.armed, self.origin = STABILIZE, False, False
        self.last_vision: float | None = None
        self.ekf_healthy_since: float | None = None
        self.params: dict[str, float] = {"VISO_TYPE": 0.0, "EK3_SRC1_POSXY": 3.0, "EK3_SRC1_VELXY": 3.0,
                                         "EK3_SRC1_POSZ": 1.0, "EK3_SRC1_VELZ": 3.0, "EK3_SRC1_YAW": 1.0,
                                         "GPS1_TYPE": 1.0, "VISO_POS_X": 0.0, "VISO_POS_Y": 0.0, "VISO_POS_Z": 0.0,
                                         "AHRS_EKF_TYPE": 3.0, "EK3_ENABLE": 1.0, "EK2_ENABLE": 0.0,
                                         "COMPASS_USE": 1.0, "ARMING_CHECK": 1.0}
        # what it saw
        self.odometry: list[tuple[float, object]] = []  # (monotonic arrival, message) accepted
        self.vpe: list[object] = []
        self.dropped_odometry = 0
        self.commands: list[tuple[int, int]] = []  # (command, result)
        self.position_targets: list[object] = []
        self.received_types: list[str] = []
        self.bad_signature = 0
        self.texts: list[str] = []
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

    # --- test controls ------------------------------------------------------------------------------
    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for s in (self._client, self._server):
            if s is not None:
                s.close()

    def drop_link(self, down_s: float) -> None:
        """A reboot: the TCP connection closes and nobody answers for ``down_s``."""
        with self.lock:
            if self._client is not None:
                self._client.close()
                self._client = None
            self._down_until = time.monotonic() + down_s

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

    # --- wire -------------------------------------------------------------------------------------
    def _send(self, msg) -> None:
        with self.lock:
            buf = msg.pack(self.mav)
            try:
                if self.transport == "tcp" and self._client is not None:
                    self._client.sendall(buf)
                elif self.transport == "udp" and self._peer is not None:
                    self._server.sendto(buf, self._peer)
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
        next_hb = next_stream = 0.0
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
            last_tick = now
            if now >= next_hb:
                next_hb = now + 0.1
                self._send(self.mav.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                     m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                                     | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0),
                                                     self.mode, m.MAV_STATE_ACTIVE if self.armed
                                                     else m.MAV_STATE_STANDBY))
            if now >= next_stream:
                next_stream = now + 0.05
                self._stream(now)

    # --- ArduPilot-like behaviour -----------------------------------------------------------------
    def _vision_fresh(self, now: float) -> bool:
        return self.last_vision is not None and now - self.last_vision < 0.3

    def _ekf_flags(self, now: float) -> int:
        if not self._vision_fresh(now):
            return m.EKF_ATTITUDE | m.EKF_CONST_POS_MODE
        flags = (m.EKF_ATTITUDE | m.EKF_VELOCITY_HORIZ | m.EKF_VELOCITY_VERT | m.EKF_POS_HORIZ_REL
                 | m.EKF_POS_VERT_ABS)
        return flags | (m.EKF_POS_HORIZ_ABS if self.origin else 0)

    def _prearm_ok(self, now: float) -> bool:
        return (self.origin and self.ekf_healthy_since is not None
                and now - self.ekf_healthy_since >= self.prearm_delay_s)

    def _stream(self, now: float) -> None:
        flags = self._ekf_flags(now)
        health = m.MAV_SYS_STATUS_PREARM_CHECK if self._prearm_ok(now) else 0
        self._send(self.mav.sys_status_encode(m.MAV_SYS_STATUS_PREARM_CHECK, m.MAV_SYS_STATUS_PREARM_CHECK, health,
                                              0, 12000, 0, 100, 0, 0, 0, 0, 0, 0))
        self._send(self.mav.ekf_status_report_encode(flags, 0.1, 0.1, 0.1, 0, 0))
        boot_ms = int(1e3 * (now - self.t0))
        if np.all(np.isfinite(self.ekf_ned)):
            p = self.ekf_ned
            v = self.true_vel_ned
            self._send(self.mav.local_position_ned_encode(boot_ms, p[0], p[1], p[2], v[0], v[1], v[2]))
            yaw = math.atan2(quat_wxyz_to_matrix(self.ekf_q)[1, 0], quat_wxyz_to_matrix(self.ekf_q)[0, 0])
            self._send(self.mav.attitude_encode(boot_ms, 0, 0, yaw, 0, 0, 0))
        height_cm = int(round(100 * max(0.0, -self.true_ned[2])))
        self._send(self.mav.distance_sensor_encode(boot_ms, 4, 400, max(height_cm, 5), 0, 0,
                                                   m.MAV_SENSOR_ROTATION_PITCH_270, 0))
        if self.origin:
            self._send(self.mav.gps_global_origin_encode(514779000, -15000, 0))

    def _physics(self, dt: float, now: float) -> None:
        fresh = self._vision_fresh(now)
        if fresh and self.origin and self.ekf_healthy_since is None:
            self.ekf_healthy_since = now
        if not fresh:
            self.ekf_healthy_since = None
        flying = self.armed and self.true_ned[2] < -0.05
        if flying and self.mode not in (LAND,) and self.last_vision is not None \
                and now - self.last_vision > self.vision_timeout_s:
            self.mode = LAND  # ArduPilot's EKF failsafe: land
            self._text(m.MAV_SEVERITY_CRITICAL, "EKF Failsafe: changed to LAND Mode")
        if not self.armed:
            return
        if self.mode == LAND:
            self.target_ned = np.array([self.true_ned[0], self.true_ned[1], 0.0])
        elif self.mode == RTL and self.target_ned is not None:
            self.target_ned = np.array([0.0, 0.0, self.true_ned[2]])
            if np.linalg.norm(self.true_ned[:2]) < 0.05:
                self.mode = LAND
        self.true_vel_ned = np.zeros(3)
        if self.target_ned is not None:
            d = self.target_ned - self.true_ned
            step = min(np.linalg.norm(d), self.speed * dt)
            if step > 0 and dt > 0:
                self.true_ned = self.true_ned + d / np.linalg.norm(d) * step
                self.true_vel_ned = d / np.linalg.norm(d) * step / dt
        if self.target_yaw is not None and self.mode == GUIDED:
            e = (self.target_yaw - self.true_yaw_ned + math.pi) % (2 * math.pi) - math.pi
            self.true_yaw_ned += float(np.clip(e, -3.0 * dt, 3.0 * dt))
        if self.mode == LAND and self.true_ned[2] >= -1e-3:
            self.true_ned[2] = 0.0
            self.armed = False
            self.target_ned = None
            self._text(m.MAV_SEVERITY_INFO, "Disarming motors")

    def _ack(self, command: int, result: int) -> None:
        self.commands.append((command, result))
        self._send(self.mav.command_ack_encode(command, result))

    def _handle(self, msg) -> None:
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
            q = np.array([1.0, 0, 0, 0])
            R = euler_to_matrix(msg.roll, msg.pitch, msg.yaw)
            from skyscout.geometry import matrix_to_quat_wxyz

            q = matrix_to_quat_wxyz(R)
            self._vision(now, np.array([msg.x, msg.y, msg.z]), q)
        elif kind == "SET_GPS_GLOBAL_ORIGIN":
            self.origin = True
            self._send(self.mav.gps_global_origin_encode(msg.latitude, msg.longitude, msg.altitude))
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
        self.ekf_ned = p_sensor_ned - R @ off  # the lever arm, removed as ArduPilot does with VISO_POS_*
        self.ekf_q = q
        self.last_vision = now

    def _command(self, msg, now: float) -> None:
        c = msg.command
        if c == m.MAV_CMD_DO_SET_MODE:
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
                self.target_ned = np.array([self.true_ned[0], self.true_ned[1], self.true_ned[2] - msg.param7])
                self._ack(c, m.MAV_RESULT_ACCEPTED)
            else:
                self._ack(c, m.MAV_RESULT_FAILED)
        else:
            self._ack(c, m.MAV_RESULT_UNSUPPORTED)


class Camera:
    """A perfect onboard estimator: sends the fake's true pose through the autopilot at ``rate_hz``."""

    def __init__(self, fake: FakeArduPilot, ap: MavlinkAutopilot, rate_hz: float = 50.0) -> None:
        self.fake, self.ap, self.rate_hz = fake, ap, rate_hz
        self.t0 = time.monotonic()
        self.running = threading.Event()
        self.running.set()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            if self.running.is_set():
                self.ap.send_vision_pose(self.fake.true_pose_enu(time.monotonic() - self.t0))
            next_t += 1.0 / self.rate_hz
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)


def _config(url: str, **kw) -> MavlinkConfig:
    base = dict(connection=url, heartbeat_hz=5.0, link_timeout_s=0.6, reconnect_interval_s=0.2, connect_timeout_s=5,
                command_timeout_s=2.0, ready_timeout_s=5.0, origin_timeout_s=3.0, land_timeout_s=10.0,
                vision_loss_s=0.3, sensor_offset_m=(0.10, 0.0, -0.02))
    base.update(kw)
    return MavlinkConfig(**base)


@pytest.fixture
def fake():
    f = FakeArduPilot("tcp")
    f.params.update(VISO_POS_X=0.10, VISO_POS_Y=0.0, VISO_POS_Z=0.02)  # as autopilot-setup computes them
    yield f
    f.close()


@pytest.fixture
def ap(fake):
    a = MavlinkAutopilot(_config(fake.url))
    yield a
    a.close()


# --- pure conversions --------------------------------------------------------------------------------


def test_enu_to_ned_known_poses_exact() -> None:
    # identity: body facing east, level -> NED yaw +90 deg, FRD z down
    p, q, rpy = pose_enu_to_ned(np.eye(4))
    assert np.array_equal(p, np.zeros(3))
    np.testing.assert_allclose(rpy, [0.0, 0.0, math.pi / 2], atol=1e-15)
    np.testing.assert_allclose(q, [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], atol=1e-15)
    # a position: ENU (1, 2, 3) -> NED (2, 1, -3), exactly
    p, _, _ = pose_enu_to_ned(make_T(np.eye(3), [1.0, 2.0, 3.0]))
    assert p.tolist() == [2.0, 1.0, -3.0]
    # facing north in ENU (yaw +90) -> NED yaw 0: the FRD body axes are the NED axes
    T = make_T(euler_to_matrix(0.0, 0.0, math.pi / 2), [0.5, -1.0, 1.0])
    T_ned = T_ned_frd_of(T)
    np.testing.assert_allclose(T_ned[:3, :3], np.eye(3), atol=1e-15)
    assert T_ned[:3, 3].tolist() == [-1.0, 0.5, -1.0]
    # FLU pitch +10 deg (about +y left) is nose down; FRD pitch (about +y right) is nose up: the sign flips
    _, _, rpy = pose_enu_to_ned(make_T(euler_to_matrix(0.0, math.radians(10), 0.0), [0, 0, 0]))
    np.testing.assert_allclose(rpy, [0.0, -math.radians(10), math.pi / 2], atol=1e-12)
    # positive roll is right wing down in both FLU and FRD (both about x forward): the sign stays
    _, _, rpy = pose_enu_to_ned(make_T(euler_to_matrix(math.radians(-20), 0.0, 0.0), [0, 0, 0]))
    np.testing.assert_allclose(rpy, [math.radians(-20), 0.0, math.pi / 2], atol=1e-12)
    # round trip of random poses
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = make_T(euler_to_matrix(*rng.uniform(-1, 1, 3)), rng.uniform(-5, 5, 3))
        np.testing.assert_allclose(T_enu_flu_of(T_ned_frd_of(T)), T, atol=1e-14)
    for yaw in (0.0, 0.3, -2.0, math.pi / 2):
        assert yaw_ned_to_enu(yaw_enu_to_ned(yaw)) == pytest.approx(yaw, abs=1e-15)


def test_external_nav_moves_the_pose_to_the_sensor_and_keeps_quality_in_range() -> None:
    T = make_T(euler_to_matrix(0.0, 0.0, math.pi / 2), [1.0, 2.0, 1.0])  # facing north (ENU +y)
    nav = external_nav_of(PoseEstimate(1.5, T, 1.7, 3), np.array([0.1, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), 258)
    np.testing.assert_allclose(nav.position_ned_m, [2.1, 1.0, -1.0], atol=1e-12)  # 10 cm ahead = north
    np.testing.assert_allclose(nav.velocity_frd_m_s, [1.0, 0.0, 0.0], atol=1e-12)  # forward in the body
    assert nav.time_usec == 1_500_000 and nav.quality_percent == 100 and nav.reset_counter == 2


def test_connection_strings_bind_only_what_is_named() -> None:
    assert check_connection_string("udpin:127.0.0.1:14550") == "udpin:127.0.0.1:14550"
    assert check_connection_string("/dev/ttyACM0") == "/dev/ttyACM0"
    for url in ("udpin:0.0.0.0:14550", "tcpin:0.0.0.0:5760", "udp:0.0.0.0:14550"):
        with pytest.raises(ConfigError, match="all interfaces"):
            check_connection_string(url)
    assert check_connection_string("udpin:0.0.0.0:14550", allow_all_interfaces=True)
    with pytest.raises(ConfigError):
        check_connection_string("tcp:localhost")
    with pytest.raises(ConfigError):
        MavlinkAutopilot(MavlinkConfig(connection="udpin:0.0.0.0:14550"), connect=False)


def test_distance_sensor_readings() -> None:
    r = range_from_distance_sensor(2.0, 123, 4, 400)
    assert r.range_m == pytest.approx(1.23) and r.status == RangeStatus.VALID and r.max_range_m == 4.0
    assert range_from_distance_sensor(2.0, 401, 4, 400).status == RangeStatus.NO_TARGET
    assert range_from_distance_sensor(2.0, 0, 4, 400) is None


def test_ardupilot_parameters_follow_message_and_offset() -> None:
    odo = {p.name: p for p in ardupilot_parameters("ODOMETRY", (0.10, 0.02, -0.03))}
    vpe = {p.name: p.value for p in ardupilot_parameters("VISION_POSITION_ESTIMATE", (0.0, 0.0, 0.0))}
    assert odo["EK3_SRC1_POSXY"].value == 6 and odo["EK3_SRC1_YAW"].value == 6 and odo["GPS1_TYPE"].value == 0
    assert odo["EK3_SRC1_VELXY"].value == 6 and vpe["EK3_SRC1_VELXY"] == 0
    assert odo["EK3_SRC1_POSZ"].value == 6
    assert (odo["VISO_POS_X"].value, odo["VISO_POS_Y"].value, odo["VISO_POS_Z"].value) == (0.10, -0.02, 0.03)
    assert odo["VISO_TYPE"].value == 1 and odo["VISO_TYPE"].reboot
    rz = {p.name: p.value for p in ardupilot_parameters("ODOMETRY", (0, 0, 0), "rangefinder")}
    assert rz["EK3_SRC1_POSZ"] == 2
    rows = parameter_table(ardupilot_parameters("ODOMETRY", (0, 0, 0)), {"GPS1_TYPE": 0.0, "VISO_TYPE": 0.0})
    by = {r["name"]: r for r in rows}
    assert not by["GPS1_TYPE"]["change"] and by["VISO_TYPE"]["change"] and by["EK3_SRC1_YAW"]["current"] is None


def test_signing_key_file(tmp_path: Path) -> None:
    raw = bytes(range(32))
    (tmp_path / "raw.key").write_bytes(raw)
    (tmp_path / "pass.key").write_text("correct horse battery staple\n")
    assert load_signing_key(tmp_path / "raw.key") == raw
    k = load_signing_key(tmp_path / "pass.key")
    assert len(k) == 32 and k != raw
    with pytest.raises(ConfigError):
        load_signing_key(tmp_path / "missing.key")


# --- against the fake -----------------------------------------------------------------------------------


def test_full_sequence_origin_wait_guided_arm_takeoff_target_land(fake: FakeArduPilot, ap: MavlinkAutopilot) -> None:
    assert isinstance(ap, Autopilot)
    cam = Camera(fake, ap, rate_hz=50.0)
    try:
        # no origin yet: the vehicle refuses and says why
        with pytest.raises(AutopilotError, match="waiting for home"):
            ap.arm()
        ap.set_origin()
        # origin set, but pre-arm checks are still failing (the EKF has only just become healthy)
        with pytest.raises(AutopilotError, match="Accels inconsistent"):
            ap.arm()
        ap.wait_ready()
        r = ap.readiness()
        assert r.ready and r.reason == "ready"
        ap.arm()
        assert ap.armed and ap.mode_name == "GUIDED" and ap.state().mode == FlightMode.ARMED
        ap.takeoff(1.0)
        assert ap.state().mode == FlightMode.TAKEOFF
        _wait(lambda: ap.at_target(0.03), 5.0, "take-off altitude")
        assert fake.true_ned[2] == pytest.approx(-1.0, abs=0.05)
        ap.goto(np.array([1.0, 0.5, 1.2]), 0.5)  # ENU target, yaw 0.5 rad left of east
        _wait(lambda: ap.at_target(0.03) and abs(ap.state().yaw_rad - 0.5) < 0.05, 5.0, "position target")
        np.testing.assert_allclose(fake.true_ned, [0.5, 1.0, -1.2], atol=0.05)  # NED of ENU (1, 0.5, 1.2)
        assert fake.position_targets[-1].yaw == pytest.approx(math.pi / 2 - 0.5)
        st = ap.state()
        np.testing.assert_allclose(st.position_m, [1.0, 0.5, 1.2], atol=0.05)  # the EKF: VISO_POS removed
        ap.land()
        assert ap.state().mode == FlightMode.LAND
        ap.wait_disarmed()
        assert ap.state().mode == FlightMode.DISARMED and fake.true_ned[2] == 0.0
        # >= 30 Hz external navigation reached the vehicle, all in the frames ArduPilot accepts
        assert fake.dropped_odometry == 0 and len(fake.odometry) > 50
        assert fake.odometry_rate_hz() >= 30.0
        o = fake.odometry[-1][1]
        assert o.quality == 90 and o.estimator_type == m.MAV_ESTIMATOR_TYPE_VIO
        assert "HEARTBEAT" in fake.received_types  # heartbeats both ways
        assert ap.stats.statustexts >= 3  # the two refusals and "Disarming motors" reached the log
    finally:
        cam.close()


def test_reset_counter_increments_on_every_reset(fake: FakeArduPilot, ap: MavlinkAutopilot) -> None:
    for i, stack_reset in enumerate([0, 0, 1, 1, 5, 5, 5, 6]):
        ap.send_vision_pose(PoseEstimate(0.1 * (i + 1), np.eye(4), 1.0, stack_reset))
    _wait(lambda: len(fake.odometry) == 8, 3.0, "8 ODOMETRY messages")
    assert [o.reset_counter for _, o in fake.odometry] == [0, 0, 1, 1, 2, 2, 2, 3]


def test_lost_and_stale_poses_are_never_sent(fake: FakeArduPilot, ap: MavlinkAutopilot) -> None:
    ap.send_vision_pose(PoseEstimate(1.0, np.eye(4), 0.8))
    ap.send_vision_pose(PoseEstimate(1.1, np.eye(4), -1.0))  # a lost odometry frame
    bad = np.eye(4)
    bad[0, 3] = np.nan
    ap.send_vision_pose(PoseEstimate(1.2, bad, 0.8))
    ap.send_vision_pose(PoseEstimate(1.0, np.eye(4), 0.8))  # stale: not newer than the last sent
    ap.send_vision_pose(PoseEstimate(1.3, np.eye(4), 0.8))
    _wait(lambda: len(fake.odometry) >= 2, 3.0, "2 ODOMETRY messages")
    time.sleep(0.2)
    assert [o.time_usec for _, o in fake.odometry] == [1_000_000, 1_300_000]
    assert ap.stats.poses_lost_not_sent == 2 and ap.stats.poses_stale_not_sent == 1 and ap.stats.poses_sent == 2


def test_vision_loss_is_detected_and_the_vehicle_lands_by_itself(fake: FakeArduPilot, ap: MavlinkAutopilot) -> None:
    cam = Camera(fake, ap)
    try:
        ap.prepare()
        ap.arm()
        ap.takeoff(0.8)
        _wait(ap.at_target, 5.0, "take-off")
        cam.running.clear()  # the camera stops: skyscout sends nothing
        n = len(fake.odometry)
        _wait(lambda: not ap.armed, 5.0, "the autopilot's own failsafe landing")
        assert len(fake.odometry) <= n + 1  # nothing (stale) was sent meanwhile
        events = [e.kind for e in ap.state().events]
        assert "vision_lost" in events and ap.stats.vision_losses == 1
        assert any("EKF Failsafe" in t for t in fake.texts)
    finally:
        cam.close()


def test_odometry_in_other_frames_is_dropped_by_the_fake(fake: FakeArduPilot, ap: MavlinkAutopilot) -> None:
    nan21 = [math.nan] + [0.0] * 20
    ap._send("odometry_send", 1000, m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_BODY_FRD, 0, 0, 0, [1, 0, 0, 0],
             0, 0, 0, 0, 0, 0, nan21, nan21, 0, 0, 50)
    _wait(lambda: fake.dropped_odometry == 1, 3.0, "the dropped frame")
    ap.send_vision_pose(PoseEstimate(1.0, np.eye(4), 1.0))
    _wait(lambda: len(fake.odometry) == 1, 3.0, "the accepted frame")
    assert fake.dropped_odometry == 1


def test_vision_position_estimate_message(fake: FakeArduPilot) -> None:
    with MavlinkAutopilot(_config(fake.url, message="VISION_POSITION_ESTIMATE")) as ap:
        T = make_T(euler_to_matrix(0.0, 0.0, 0.3), [1.0, 2.0, 0.5])
        ap.send_vision_pose(PoseEstimate(2.0, T, 1.0))
        _wait(lambda: len(fake.vpe) == 1, 3.0, "VISION_POSITION_ESTIMATE")
    v = fake.vpe[0]
    assert (v.x, v.y, v.z) == pytest.approx((2.0 + 0.1 * math.sin(0.3), 1.0 + 0.1 * math.cos(0.3), -0.5 + 0.02))
    assert v.yaw == pytest.approx(math.pi / 2 - 0.3) and fake.odometry == []


def test_dropped_link_reconnects(fake: FakeArduPilot, ap: MavlinkAutopilot) -> None:
    ap.set_mode("GUIDED")
    fake.drop_link(down_s=1.0)  # a reboot drops the TCP link
    _wait(lambda: not ap.link_up, 3.0, "link loss")
    _wait(lambda: ap.link_up, 5.0, "reconnection")
    assert ap.stats.link_losses == 1 and ap.stats.reconnects >= 1
    ap.set_mode("LOITER")  # commands work again
    assert ap.mode_name == "LOITER"
    assert "link_lost" in [e.kind for e in ap.state().events]


def test_udp_link_and_rangefinder_through_distance_sensor() -> None:
    fake = FakeArduPilot("udp")
    try:
        with MavlinkAutopilot(_config(fake.url), clock=lambda: 100.0 + time.monotonic()) as ap:
            ap.set_mode("GUIDED")
            _wait(lambda: len(ap.drain_ranges()) > 0 or False, 3.0, "DISTANCE_SENSOR")
            time.sleep(0.2)
            ranges = ap.drain_ranges()
            assert ranges and all(r.range_m == pytest.approx(0.05) for r in ranges)
            assert all(r.t > 100.0 for r in ranges)
    finally:
        fake.close()


def test_signed_link_accepts_only_signed_commands(tmp_path: Path) -> None:
    key_file = tmp_path / "mavlink.key"
    key_file.write_text("a ground station of our own\n")
    key = load_signing_key(key_file)
    fake = FakeArduPilot("tcp", signing_key=key)
    try:
        with MavlinkAutopilot(_config(fake.url, signing_key_path=key_file)) as ap:
            ap.set_mode("GUIDED")
            assert fake.mode == GUIDED
        assert fake.mav.signing.goodsig_count > 0
        with MavlinkAutopilot(_config(fake.url, command_timeout_s=0.5)) as stranger:  # no key
            with pytest.raises(AutopilotError, match="no COMMAND_ACK"):
                stranger.set_mode("LAND")
        assert fake.mode == GUIDED and fake.mav.signing.reject_count > 0
    finally:
        fake.close()


def test_autopilot_setup_applies_and_verifies(fake: FakeArduPilot) -> None:
    from typer.testing import CliRunner

    from skyscout.cli import app

    res = CliRunner().invoke(app, ["autopilot-setup", "--connect", fake.url, "--json"])
    assert res.exit_code == 0, res.output
    import json

    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert not out["applied"] and fake.params["EK3_SRC1_POSXY"] == 3.0
    rows = {r["name"]: r for r in out["parameters"]}
    assert rows["EK3_SRC1_POSXY"]["current"] == 3.0 and rows["EK3_SRC1_POSXY"]["change"]
    res = CliRunner().invoke(app, ["autopilot-setup", "--connect", fake.url, "--apply", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["applied"] and out["reboot_required"] and "EK3_SRC1_POSXY" in out["changed"]
    rows = {r["name"]: r for r in out["parameters"]}
    assert rows["EK3_SRC1_POSXY"]["previous"] == 3.0 and rows["EK3_SRC1_POSXY"]["current"] == 6.0
    assert fake.params["EK3_SRC1_POSXY"] == 6.0 and fake.params["GPS1_TYPE"] == 0.0
    assert fake.params["VISO_POS_X"] == pytest.approx(0.10) and fake.params["VISO_TYPE"] == 1.0


def test_nobody_there_is_an_actionable_autopilot_error() -> None:
    with socket.socket() as s:  # a free port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(AutopilotError, match="no HEARTBEAT.*SERIALn_PROTOCOL"):
        MavlinkAutopilot(_config(f"tcp:127.0.0.1:{port}", connect_timeout_s=0.5))
