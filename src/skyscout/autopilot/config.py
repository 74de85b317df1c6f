"""Configuration of the flight controllers: the simulated one (``autopilot.*``) and the MAVLink link to a real
one (``hardware.mavlink.*``). Free of heavy imports: pymavlink is imported by the modules that use it."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from skyscout.configbase import ConfigBlock as _Block


class AutopilotConfig(_Block):
    """The simulated flight controller (ArduPilot Copter on external navigation)."""

    max_speed_m_s: float = Field(0.5, gt=0, le=10)  # WPNAV_SPEED-like horizontal limit
    max_climb_m_s: float = Field(0.5, gt=0, le=5)
    max_yaw_rate_deg_s: float = Field(45.0, gt=0, le=360)
    # land after this long without vision (ArduPilot's EKF falls back and lands after ~7 s; 3 s here, so
    # a mission can hold through a short odometry loss and continue, mission.max_lost_s = 2 s)
    vision_timeout_s: float = Field(3.0, gt=0, le=30)
    takeoff_speed_m_s: float = Field(0.5, gt=0, le=5)
    land_speed_m_s: float = Field(0.4, gt=0, le=5)
    waypoint_radius_m: float = Field(0.1, gt=0)
    pos_gain: float = Field(1.0, gt=0)
    vel_gain: float = Field(2.5, gt=0)
    vel_integral_gain: float = Field(0.8, ge=0)
    att_gain: float = Field(6.0, gt=0)  # rad/s per rad
    rate_gain: float = Field(18.0, gt=0)  # 1/s
    max_tilt_deg: float = Field(25.0, gt=1, le=60)
    vision_noise_m: float = Field(0.01, gt=0)


class MavlinkConfig(_Block):
    """The MAVLink link to the flight controller (``hardware.mavlink.*``), ArduPilot Copter semantics.

    ``connection`` is a pymavlink connection string: ``udpin:HOST:PORT`` (listen), ``udpout:HOST:PORT``,
    ``tcp:HOST:PORT`` (connect), ``tcpin:HOST:PORT`` (listen), or a serial device ``/dev/ttyACM0`` (baud from
    ``baud``). Listening on all interfaces (0.0.0.0, ::) is refused unless ``allow_all_interfaces``.
    """

    connection: str = "tcp:127.0.0.1:5760"  # ArduPilot SITL's first serial port
    baud: int = Field(921600, gt=0)
    source_system: int = Field(1, ge=1, le=255)  # our system id: the vehicle's (MAVLink companion convention)
    source_component: int = Field(197, ge=1, le=255)  # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
    target_system: int = Field(1, ge=1, le=255)
    target_component: int = Field(1, ge=0, le=255)  # MAV_COMP_ID_AUTOPILOT1
    message: Literal["ODOMETRY", "VISION_POSITION_ESTIMATE"] = "ODOMETRY"
    rate_hz: float = Field(40.0, ge=30.0, le=200.0)  # >= 30 Hz external navigation, with margin for jitter
    heartbeat_hz: float = Field(1.0, gt=0.0, le=10.0)
    link_timeout_s: float = Field(3.0, gt=0.0)  # no HEARTBEAT for this long: the link is down, reconnect
    reconnect_interval_s: float = Field(1.0, gt=0.0)
    connect_timeout_s: float = Field(10.0, gt=0.0)  # first HEARTBEAT
    command_timeout_s: float = Field(3.0, gt=0.0)  # COMMAND_ACK, mode change, PARAM_VALUE
    ready_timeout_s: float = Field(60.0, gt=0.0)  # EKF flags + pre-arm (ArduPilot: ~17 s after the EKF)
    origin_timeout_s: float = Field(10.0, gt=0.0)  # GPS_GLOBAL_ORIGIN after REQUEST_MESSAGE / SET_GPS_GLOBAL_ORIGIN
    # a requested telemetry message (SYS_STATUS, EKF_STATUS_REPORT, ...) silent this long is requested again
    telemetry_timeout_s: float = Field(2.0, gt=0.0)
    statustext_repeat_s: float = Field(60.0, ge=0.0)  # the same STATUSTEXT within this: counted, not logged again
    land_timeout_s: float = Field(60.0, gt=0.0)
    vision_loss_s: float = Field(0.5, gt=0.0)  # no pose sent for this long while armed: vision lost (logged)
    # EKF origin (any fixed point will do indoors; ArduPilot needs one to arm: "AHRS: waiting for home")
    origin_lat_deg: float = Field(51.4779, ge=-90.0, le=90.0)
    origin_lon_deg: float = Field(-0.0015, ge=-180.0, le=180.0)
    origin_alt_m: float = 0.0
    signing_key_path: Path | None = None  # 32-byte key (or a passphrase, SHA-256 hashed); None: no signing
    allow_unsigned: bool = False  # with a key: accept unsigned incoming messages too
    allow_all_interfaces: bool = False
    # EK3_SRC1_POSZ: the barometer by default, a height source that survives a vision loss (docs/hardware.md);
    # "external_nav" leaves the EKF without height when the poses stop (a measured fly-away on ArduPilot SITL)
    position_source_z: Literal["baro", "rangefinder", "external_nav"] = "baro"
    waypoint_radius_m: float = Field(0.15, gt=0.0)
