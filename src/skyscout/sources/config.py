"""Configuration of the live sensors and the replay topics (``hardware.uart``, ``hardware.realsense``,
``hardware.replay``). Free of heavy imports: pyserial, pyrealsense2 and rosbags are imported by the modules
that use them."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from skyscout.configbase import ConfigBlock as _Block

_Topic = Annotated[str, Field(pattern=r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")]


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
