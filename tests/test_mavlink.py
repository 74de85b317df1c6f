"""MavlinkAutopilot against a fake ArduPilot (``ardupilot_fake``) over real loopback TCP and UDP sockets.

The fake behaves as real ArduCopter SITL was observed to (silent until streams are requested, the origin
echoed only when it is set, EKF flags after seconds of poses, pre-arm later still, failsafe LAND after vision
stops, a height that survives a vision loss only with a baro or rangefinder height source); its delays are
short here so the tests are fast.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from skyscout.autopilot.base import Autopilot, FlightMode
from skyscout.autopilot.config import MavlinkConfig
from skyscout.autopilot.mavlink import (
    MavlinkAutopilot,
    check_connection_string,
    external_nav_of,
    load_signing_key,
    range_from_distance_sensor,
)
from skyscout.autopilot.mavlink_frames import (
    T_enu_flu_of,
    T_ned_frd_of,
    pose_enu_to_ned,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from skyscout.autopilot.params import ardupilot_parameters, parameter_table
from skyscout.errors import AutopilotError, ConfigError
from skyscout.geometry import euler_to_matrix, make_T
from skyscout.messages import PoseEstimate, RangeStatus

from ardupilot_fake import GUIDED, FakeArduPilot, m
from ardupilot_fake import wait_for as _wait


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


CAMERA_M = (0.10, 0.0, -0.02)  # the camera mount of these tests (rig.camera), body FLU


def _config(url: str, **kw) -> MavlinkConfig:
    base = dict(connection=url, heartbeat_hz=5.0, link_timeout_s=0.6, reconnect_interval_s=0.2, connect_timeout_s=5,
                command_timeout_s=2.0, ready_timeout_s=5.0, origin_timeout_s=3.0, land_timeout_s=10.0,
                vision_loss_s=0.3)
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
    a = MavlinkAutopilot(_config(fake.url), camera_position_m=CAMERA_M)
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
    assert odo["EK3_SRC1_POSZ"].value == 1  # the barometer: a height source that survives a vision loss
    assert odo["FS_EKF_ACTION"].value == 1  # the EKF failsafe lands
    ez = {p.name: p.value for p in ardupilot_parameters("ODOMETRY", (0, 0, 0), "external_nav")}
    assert ez["EK3_SRC1_POSZ"] == 6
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
        _airborne(ap, 0.8)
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
    with MavlinkAutopilot(_config(fake.url, message="VISION_POSITION_ESTIMATE"), camera_position_m=CAMERA_M) as ap:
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
        with MavlinkAutopilot(_config(fake.url), clock=lambda: 100.0 + time.monotonic(),
                              camera_position_m=CAMERA_M) as ap:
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
        with MavlinkAutopilot(_config(fake.url, signing_key_path=key_file), camera_position_m=CAMERA_M) as ap:
            ap.set_mode("GUIDED")
            assert fake.mode == GUIDED
        assert fake.mav.signing.goodsig_count > 0
        with MavlinkAutopilot(_config(fake.url, command_timeout_s=0.5),
                              camera_position_m=CAMERA_M) as stranger:  # no key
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
        MavlinkAutopilot(_config(f"tcp:127.0.0.1:{port}", connect_timeout_s=0.5), camera_position_m=CAMERA_M)


# --- ArduPilot as it really behaves (observed on ArduCopter SITL) ------------------------------------------


def test_a_silent_vehicle_streams_telemetry_once_skyscout_asks(fake: FakeArduPilot) -> None:
    assert fake.intervals == {}  # SRn_* = 0: nothing but HEARTBEAT until asked
    with MavlinkAutopilot(_config(fake.url), camera_position_m=CAMERA_M) as ap:
        _wait(lambda: not ap.telemetry_missing(), 3.0, "the requested telemetry")
        assert set(fake.intervals) >= {"SYS_STATUS", "EKF_STATUS_REPORT", "LOCAL_POSITION_NED", "ATTITUDE"}
        assert fake.intervals["LOCAL_POSITION_NED"] == pytest.approx(1 / 20.0)
        assert "REQUEST_DATA_STREAM" not in fake.received_types  # SET_MESSAGE_INTERVAL was enough
        assert ap.stats.telemetry_requests == 1


def test_older_firmware_gets_its_streams_through_request_data_stream() -> None:
    fake = FakeArduPilot("tcp", refuse_message_interval=True)
    try:
        with MavlinkAutopilot(_config(fake.url, telemetry_timeout_s=0.3), camera_position_m=CAMERA_M) as ap:
            _wait(lambda: not ap.telemetry_missing(), 3.0, "telemetry through REQUEST_DATA_STREAM")
            assert "REQUEST_DATA_STREAM" in fake.received_types
    finally:
        fake.close()


def test_readiness_names_missing_telemetry_as_the_cause_not_the_ekf() -> None:
    fake = FakeArduPilot("tcp", mute=True)  # heartbeats, but it ignores every request
    try:
        with MavlinkAutopilot(_config(fake.url, telemetry_timeout_s=0.2), camera_position_m=CAMERA_M) as ap:
            _wait(lambda: ap.stats.telemetry_requests >= 2, 3.0, "a second round of requests")
            r = ap.readiness()
            assert not r.ready and "no telemetry" in r.reason and "EKF_STATUS_REPORT" in r.reason
            assert "SYS_STATUS" in r.reason and "REQUEST_DATA_STREAM" in r.reason
            with pytest.raises(AutopilotError, match="not ready to arm.*no telemetry"):
                ap.wait_ready(timeout_s=0.3)
    finally:
        fake.close()


def test_a_second_session_on_the_same_boot_accepts_the_origin_already_set(fake: FakeArduPilot) -> None:
    with MavlinkAutopilot(_config(fake.url), camera_position_m=CAMERA_M) as first:
        first.set_origin()
    assert fake.origin and fake.origin_sets == 1
    with MavlinkAutopilot(_config(fake.url, origin_lat_deg=10.0, origin_timeout_s=2.0),
                          camera_position_m=CAMERA_M) as second:
        second.set_origin()  # the fake ignores SET_GPS_GLOBAL_ORIGIN now; asking for the origin finds it
        assert second.readiness().origin and second.origin_llh[0] == pytest.approx(51.4779)
    assert fake.origin_sets == 1 and "COMMAND_LONG" in fake.received_types


def test_after_a_reboot_streams_and_origin_are_asked_for_again(fake: FakeArduPilot, ap: MavlinkAutopilot) -> None:
    cam = Camera(fake, ap)
    try:
        ap.prepare()
        assert ap.readiness().ready
        fake.reboot(down_s=0.8)  # drops the TCP link; the vehicle forgets its streams and its origin
        _wait(lambda: not ap.link_up, 3.0, "link loss")
        _wait(lambda: ap.link_up, 5.0, "reconnection")
        _wait(lambda: ap.readiness().ready, 5.0, "ready again without a new set_origin()")
        assert fake.origin and fake.origin_sets == 2 and "LOCAL_POSITION_NED" in fake.intervals
    finally:
        cam.close()


def _airborne(ap: MavlinkAutopilot, altitude_m: float = 1.0) -> None:
    """Origin, readiness, arm, take off and wait for the altitude (a Camera must be sending)."""
    ap.prepare()
    ap.arm()
    ap.takeoff(altitude_m)
    _wait(ap.at_target, 5.0, "take-off")


def _hover_then_lose_vision(fake: FakeArduPilot, ap: MavlinkAutopilot, cam: Camera) -> None:
    _airborne(ap)
    fake.reset_peak()
    cam.running.clear()  # the camera (or the whole companion's SLAM) stops


def test_vision_loss_in_hover_lands_without_climbing_on_the_default_height_source(fake: FakeArduPilot) -> None:
    for p in ardupilot_parameters("ODOMETRY", (0.10, 0.0, -0.02)):  # what autopilot-setup --apply writes
        fake.params[p.name] = p.value
    with MavlinkAutopilot(_config(fake.url), camera_position_m=CAMERA_M) as ap:
        cam = Camera(fake, ap)
        try:
            _hover_then_lose_vision(fake, ap, cam)
            _wait(lambda: not ap.armed, 8.0, "the failsafe landing")
        finally:
            cam.close()
        assert fake.peak_altitude_m <= 1.0 + 0.5 and fake.true_ned[2] == 0.0
        assert ap.stats.ekf_failsafes == 1 and ap.stats.vision_losses == 1
        assert np.linalg.norm(fake.true_ned[:2]) > 0.1  # it drifted while landing, as ArduPilot does


def test_vision_as_the_only_height_source_climbs_away_after_a_vision_loss(fake: FakeArduPilot) -> None:
    """The hazard that made the barometer the default (seen on SITL): EK3_SRC1_POSZ=6 loses its height
    reference with the poses, and LAND climbs. The fake reproduces it; skyscout warns when asked for it."""
    for p in ardupilot_parameters("ODOMETRY", (0.10, 0.0, -0.02), "external_nav"):
        fake.params[p.name] = p.value
    with MavlinkAutopilot(_config(fake.url), camera_position_m=CAMERA_M) as ap:
        cam = Camera(fake, ap)
        try:
            _hover_then_lose_vision(fake, ap, cam)
            time.sleep(4.0)
            assert fake.mode == 9 and ap.armed  # LAND, and still in the air
            assert fake.peak_altitude_m > 1.5
        finally:
            cam.close()
            with fake.lock:
                fake.armed = False


def test_targets_are_shifted_by_the_baro_drift_so_the_vehicle_flies_at_skyscouts_height(fake: FakeArduPilot,
                                                                                       ap: MavlinkAutopilot) -> None:
    fake.params.update(EK3_SRC1_POSZ=1.0)
    fake.baro_offset_m = 0.3  # the EKF's (baro) height reads 0.3 m low
    cam = Camera(fake, ap)
    try:
        _airborne(ap)
        ap.goto(np.array([0.5, 0.0, 1.2]), 0.0)
        _wait(lambda: ap.at_target(0.03), 5.0, "the target")
        assert ap.height_offset_m() == pytest.approx(-0.3, abs=0.02)
        assert -fake.true_ned[2] == pytest.approx(1.2, abs=0.05)  # the true height, not 1.2 on the baro
    finally:
        cam.close()


def test_takeoff_ends_in_guided_once_the_altitude_is_reached(fake: FakeArduPilot, ap: MavlinkAutopilot) -> None:
    cam = Camera(fake, ap)
    try:
        ap.prepare()
        ap.arm()
        ap.takeoff(0.8)
        assert ap.state().mode == FlightMode.TAKEOFF
        _wait(lambda: ap.state().mode == FlightMode.GUIDED, 5.0, "GUIDED after the climb")
        assert -fake.true_ned[2] == pytest.approx(0.8, abs=0.15)
    finally:
        cam.close()


def test_repeated_statustexts_are_logged_once_and_counted(fake: FakeArduPilot) -> None:
    fake.field_elevation_period_s = 0.05  # ArduPilot: "Field Elevation Set: 0m" once a second at altitude 0
    with MavlinkAutopilot(_config(fake.url, statustext_repeat_s=60.0), camera_position_m=CAMERA_M) as ap:
        ap.set_origin()
        _wait(lambda: ap.stats.statustexts >= 10, 3.0, "ten texts")
        texts = [e.detail for e in ap.event_log if e.kind == "statustext"]
    assert texts.count("Field Elevation Set: 0m") == 1
    assert ap.stats.statustexts_repeated >= 9


def test_autopilot_setup_refuses_a_rangefinder_height_without_a_rangefinder(fake: FakeArduPilot) -> None:
    from skyscout.autopilot.mavlink_setup import run_autopilot_setup

    with pytest.raises(AutopilotError, match="RNGFND1_TYPE"):
        run_autopilot_setup(_config(fake.url, position_source_z="rangefinder"), camera_position_m=CAMERA_M, apply=True)
    out = run_autopilot_setup(_config(fake.url, position_source_z="external_nav"), camera_position_m=CAMERA_M)
    assert out["warnings"] and "no height reference" in out["warnings"][0]
    assert json.dumps(out)


def test_autopilot_setup_writes_gps_type_on_firmware_before_4_6(fake: FakeArduPilot) -> None:
    """ArduCopter 4.5 (seen on SITL 4.5.4) has GPS_TYPE, not GPS1_TYPE: the older name is used."""
    from skyscout.autopilot.mavlink_setup import run_autopilot_setup

    fake.params["GPS_TYPE"] = fake.params.pop("GPS1_TYPE")
    out = run_autopilot_setup(_config(fake.url), camera_position_m=CAMERA_M, apply=True)
    rows = {r["name"]: r for r in out["parameters"]}
    assert rows["GPS1_TYPE"]["name_on_vehicle"] == "GPS_TYPE" and rows["GPS1_TYPE"]["current"] == 0.0
    assert fake.params["GPS_TYPE"] == 0.0 and "GPS1_TYPE" not in fake.params and "GPS1_TYPE" in out["changed"]
