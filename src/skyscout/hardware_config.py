"""Configuration of the hardware path: MAVLink link, live sensors, replay topics.

Kept free of heavy imports (config.py imports it): pymavlink, pyserial and rosbags are imported by the
modules that use these blocks, never here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from skyscout.configbase import ConfigBlock as _Block

_Topic = Annotated[str, Field(pattern=r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")]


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
    # where the pose sent refers to: the camera, in the body FLU frame (VISO_POS_X/Y/Z are its FRD form)
    sensor_offset_m: tuple[float, float, float] = (0.10, 0.0, 0.0)
    signing_key_path: Path | None = None  # 32-byte key (or a passphrase, SHA-256 hashed); None: no signing
    allow_unsigned: bool = False  # with a key: accept unsigned incoming messages too
    allow_all_interfaces: bool = False
    # EK3_SRC1_POSZ: the barometer by default, a height source that survives a vision loss (docs/hardware.md);
    # "external_nav" leaves the EKF without height when the poses stop (a measured fly-away on ArduPilot SITL)
    position_source_z: Literal["baro", "rangefinder", "external_nav"] = "baro"
    waypoint_radius_m: float = Field(0.15, gt=0.0)


class UartConfig(_Block):
    """The microcontroller (ESP32-like) streaming rangefinder and IMU frames (``hardware.uart.*``)."""

    port: str = "/dev/ttyUSB0"
    baud: int = Field(921600, gt=0)
    read_timeout_s: float = Field(0.02, gt=0.0)


class RealsenseConfig(_Block):
    """The RealSense camera (D435/D435i) through pyrealsense2 (``hardware.realsense.*``)."""

    width: int = Field(640, gt=0)
    height: int = Field(480, gt=0)
    fps: int = Field(30, gt=0, le=90)
    serial: str | None = None  # None: the first device
    frame_timeout_s: float = Field(5.0, gt=0.0)


class ReplayTopicsConfig(_Block):
    """Topic names of a replayed bag (``hardware.replay.*``); the defaults are those ``--record`` writes."""

    color_image: _Topic = "/camera/color/image_raw"
    depth_image: _Topic = "/camera/depth/image_raw"
    camera_info: _Topic = "/camera/color/camera_info"
    rangefinder: _Topic = "/rangefinder/range"
    imu: _Topic = "/imu/data"
    tf: _Topic = "/tf"
    groundtruth_odom: _Topic = "/groundtruth/odom"


class FlyLiveConfig(_Block):
    """``skyscout fly``: the live runner (``hardware.fly.*``)."""

    rangefinder: Literal["uart", "autopilot", "none"] = "uart"  # where the live range comes from
    hover_s: float = Field(10.0, ge=0.0)  # --mission hover: hold this long at the take-off altitude
    replay_speed: float = Field(1.0, gt=0.0, le=20.0)  # replay:BAG sources are paced at this x real time
    # the fused state is sent at hardware.mavlink.rate_hz carried forward to the present; older than this
    # (the stack has fallen behind its sensors) it is stale and not sent
    max_pose_age_s: float = Field(0.25, gt=0.0, le=2.0)
    mission_rate_hz: float = Field(20.0, gt=0.0, le=200.0)
    max_time_s: float = Field(900.0, gt=0.0)


class HardwareConfig(_Block):
    """The hardware path's settings (``hardware.*``)."""

    mavlink: MavlinkConfig = MavlinkConfig()
    uart: UartConfig = UartConfig()
    realsense: RealsenseConfig = RealsenseConfig()
    replay: ReplayTopicsConfig = ReplayTopicsConfig()
    fly: FlyLiveConfig = FlyLiveConfig()
