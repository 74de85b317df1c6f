"""MuJoCo as ArduPilot SITL's physics: the JSON interface (SITL ``--model JSON``), skyscout's side.

SITL sends one servo packet per physics frame by UDP (little-endian ``uint16 magic, uint16 frame_rate,
uint32 frame_count, uint16 pwm[16]``; magic 18458, or 29569 with 32 channels under SERVO_32_ENABLE) and waits
for the reply: one compact JSON object per datagram, framed by newlines, with the physics time, the IMU (body
FRD), position and velocity (NED from home) and the attitude quaternion (FRD -> NED, w first), optionally
``rng_1``. SITL's parser is a substring search plus ``sscanf``: ``"gyro":[`` works, ``"gyro": [`` does not, so
the reply is written without spaces. A frame whose count does not advance is SITL resending after a lost
reply (answer it again, no physics step); a count that goes back is a restarted SITL.

Motors: SITL runs the quad with FRAME_CLASS 1, FRAME_TYPE 18 (BF_X_REV, X frame with reversed motors), which
is the simulator's rotor layout and spin: outputs 1-4 are back-right (CCW), front-right (CW), back-left (CW),
front-left (CCW) = the simulator's rotors 3, 0, 1, 2 (``sim/vehicle.py``: ROTOR_XY_SIGNS, ROTOR_SPIN). Thrust
per motor is ``max_thrust * ((1 - e) a + e a^2)`` with ``a = (pwm - 1000) / 1000`` and ``e = MOT_THST_EXPO``,
the curve ArduPilot's thrust linearisation inverts (the package's parameter file sets e and the PWM range).
"""

from __future__ import annotations

import logging
import math
import socket
import struct
from dataclasses import dataclass

import numpy as np

from skyscout.errors import AutopilotError

log = logging.getLogger(__name__)

MAGIC_16 = 18458
MAGIC_32 = 29569
#: SITL output channel i (0-based) drives simulator rotor ARDUPILOT_TO_SIM_ROTOR[i] (FRAME_TYPE 18, BF_X_REV)
ARDUPILOT_TO_SIM_ROTOR = (3, 0, 1, 2)
PWM_MIN_US, PWM_MAX_US = 1000, 2000


@dataclass(frozen=True)
class ServoFrame:
    """One SITL output frame: its rate (SIM_RATE_HZ), its count since SITL started, the PWM outputs (us)."""

    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]  # 16 or 32 channels


def parse_servo_packet(data: bytes) -> ServoFrame:
    """A SITL servo datagram -> ``ServoFrame``; AutopilotError for a wrong magic or length."""
    if len(data) < 8:
        raise AutopilotError(f"SITL servo packet of {len(data)} bytes: too short")
    magic, rate, count = struct.unpack_from("<HHI", data)
    n = {MAGIC_16: 16, MAGIC_32: 32}.get(magic)
    if n is None:
        raise AutopilotError(f"SITL servo packet with magic {magic}: expected {MAGIC_16} or {MAGIC_32}")
    if len(data) != 8 + 2 * n:
        raise AutopilotError(f"SITL servo packet with magic {magic} of {len(data)} bytes: expected {8 + 2 * n}")
    return ServoFrame(rate, count, struct.unpack_from(f"<{n}H", data, 8))


def servo_packet(frame: ServoFrame) -> bytes:
    """The datagram SITL sends for ``frame`` (for tests and fakes; the inverse of ``parse_servo_packet``)."""
    n = len(frame.pwm_us)
    magic = {16: MAGIC_16, 32: MAGIC_32}[n]
    return struct.pack(f"<HHI{n}H", magic, frame.frame_rate_hz, frame.frame_count, *frame.pwm_us)


def motor_thrusts_n(pwm_us: tuple[int, ...], max_thrust_n: float, thrust_expo: float) -> np.ndarray:
    """(4,) thrust per simulator rotor (N) from SITL's first four PWM outputs; 0 below PWM_MIN (disarmed)."""
    out = np.zeros(4)
    span = PWM_MAX_US - PWM_MIN_US
    for k, rotor in enumerate(ARDUPILOT_TO_SIM_ROTOR):
        a = min(1.0, max(0.0, (pwm_us[k] - PWM_MIN_US) / span))
        out[rotor] = max_thrust_n * ((1.0 - thrust_expo) * a + thrust_expo * a * a)
    return out


_H = math.sqrt(0.5)


def physics_state(t: float, pos_enu_m: np.ndarray, quat_wxyz_enu_flu: np.ndarray, vel_enu_m_s: np.ndarray,
                  gyro_flu_rad_s: np.ndarray, accel_flu_m_s2: np.ndarray, home_enu_m: np.ndarray,
                  range_m: float | None = None) -> bytes:
    """The JSON reply for one physics frame from the simulator's raw state: position (3,) ENU relative to
    ``home_enu_m`` (3,), attitude quaternion (w, x, y, z) of FLU in ENU, velocity (3,) ENU, the IMU's rates and
    specific force (3,) body FLU, ``range_m`` as ``rng_1``; sent NED / FRD. Compact (no spaces) and framed by
    newlines, as SITL's parser needs. Quaternion products instead of matrices: SITL asks 1200 times a second
    (tests/test_sitl_json.py checks it against the matrix conversions of ``mavlink_frames``)."""
    w, x, y, z = (float(v) for v in quat_wxyz_enu_flu)
    # q_NED_ENU (180 deg about (1, 1, 0) / sqrt 2) * q * q_FLU_FRD (180 deg about x)
    a = (0.0, _H, _H, 0.0)
    qw = a[0] * w - a[1] * x - a[2] * y - a[3] * z
    qx = a[0] * x + a[1] * w + a[2] * z - a[3] * y
    qy = a[0] * y - a[1] * z + a[2] * w + a[3] * x
    qz = a[0] * z + a[1] * y - a[2] * x + a[3] * w
    qw, qx, qy, qz = -qx, qw, qz, -qy  # (qw, qx, qy, qz) * (0, 1, 0, 0)
    px, py, pz = (float(pos_enu_m[i] - home_enu_m[i]) for i in range(3))
    g, f, v = gyro_flu_rad_s, accel_flu_m_s2, vel_enu_m_s
    text = ('\n{"timestamp":%.6f,"imu":{"gyro":[%.7g,%.7g,%.7g],"accel_body":[%.7g,%.7g,%.7g]},'
            '"position":[%.7g,%.7g,%.7g],"velocity":[%.7g,%.7g,%.7g],"quaternion":[%.7g,%.7g,%.7g,%.7g]'
            % (t, g[0], -g[1], -g[2], f[0], -f[1], -f[2], py, px, -pz, v[1], v[0], -v[2], qw, qx, qy, qz))
    if range_m is not None and math.isfinite(range_m):
        text += ',"rng_1":%.4f' % range_m
    return (text + "}\n").encode()


class JsonPhysicsServer:
    """The UDP end SITL talks to: ``receive`` the next new servo frame, ``reply`` with the physics state.

    Bound to loopback (``address``, ``port``: SITL's ``--sim-address``/``--sim-port-out``). Lock-step: SITL sends
    frame n+1 only after the reply to frame n. A resent frame (same count, after SITL waited about 1 s) gets the
    last reply again; a count that goes back is counted as a SITL restart."""

    def __init__(self, address: str = "127.0.0.1", port: int = 9002) -> None:
        if address not in ("127.0.0.1", "::1", "localhost"):
            raise AutopilotError(f"the SITL physics link binds loopback only, not {address}")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((address, port))
        self.port = self.sock.getsockname()[1]
        self._peer: tuple[str, int] | None = None
        self._last_count: int | None = None
        self._last_reply: bytes | None = None
        self.frames = 0
        self.resent = 0
        self.restarts = 0

    def receive(self, timeout_s: float) -> ServoFrame | None:
        """The next servo frame that needs a physics step (None when none arrived within ``timeout_s``)."""
        self.sock.settimeout(timeout_s)
        while True:
            try:
                data, peer = self.sock.recvfrom(256)
            except TimeoutError:
                return None
            frame = parse_servo_packet(data)
            self._peer = peer
            if self._last_count is not None and frame.frame_count == self._last_count:
                self.resent += 1  # SITL resends when a reply was lost: the same answer, no new step
                if self._last_reply is not None:
                    self.sock.sendto(self._last_reply, peer)
                continue
            if self._last_count is not None and frame.frame_count < self._last_count:
                self.restarts += 1
                log.warning("SITL restarted (frame %d after %d)", frame.frame_count, self._last_count)
            self._last_count = frame.frame_count
            self.frames += 1
            return frame

    def reply(self, payload: bytes) -> None:
        """Answer the last frame received."""
        if self._peer is None:
            raise AutopilotError("no SITL frame to answer yet")
        self._last_reply = payload
        self.sock.sendto(payload, self._peer)

    def close(self) -> None:
        self.sock.close()
