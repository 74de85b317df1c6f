"""ROS 2 bags (MCAP storage) of skyscout streams: record for Foxglove, read back for replay; ROS 1 bags read.

Uses ``rosbags`` (no ROS installation needed) with the ROS 2 Humble type store; a ``.bag`` file is read as a
ROS 1 bag with the ROS 1 Noetic type store (same topics and conversions; CameraInfo's ``K``/``D`` are ROS 1's
spelling of ``k``/``d``).

================  ======================================  ==============================
skyscout          ROS 2 message                           default topic (``BagTopics``)
================  ======================================  ==============================
``ImuSample``     ``sensor_msgs/msg/Imu``                 ``/imu/data``
``RangeSample``   ``sensor_msgs/msg/Range``               ``/rangefinder/range``
``RgbdFrame``     ``sensor_msgs/msg/Image`` rgb8          ``/camera/color/image_raw``
                  ``sensor_msgs/msg/Image`` 32FC1 metres  ``/camera/depth/image_raw``
                  ``sensor_msgs/msg/CameraInfo``          ``/camera/color/camera_info``
``GroundTruth``   ``tf2_msgs/msg/TFMessage``              ``/tf``
                  ``nav_msgs/msg/Odometry``               ``/groundtruth/odom``
================  ======================================  ==============================

Time: ``msg.t`` (float seconds) becomes the header stamp rounded to the nearest nanosecond, and the
same value is the bag's log time, so a written bag reads back in stamp order. Reading takes ``t``
from the header stamp (the capture time), never from the log time.

Conventions and their consequences on read:

* IMU: no orientation (``orientation_covariance[0] = -1``); zero covariances mean "unknown".
* Range: REP-117. ``NO_TARGET`` is written as ``+inf``; on read ``+inf`` is ``NO_TARGET`` and
  ``-inf`` (too close) or NaN (invalid) readings are skipped and counted as ``skipped_invalid``.
  ``sensor_msgs/Range`` holds float32: values read back as the shortest decimal that rounds to the
  stored float32, so short decimals (0.04, 1.25) come back exactly and others to float32 precision.
* Depth: REP-118 32FC1 metres, 0 = invalid (our convention; NaN/inf in foreign bags become 0).
  16UC1 (RealSense, millimetres) is converted to metres on read.
* Ground truth: the pose is ``T_world_body`` (frame ``world`` -> ``base_link_groundtruth``) on both
  ``/tf`` (for display) and the odometry topic. ``GroundTruth.velocity_m_s`` is taken to be in
  world ENU; the odometry twist holds it in the child (body) frame as ``nav_msgs/Odometry``
  specifies, and reading rotates it back. Reading uses the odometry topic only; ``/tf`` is ignored.

The metadata.yaml is rosbag2 format version 9 (``rosbags`` writes only 8 and 9), which an older
``ros2 bag`` may refuse; Foxglove opens the ``.mcap`` file by itself, and so does ``read_bag``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Annotated, Any, Final, Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from rosbags.interfaces import Connection
from rosbags.rosbag1 import Reader as Ros1Reader
from rosbags.rosbag1 import ReaderError as Ros1ReaderError
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

from skyscout.errors import InputError
from skyscout.geometry import make_T, matrix_to_quat_wxyz, quat_wxyz_to_matrix
from skyscout.messages import (
    CameraIntrinsics,
    GroundTruth,
    ImuSample,
    Message,
    RangeSample,
    RangeStatus,
    RgbdFrame,
)

logger = logging.getLogger(__name__)

TYPESTORE: Final = get_typestore(Stores.ROS2_HUMBLE)
TYPESTORE_ROS1: Final = get_typestore(Stores.ROS1_NOETIC)
RosMessage = Any
"""An instance of one of ``TYPESTORE``'s generated message classes (they have no static types)."""

FRAME_CAMERA: Final = "camera_color_optical_frame"
FRAME_RANGEFINDER: Final = "rangefinder_link"
FRAME_IMU: Final = "imu_link"
FRAME_WORLD: Final = "world"
FRAME_GROUNDTRUTH: Final = "base_link_groundtruth"
RANGEFINDER_FOV_RAD: Final = 0.47  # ST VL53L1X: 27 deg full field of view

PAIRING_WINDOW_S: Final = 1.0
"""Camera messages are dropped as unpaired once a camera stamp this much newer has been seen."""

_NS_PER_S: Final = 1_000_000_000
_MAX_STAMP_NS: Final = 2**31 * _NS_PER_S - 1  # builtin_interfaces/Time.sec is an int32

_Types = TYPESTORE.types
_Time = _Types["builtin_interfaces/msg/Time"]
_Header = _Types["std_msgs/msg/Header"]
_Vector3 = _Types["geometry_msgs/msg/Vector3"]
_Point = _Types["geometry_msgs/msg/Point"]
_Quaternion = _Types["geometry_msgs/msg/Quaternion"]
_Pose = _Types["geometry_msgs/msg/Pose"]
_PoseWithCovariance = _Types["geometry_msgs/msg/PoseWithCovariance"]
_Twist = _Types["geometry_msgs/msg/Twist"]
_TwistWithCovariance = _Types["geometry_msgs/msg/TwistWithCovariance"]
_Transform = _Types["geometry_msgs/msg/Transform"]
_TransformStamped = _Types["geometry_msgs/msg/TransformStamped"]
_Imu = _Types["sensor_msgs/msg/Imu"]
_Range = _Types["sensor_msgs/msg/Range"]
_Image = _Types["sensor_msgs/msg/Image"]
_CameraInfo = _Types["sensor_msgs/msg/CameraInfo"]
_RegionOfInterest = _Types["sensor_msgs/msg/RegionOfInterest"]
_TFMessage = _Types["tf2_msgs/msg/TFMessage"]
_Odometry = _Types["nav_msgs/msg/Odometry"]

_TopicName = Annotated[str, Field(pattern=r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")]


class BagTopics(BaseModel):
    """Topic names of a skyscout bag; the defaults follow the realsense2_camera driver."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)

    color_image: _TopicName = "/camera/color/image_raw"
    # depth is registered to the colour camera: same pixel grid, intrinsics and optical frame
    depth_image: _TopicName = "/camera/depth/image_raw"
    camera_info: _TopicName = "/camera/color/camera_info"
    rangefinder: _TopicName = "/rangefinder/range"
    imu: _TopicName = "/imu/data"
    tf: _TopicName = "/tf"
    groundtruth_odom: _TopicName = "/groundtruth/odom"

    @model_validator(mode="after")
    def _distinct(self) -> Self:
        names = list(self.model_dump().values())
        if len(set(names)) != len(names):
            raise ValueError(f"topic names must be distinct, got {names}")
        return self


# --- time -------------------------------------------------------------------------------------


def _seconds_to_ns(t: float) -> int:
    """Float seconds -> nearest integer nanoseconds (``t - floor(t)`` is exact in floating point)."""
    if not math.isfinite(t) or t < 0:
        raise InputError(f"cannot write a message stamped t={t!r} s: stamps must be finite and >= 0")
    sec = math.floor(t)
    ns = sec * _NS_PER_S + round((t - sec) * 1e9)
    if ns > _MAX_STAMP_NS:
        raise InputError(f"cannot write a message stamped t={t!r} s: beyond the int32 seconds of ROS time")
    return ns


def _ns_to_seconds(ns: int) -> float:
    return ns / _NS_PER_S  # int / int: correctly rounded, unlike sec + nanosec * 1e-9


def _header(ns: int, frame_id: str) -> RosMessage:
    sec, nanosec = divmod(ns, _NS_PER_S)
    return _Header(stamp=_Time(sec=sec, nanosec=nanosec), frame_id=frame_id)


def _stamp_ns(header: RosMessage) -> int:
    return int(header.stamp.sec) * _NS_PER_S + int(header.stamp.nanosec)


def _vector3(v: np.ndarray, what: str) -> RosMessage:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,):
        raise InputError(f"{what} must have shape (3,), got {a.shape}")
    return _Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2]))


def _array3(v: RosMessage) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=np.float64)


# --- conversions (pure, one per type) ---------------------------------------------------------


class InvalidReadingError(ValueError):
    """A well-formed ROS message that holds no usable reading (a NaN or -inf range)."""


def imu_to_ros(sample: ImuSample) -> RosMessage:
    """``ImuSample`` -> ``sensor_msgs/msg/Imu`` without orientation."""
    no_orientation = np.zeros(9)
    no_orientation[0] = -1.0  # sensor_msgs/Imu: "no orientation estimate"
    return _Imu(
        header=_header(_seconds_to_ns(sample.t), FRAME_IMU),
        orientation=_Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=no_orientation,
        angular_velocity=_vector3(sample.gyro_rad_s, "ImuSample.gyro_rad_s"),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=_vector3(sample.accel_m_s2, "ImuSample.accel_m_s2"),
        linear_acceleration_covariance=np.zeros(9),
    )


def imu_from_ros(msg: RosMessage) -> ImuSample:
    """``sensor_msgs/msg/Imu`` -> ``ImuSample`` (orientation, if any, is ignored)."""
    return ImuSample(
        t=_ns_to_seconds(_stamp_ns(msg.header)),
        gyro_rad_s=_array3(msg.angular_velocity),
        accel_m_s2=_array3(msg.linear_acceleration),
    )


_FLOAT32_MAX: Final = float(np.finfo(np.float32).max)


def _float32_field(value: float, what: str) -> float:
    value = float(value)
    if math.isfinite(value) and abs(value) > _FLOAT32_MAX:
        raise InputError(f"{what}={value!r} does not fit the float32 of sensor_msgs/Range")
    return value


def _from_float32(value: float) -> float:
    """The shortest decimal that rounds to this float32, as float64: 0.04 reads back as 0.04."""
    return float(str(np.float32(value)))


def range_to_ros(sample: RangeSample) -> RosMessage:
    """``RangeSample`` -> infrared ``sensor_msgs/msg/Range``; ``NO_TARGET`` becomes +inf (REP-117)."""
    if sample.status == RangeStatus.NO_TARGET:
        value = math.inf
    else:
        value = _float32_field(sample.range_m, "RangeSample.range_m")
    return _Range(
        header=_header(_seconds_to_ns(sample.t), FRAME_RANGEFINDER),
        radiation_type=_Range.INFRARED,  # type: ignore[attr-defined]  # a typestore class
        field_of_view=RANGEFINDER_FOV_RAD,
        min_range=_float32_field(sample.min_range_m, "RangeSample.min_range_m"),
        max_range=_float32_field(sample.max_range_m, "RangeSample.max_range_m"),
        range=value,
    )


def range_from_ros(msg: RosMessage) -> RangeSample:
    """``sensor_msgs/msg/Range`` -> ``RangeSample``; raises ``InvalidReadingError`` on NaN or -inf."""
    value = _from_float32(msg.range)
    if math.isnan(value) or value == -math.inf:
        raise InvalidReadingError(f"range reading {value} (REP-117: invalid or below minimum)")
    return RangeSample(
        t=_ns_to_seconds(_stamp_ns(msg.header)),
        range_m=value,
        status=RangeStatus.NO_TARGET if value == math.inf else RangeStatus.VALID,
        min_range_m=_from_float32(msg.min_range),
        max_range_m=_from_float32(msg.max_range),
    )


def rgbd_to_ros(frame: RgbdFrame) -> tuple[RosMessage, RosMessage, RosMessage]:
    """``RgbdFrame`` -> (rgb8 ``Image``, 32FC1 metres ``Image``, ``CameraInfo``), one stamp."""
    depth = np.ascontiguousarray(frame.depth_m, dtype="<f4")
    rgb = np.ascontiguousarray(frame.rgb, dtype=np.uint8)
    intr = frame.intrinsics
    if depth.ndim != 2:
        raise InputError(f"RgbdFrame.depth_m must be (H, W), got {depth.shape}")
    height, width = depth.shape
    if rgb.shape != (height, width, 3):
        raise InputError(f"RgbdFrame.rgb must be {(height, width, 3)} like the depth, got {rgb.shape}")
    if (intr.width, intr.height) != (width, height):
        raise InputError(f"intrinsics are {intr.width}x{intr.height} but the images are {width}x{height}")
    header = _header(_seconds_to_ns(frame.t), FRAME_CAMERA)
    color_msg = _Image(
        header=header,
        height=height,
        width=width,
        encoding="rgb8",
        is_bigendian=0,
        step=3 * width,
        data=rgb.reshape(-1),
    )
    depth_msg = _Image(
        header=header,
        height=height,
        width=width,
        encoding="32FC1",
        is_bigendian=0,
        step=4 * width,
        data=depth.view(np.uint8).reshape(-1),
    )
    info_msg = _CameraInfo(
        header=header,
        height=height,
        width=width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=intr.K.reshape(-1),
        r=np.eye(3).reshape(-1),
        p=np.array([intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
        binning_x=0,
        binning_y=0,
        roi=_RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )
    return color_msg, depth_msg, info_msg


def _pixels(msg: RosMessage, dtype: type, channels: int) -> np.ndarray:
    """The pixels of a ``sensor_msgs/msg/Image`` as a native-endian (H, W[, C]) array of its own."""
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    pixel = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    row_bytes = width * channels * pixel.itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < row_bytes or data.size != step * height:
        raise ValueError(f"{msg.encoding} image {width}x{height}, step {step}: {data.size} data bytes")
    rows = np.ascontiguousarray(data.reshape(height, step)[:, :row_bytes])
    out: np.ndarray = rows.view(pixel).astype(dtype)  # astype copies, so the result never aliases the message
    return out.reshape((height, width, channels) if channels > 1 else (height, width))


_COLOR_ENCODINGS: Final = {  # encoding -> (channels, indices of R, G, B)
    "rgb8": (3, [0, 1, 2]),
    "bgr8": (3, [2, 1, 0]),
    "rgba8": (4, [0, 1, 2]),
    "bgra8": (4, [2, 1, 0]),
}


def color_from_ros(msg: RosMessage) -> np.ndarray:
    """rgb8/bgr8/rgba8/bgra8 ``sensor_msgs/msg/Image`` -> (H, W, 3) uint8 RGB."""
    if msg.encoding not in _COLOR_ENCODINGS:
        raise ValueError(f"unsupported colour encoding {msg.encoding!r}")
    channels, order = _COLOR_ENCODINGS[msg.encoding]
    return np.ascontiguousarray(_pixels(msg, np.uint8, channels)[..., order])


def depth_from_ros(msg: RosMessage) -> np.ndarray:
    """32FC1 metres or 16UC1 millimetres ``sensor_msgs/msg/Image`` -> (H, W) float32 metres.

    0 = invalid, as in skyscout; NaN/inf pixels of a 32FC1 image (REP-118's invalid marks) become 0.
    """
    if msg.encoding == "32FC1":
        depth = _pixels(msg, np.float32, 1)
        depth[~np.isfinite(depth)] = 0.0
        return depth
    if msg.encoding == "16UC1":
        return _pixels(msg, np.uint16, 1).astype(np.float32) / np.float32(1000.0)  # 0 stays 0
    raise ValueError(f"unsupported depth encoding {msg.encoding!r} (expected 32FC1 or 16UC1)")


def _field(msg: RosMessage, name: str) -> Any:
    """A CameraInfo matrix field by its ROS 2 name (``k``), or its ROS 1 name (``K``)."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


def intrinsics_from_ros(msg: RosMessage) -> CameraIntrinsics:
    """``sensor_msgs/msg/CameraInfo`` -> ``CameraIntrinsics`` from K (distortion is not modelled)."""
    k = np.asarray(_field(msg, "k"), dtype=np.float64)
    if k.shape != (9,) or k[0] <= 0 or k[4] <= 0:
        raise ValueError(f"camera_info has no usable calibration: K = {k.tolist()}")
    return CameraIntrinsics(
        width=int(msg.width),
        height=int(msg.height),
        fx=float(k[0]),
        fy=float(k[4]),
        cx=float(k[2]),
        cy=float(k[5]),
    )


def groundtruth_to_ros(truth: GroundTruth) -> tuple[RosMessage, RosMessage]:
    """``GroundTruth`` -> (``TFMessage`` world -> base_link_groundtruth, ``Odometry`` with body twist)."""
    T = np.asarray(truth.T_world_body, dtype=np.float64)
    if T.shape != (4, 4):
        raise InputError(f"GroundTruth.T_world_body must be 4x4, got {T.shape}")
    q = matrix_to_quat_wxyz(T[:3, :3])
    R = quat_wxyz_to_matrix(q)  # the rotation a reader rebuilds, so the twist rotates back exactly
    v_world = np.asarray(truth.velocity_m_s, dtype=np.float64)
    if v_world.shape != (3,):
        raise InputError(f"GroundTruth.velocity_m_s must have shape (3,), got {v_world.shape}")
    header = _header(_seconds_to_ns(truth.t), FRAME_WORLD)
    rotation = _Quaternion(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0]))
    p = T[:3, 3]
    tf_msg = _TFMessage(
        transforms=[
            _TransformStamped(
                header=header,
                child_frame_id=FRAME_GROUNDTRUTH,
                transform=_Transform(translation=_vector3(p, "position"), rotation=rotation),
            )
        ]
    )
    odom_msg = _Odometry(
        header=header,
        child_frame_id=FRAME_GROUNDTRUTH,
        pose=_PoseWithCovariance(
            pose=_Pose(position=_Point(x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=rotation),
            covariance=np.zeros(36),
        ),
        twist=_TwistWithCovariance(
            twist=_Twist(linear=_vector3(R.T @ v_world, "velocity"), angular=_Vector3(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36),
        ),
    )
    return tf_msg, odom_msg


def groundtruth_from_ros(msg: RosMessage) -> GroundTruth:
    """``nav_msgs/msg/Odometry`` -> ``GroundTruth`` (twist rotated from the child frame to world)."""
    o = msg.pose.pose.orientation
    R = quat_wxyz_to_matrix(np.array([o.w, o.x, o.y, o.z]))
    return GroundTruth(
        t=_ns_to_seconds(_stamp_ns(msg.header)),
        T_world_body=make_T(R, _array3(msg.pose.pose.position)),
        velocity_m_s=R @ _array3(msg.twist.twist.linear),
    )


# --- writer -----------------------------------------------------------------------------------


class BagWriter:
    """Write skyscout messages to a new ROS 2 bag directory (MCAP storage).

    >>> with BagWriter(Path("run.bag")) as bag:  # doctest: +SKIP
    ...     bag.write(imu_sample)

    The bag is finalised (metadata.yaml written) on leaving the ``with`` block, also after an
    exception, so an interrupted recording stays readable.
    """

    def __init__(self, path: Path, topics: BagTopics = BagTopics()) -> None:
        self.path = Path(path)
        self.topics = topics
        self.counts: dict[str, int] = {}
        """Messages written per topic."""
        self._writer: Writer | None = None
        self._connections: dict[str, Connection] = {}

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def open(self) -> None:
        """Create the bag directory; ``InputError`` if the path exists already."""
        if self._writer is not None:
            raise RuntimeError(f"bag {self.path} is already open")
        if self.path.exists():
            raise InputError(f"bag directory already exists, not overwriting: {self.path}")
        writer = Writer(self.path, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
        try:
            writer.open()
        except (WriterError, OSError) as exc:
            raise InputError(f"cannot create bag {self.path}: {exc}") from exc
        self._writer = writer
        self._connections = {}
        self.counts = {}

    def close(self) -> None:
        """Finalise the bag (idempotent)."""
        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        writer.close()
        logger.info("wrote %d messages to %s", sum(self.counts.values()), self.path)

    def write(self, msg: Message) -> None:
        """Write one skyscout message (an ``RgbdFrame`` or ``GroundTruth`` becomes several)."""
        if self._writer is None:
            raise RuntimeError("BagWriter is not open: use it as a context manager")
        topics = self.topics
        match msg:  # convert everything first, so a bad message writes nothing
            case ImuSample():
                out = [(topics.imu, imu_to_ros(msg))]
            case RangeSample():
                out = [(topics.rangefinder, range_to_ros(msg))]
            case RgbdFrame():
                names = (topics.color_image, topics.depth_image, topics.camera_info)
                out = list(zip(names, rgbd_to_ros(msg), strict=True))
            case GroundTruth():
                out = list(zip((topics.tf, topics.groundtruth_odom), groundtruth_to_ros(msg), strict=True))
            case _:
                raise TypeError(f"cannot write a {type(msg).__name__} to a bag")
        ns = _seconds_to_ns(msg.t)
        for topic, ros_msg in out:
            self._put(topic, ns, ros_msg)

    def _put(self, topic: str, ns: int, ros_msg: RosMessage) -> None:
        assert self._writer is not None
        msgtype = ros_msg.__msgtype__
        connection = self._connections.get(topic)
        if connection is None:
            connection = self._writer.add_connection(topic, msgtype, typestore=TYPESTORE)
            self._connections[topic] = connection
        self._writer.write(connection, ns, TYPESTORE.serialize_cdr(ros_msg, msgtype))
        self.counts[topic] = self.counts.get(topic, 0) + 1


# --- reader -----------------------------------------------------------------------------------


def _reason(exc: BaseException) -> str:
    """The first line of an exception's message, for one-line errors."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def is_ros1_bag(path: Path) -> bool:
    """A ROS 1 bag is one ``.bag`` file; a ROS 2 bag is a directory (metadata.yaml) or an ``.mcap`` file."""
    return Path(path).is_file() and Path(path).suffix == ".bag"


@contextmanager
def _opened(path: Path) -> Iterator[Reader | Ros1Reader]:
    """An open rosbags ``Reader`` (ROS 2, or ROS 1 for a ``.bag`` file), with every way of not being a bag
    turned into ``InputError``."""
    if not path.exists():
        raise InputError(f"no such bag: {path}")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise InputError(f"not a ROS 2 bag directory (no metadata.yaml): {path}")
    try:
        reader = Ros1Reader(path) if is_ros1_bag(path) else Reader(path)
        reader.open()
    except UnicodeDecodeError:  # rosbags reads a ROS 2 bag's metadata.yaml as text
        what = "its metadata.yaml is not text" if path.is_dir() else "not a ROS 1 bag (no '#ROSBAG V2.0' header)"
        raise InputError(f"cannot read bag {path}: {what}; is it a bag?") from None
    except (ReaderError, Ros1ReaderError, OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"cannot read bag {path}: {_reason(exc)}") from exc
    try:
        yield reader
    finally:
        reader.close()


@dataclass
class _PendingFrame:
    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None
    intrinsics: CameraIntrinsics | None = None

    def parts(self) -> int:
        return sum(x is not None for x in (self.rgb, self.depth, self.intrinsics))


class _FramePairer:
    """Joins colour, depth and camera_info messages that carry the same header stamp."""

    def __init__(self, window_ns: int) -> None:
        self.window_ns = window_ns
        self.pending: dict[int, _PendingFrame] = {}
        self.latest_ns = -1
        self.dropped = 0  # camera messages discarded for lack of partners
        self.mismatched = 0  # complete triples whose image sizes disagree

    def add(self, stamp_ns: int, part: str, value: np.ndarray | CameraIntrinsics) -> RgbdFrame | None:
        entry = self.pending.setdefault(stamp_ns, _PendingFrame())
        if getattr(entry, part) is not None:
            self.dropped += 1  # a duplicate: keep the newer one
        setattr(entry, part, value)
        frame = None
        if entry.parts() == 3:
            del self.pending[stamp_ns]
            frame = self._assemble(stamp_ns, entry)
        self.latest_ns = max(self.latest_ns, stamp_ns)
        for stale in [ns for ns in self.pending if ns < self.latest_ns - self.window_ns]:
            self.dropped += self.pending.pop(stale).parts()
        return frame

    def _assemble(self, stamp_ns: int, entry: _PendingFrame) -> RgbdFrame | None:
        assert entry.rgb is not None and entry.depth is not None and entry.intrinsics is not None
        intr = entry.intrinsics
        if not (entry.rgb.shape[:2] == entry.depth.shape == (intr.height, intr.width)):
            self.mismatched += 1
            self.dropped += 3
            return None
        return RgbdFrame(t=_ns_to_seconds(stamp_ns), rgb=entry.rgb, depth_m=entry.depth, intrinsics=intr)

    def flush(self) -> None:
        self.dropped += sum(entry.parts() for entry in self.pending.values())
        self.pending.clear()


# kind -> conversion of its ROS message; the camera parts are then paired into frames
_CAMERA_PARTS: Final = frozenset({"rgb", "depth", "intrinsics"})
_CONVERT: Final = {
    "imu": imu_from_ros,
    "range": range_from_ros,
    "rgb": color_from_ros,
    "depth": depth_from_ros,
    "intrinsics": intrinsics_from_ros,
    "groundtruth": groundtruth_from_ros,
}


class BagReader:
    """Replay a ROS 2 (or ROS 1 ``.bag``) bag as skyscout messages, in log-time order.

    ``RgbdFrame`` s are reassembled from colour + depth + camera_info with the same header stamp and
    yielded when their last part arrives. Counts of the latest iteration are in ``stats``:

    * ``read``: bag messages read from the topics of ``topics`` (``/tf`` is not read);
    * ``yielded``: skyscout messages yielded;
    * ``skipped_unpaired``: camera messages without both partners (or with mismatched sizes);
    * ``skipped_corrupt``: messages that failed to deserialize or convert;
    * ``skipped_invalid``: range messages with a NaN or -inf reading.

    A missing path or one that is not a bag raises ``InputError`` from the constructor; broken
    storage (a damaged chunk) raises ``InputError`` during iteration. A bag cut short by a crash (no
    MCAP footer, no metadata.yaml) cannot be read.
    """

    STAT_KEYS: Final = ("read", "yielded", "skipped_unpaired", "skipped_corrupt", "skipped_invalid")

    def __init__(self, path: Path, topics: BagTopics = BagTopics()) -> None:
        self.path = Path(path)
        self.topics = topics
        self.stats: dict[str, int] = dict.fromkeys(self.STAT_KEYS, 0)
        self._warned_distortion = False
        self._ros1 = is_ros1_bag(self.path)
        with _opened(self.path):
            pass  # fail here, with a clear message, rather than on the first next()

    def _kinds(self) -> dict[str, tuple[str, str]]:
        """topic -> (kind, expected message type)."""
        t = self.topics
        return {
            t.imu: ("imu", "sensor_msgs/msg/Imu"),
            t.rangefinder: ("range", "sensor_msgs/msg/Range"),
            t.color_image: ("rgb", "sensor_msgs/msg/Image"),
            t.depth_image: ("depth", "sensor_msgs/msg/Image"),
            t.camera_info: ("intrinsics", "sensor_msgs/msg/CameraInfo"),
            t.groundtruth_odom: ("groundtruth", "nav_msgs/msg/Odometry"),
        }

    def _select(self, reader: Reader | Ros1Reader) -> dict[int, str]:
        """connection id -> kind, for the connections this reader understands."""
        kinds = self._kinds()
        selected: dict[int, str] = {}
        for connection in reader.connections:
            if connection.topic not in kinds:
                continue
            kind, msgtype = kinds[connection.topic]
            if connection.msgtype != msgtype:
                logger.warning(
                    "%s: ignoring topic %s of type %s (expected %s)",
                    self.path,
                    connection.topic,
                    connection.msgtype,
                    msgtype,
                )
                continue
            selected[connection.id] = kind
        return selected

    def __iter__(self) -> Iterator[Message]:
        self.stats = dict.fromkeys(self.STAT_KEYS, 0)
        self._warned_distortion = False
        pairer = _FramePairer(round(PAIRING_WINDOW_S * _NS_PER_S))
        with _opened(self.path) as reader:
            kinds = self._select(reader)
            if not kinds:
                logger.warning("%s: none of the topics of %s are in the bag", self.path, self.topics)
                return
            wanted = [c for c in reader.connections if c.id in kinds]
            for connection, _, raw in self._records(reader, wanted):
                self.stats["read"] += 1
                kind = kinds[connection.id]
                converted = self._convert(connection, kind, raw)
                if converted is None:
                    continue
                ros_msg, item = converted
                if kind in _CAMERA_PARTS:
                    item = pairer.add(_stamp_ns(ros_msg.header), kind, item)
                    self.stats["skipped_unpaired"] = pairer.dropped
                    if item is None:
                        continue
                self.stats["yielded"] += 1
                yield item
            pairer.flush()
            self.stats["skipped_unpaired"] = pairer.dropped
        self._log_summary(pairer)

    def _convert(self, connection: Connection, kind: str, raw: bytes) -> tuple[RosMessage, Any] | None:
        """(ROS message, its conversion), or None (counted) if it is corrupt or an invalid reading."""
        try:
            if self._ros1:
                ros_msg = TYPESTORE_ROS1.deserialize_ros1(raw, connection.msgtype)
            else:
                ros_msg = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
            item = _CONVERT[kind](ros_msg)
        except InvalidReadingError:
            self.stats["skipped_invalid"] += 1
            return None
        except Exception as exc:  # noqa: BLE001 - corrupt CDR fails in many ways (struct, index, unicode)
            self.stats["skipped_corrupt"] += 1
            log = logger.warning if self.stats["skipped_corrupt"] == 1 else logger.debug
            log("%s: skipping a corrupt %s message: %s", self.path, connection.topic, _reason(exc))
            return None
        if kind == "intrinsics" and not self._warned_distortion and np.any(_field(ros_msg, "d")):
            logger.warning("%s: camera_info has non-zero distortion; skyscout ignores it", self.path)
            self._warned_distortion = True
        return ros_msg, item

    def _records(self, reader: Reader | Ros1Reader, wanted: list[Connection]
                 ) -> Iterator[tuple[Connection, int, bytes]]:
        """The raw records, with storage-level corruption (a broken chunk) raised as ``InputError``."""
        records = reader.messages(connections=wanted)
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as exc:  # noqa: BLE001 - rosbags reports broken storage in many types
                raise InputError(f"bag {self.path} is corrupt: {_reason(exc)}") from exc
            yield record

    def _log_summary(self, pairer: _FramePairer) -> None:
        stats = self.stats
        if stats["skipped_unpaired"]:
            logger.warning(
                "%s: skipped %d camera message(s) lacking a colour/depth/camera_info partner of equal stamp",
                self.path,
                stats["skipped_unpaired"],
            )
        if pairer.mismatched:
            n = pairer.mismatched
            logger.warning("%s: %d frame(s) among them had parts of different image sizes", self.path, n)
        if stats["skipped_corrupt"]:
            logger.warning("%s: skipped %d corrupt message(s)", self.path, stats["skipped_corrupt"])
        if stats["skipped_invalid"]:
            logger.info("%s: skipped %d invalid range reading(s)", self.path, stats["skipped_invalid"])
        logger.info("%s: read %d bag messages, yielded %d", self.path, stats["read"], stats["yielded"])


def read_bag(path: Path, topics: BagTopics = BagTopics()) -> Iterator[Message]:
    """The skyscout messages of a ROS 2 or ROS 1 bag (see ``BagReader``); ``InputError`` if it is no bag."""
    return iter(BagReader(path, topics))
