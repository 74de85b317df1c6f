"""ArduPilot SITL's JSON physics interface, against a fake of SITL's side (packets, parser, lock-step)."""

from __future__ import annotations

import json
import math
import re
import socket
import struct

import numpy as np
import pytest

from skyscout.autopilot.mavlink_frames import R_FLU_FRD, T_ned_frd_of, vector_enu_to_ned
from skyscout.autopilot.sitl_json import (
    ARDUPILOT_TO_SIM_ROTOR,
    MAGIC_16,
    MAGIC_32,
    JsonPhysicsServer,
    ServoFrame,
    motor_thrusts_n,
    parse_servo_packet,
    physics_state,
    servo_packet,
)
from skyscout.errors import AutopilotError
from skyscout.geometry import euler_to_matrix, make_T, matrix_to_quat_wxyz
from skyscout.sim.vehicle import ROTOR_SPIN, ROTOR_XY_SIGNS


def _sitl_parse(text: str) -> dict[str, list[float] | float]:
    """What SITL's SIM_JSON.cpp reads: ``strstr`` for the section, then for the key, skip ``key":``, then
    ``sscanf("[%f, %f, %f]")`` (a literal '[' right there: a space after the colon fails)."""
    out: dict[str, list[float] | float] = {}
    for section, key, n in (("", "timestamp", 0), ("imu", "gyro", 3), ("imu", "accel_body", 3),
                            ("", "position", 3), ("", "velocity", 3), ("", "quaternion", 4), ("", "rng_1", 0)):
        p = text.find(section) + len(section) + 1 if section else 0
        k = text.find(key, p)
        if k < 0:
            continue
        rest = text[k + len(key) + 2:]
        if n == 0:
            out[key] = float(re.match(r"[-+0-9.eE]+", rest).group(0))  # type: ignore[union-attr]
            continue
        assert rest.startswith("["), f"{key}: SITL's sscanf needs '[' right after the colon: {rest[:12]!r}"
        out[key] = [float(v) for v in rest[1:rest.index("]")].split(",")]
        assert len(out[key]) == n  # type: ignore[arg-type]
    return out


def test_servo_packets_of_both_magics_roundtrip_and_bad_ones_are_refused() -> None:
    for n, magic in ((16, MAGIC_16), (32, MAGIC_32)):
        frame = ServoFrame(600, 12345, tuple(range(1000, 1000 + n)))
        data = servo_packet(frame)
        assert len(data) == 8 + 2 * n and struct.unpack_from("<H", data)[0] == magic
        assert parse_servo_packet(data) == frame
    good = servo_packet(ServoFrame(400, 1, (1500,) * 16))
    for bad, why in ((b"\x00" * 4, "too short"), (struct.pack("<HHI", 1234, 400, 1) + good[8:], "magic 1234"),
                     (good[:-2], "expected 40")):
        with pytest.raises(AutopilotError, match=why):
            parse_servo_packet(bad)


def test_the_reply_is_compact_json_that_sitls_parser_reads_in_ned_and_frd() -> None:
    # ENU (1, 2, 3) facing north (ENU yaw 90 deg), climbing 0.5 m/s, turning left 0.1 rad/s, at rest otherwise
    T = make_T(euler_to_matrix(0.0, 0.0, math.pi / 2), np.array([1.0, 2.0, 3.0]))
    payload = physics_state(12.5, T[:3, 3], matrix_to_quat_wxyz(T[:3, :3]), np.array([0.0, 0.0, 0.5]),
                            np.array([0.0, 0.0, 0.1]), np.array([0.0, 0.0, 9.81]), np.array([0.5, 0.5, 0.0]),
                            range_m=2.9)
    text = payload.decode()
    assert text.startswith("\n") and text.endswith("\n") and " " not in text
    json.loads(text)  # valid JSON too
    got = _sitl_parse(text.strip())
    assert got["timestamp"] == 12.5 and got["rng_1"] == 2.9
    np.testing.assert_allclose(got["position"], [1.5, 0.5, -3.0])  # north = y - 0.5, east = x - 0.5, down
    np.testing.assert_allclose(got["velocity"], [0.0, 0.0, -0.5])
    np.testing.assert_allclose(got["gyro"], [0.0, 0.0, -0.1])
    np.testing.assert_allclose(got["accel_body"], [0.0, 0.0, -9.81])  # at rest: (0, 0, -g) in FRD
    np.testing.assert_allclose(np.abs(got["quaternion"]), [1.0, 0.0, 0.0, 0.0], atol=1e-6)  # NED yaw 0: north


def test_sitl_outputs_drive_the_rotors_of_arducopters_bf_x_rev_frame() -> None:
    """FRAME_TYPE 18: output 1 back-right CCW, 2 front-right CW, 3 back-left CW, 4 front-left CCW."""
    want = [((-1, -1), -1.0), ((1, -1), 1.0), ((-1, 1), 1.0), ((1, 1), -1.0)]  # (x, y) signs FLU, spin
    for out, (xy, spin) in enumerate(want):
        rotor = ARDUPILOT_TO_SIM_ROTOR[out]
        assert tuple(ROTOR_XY_SIGNS[rotor]) == xy and ROTOR_SPIN[rotor] == spin  # +1: a CW prop
        pwm = [1000] * 16
        pwm[out] = 2000
        thrust = motor_thrusts_n(tuple(pwm), 9.0, 0.0)
        assert thrust[rotor] == 9.0 and thrust.sum() == 9.0
    np.testing.assert_allclose(motor_thrusts_n((1500,) * 16, 8.0, 0.5), [3.0] * 4)  # 8 (0.5 * 0.5 + 0.5 * 0.25)
    np.testing.assert_allclose(motor_thrusts_n((900,) * 4 + (0,) * 12, 8.0, 0.5), [0.0] * 4)  # below PWM_MIN


def _matrix_state(t: float, T_world_body: np.ndarray, velocity_enu_m_s: np.ndarray, gyro_flu_rad_s: np.ndarray,
                  accel_flu_m_s2: np.ndarray, home_enu_m: np.ndarray, range_m: float | None = None) -> bytes:
    """The reply built with the matrix conversions of ``mavlink_frames`` (the reference ``physics_state`` is
    checked against): ``T_world_body`` (4, 4) ENU/FLU, velocity (3,) ENU, IMU (3,) body FLU."""
    T = T_ned_frd_of(T_world_body)
    q = matrix_to_quat_wxyz(T[:3, :3])
    state = {
        "timestamp": round(float(t), 6),
        "imu": {"gyro": _rounded(R_FLU_FRD @ gyro_flu_rad_s), "accel_body": _rounded(R_FLU_FRD @ accel_flu_m_s2)},
        "position": _rounded(vector_enu_to_ned(np.asarray(T_world_body[:3, 3]) - home_enu_m)),
        "velocity": _rounded(vector_enu_to_ned(velocity_enu_m_s)),
        "quaternion": _rounded(q),
    }
    if range_m is not None and math.isfinite(range_m):
        state["rng_1"] = round(float(range_m), 4)
    return ("\n" + json.dumps(state, separators=(",", ":")) + "\n").encode()


def _rounded(v: np.ndarray) -> list[float]:
    return [round(float(x), 7) for x in v]


def _rounded(v: np.ndarray) -> list[float]:
    return [round(float(x), 7) for x in v]


class _FakeSitl:
    """SITL's side of the link: sends frames from its own socket and reads the replies."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(2.0)
        self.port = port

    def send(self, count: int, n: int = 16) -> None:
        self.sock.sendto(servo_packet(ServoFrame(600, count, (1100,) * n)), ("127.0.0.1", self.port))

    def read(self) -> str:
        return self.sock.recvfrom(4096)[0].decode()


def test_lock_step_answers_each_frame_once_resends_a_lost_reply_and_counts_a_restart() -> None:
    server = JsonPhysicsServer(port=0)
    sitl = _FakeSitl(server.port)
    try:
        assert server.receive(0.05) is None  # nothing yet
        for count in range(3):
            sitl.send(count)
            frame = server.receive(1.0)
            assert frame is not None and frame.frame_count == count
            server.reply(f'\n{{"timestamp":{count}}}\n'.encode())
            assert sitl.read().strip() == f'{{"timestamp":{count}}}'
        sitl.send(2)  # the reply to frame 2 was "lost": SITL resends it without a new count
        sitl.send(3, n=32)
        frame = server.receive(1.0)
        assert frame is not None and frame.frame_count == 3 and len(frame.pwm_us) == 32
        assert sitl.read().strip() == '{"timestamp":2}'  # frame 2 answered again, no physics step for it
        assert server.frames == 4 and server.resent == 1
        sitl.send(0)  # SITL restarted
        frame = server.receive(1.0)
        assert frame is not None and frame.frame_count == 0 and server.restarts == 1
    finally:
        server.close()
        sitl.sock.close()


def test_the_physics_link_binds_loopback_only() -> None:
    with pytest.raises(AutopilotError, match="loopback"):
        JsonPhysicsServer("0.0.0.0", 0)


def test_the_reply_from_quaternion_products_equals_the_matrix_conversion() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        R = euler_to_matrix(*rng.uniform(-0.5, 0.5, 2), rng.uniform(-math.pi, math.pi))
        T = make_T(R, rng.uniform(-5, 5, 3))
        v, g, f, home = (rng.normal(size=3) for _ in range(4))
        slow = json.loads(_matrix_state(3.25, T, v, g, f, home, 1.5))
        fast = json.loads(physics_state(3.25, T[:3, 3], matrix_to_quat_wxyz(R), v, g, f, home, 1.5))
        assert " " not in physics_state(3.25, T[:3, 3], matrix_to_quat_wxyz(R), v, g, f, home, 1.5).decode()
        for key in ("position", "velocity"):
            np.testing.assert_allclose(fast[key], slow[key], atol=1e-5)
        for key in ("gyro", "accel_body"):
            np.testing.assert_allclose(fast["imu"][key], slow["imu"][key], atol=1e-5)
        q_fast, q_slow = np.array(fast["quaternion"]), np.array(slow["quaternion"])
        assert min(np.abs(q_fast - q_slow).max(), np.abs(q_fast + q_slow).max()) < 1e-5  # q and -q: one attitude
        assert fast["timestamp"] == slow["timestamp"] and fast["rng_1"] == slow["rng_1"]
