"""ROS 2 bag writer/reader: exact round trips, error handling, foreign (RealSense-like) bags."""

from __future__ import annotations

import logging
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from skyscout.errors import InputError
from skyscout.geometry import make_T, quat_wxyz_to_matrix
from skyscout.messages import (
    CameraIntrinsics,
    GroundTruth,
    ImuSample,
    Message,
    PoseEstimate,
    RangeSample,
    RangeStatus,
    RgbdFrame,
)
from skyscout.sources.rosbag import (
    TYPESTORE,
    BagReader,
    BagTopics,
    BagWriter,
    read_bag,
    rgbd_to_ros,
)

INTRINSICS = CameraIntrinsics(width=64, height=48, fx=52.5, fy=53.25, cx=31.7, cy=23.9)


def _frame(rng: np.random.Generator, t: float) -> RgbdFrame:
    rgb = rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 8.0, size=(48, 64)).astype(np.float32)
    depth[rng.random((48, 64)) < 0.2] = 0.0  # invalid pixels
    return RgbdFrame(t=t, rgb=rgb, depth_m=depth, intrinsics=INTRINSICS)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return quat_wxyz_to_matrix(q / np.linalg.norm(q))


def _stream(seed: int = 0) -> list[Message]:
    """A synthetic run: IMU, ranges (one NO_TARGET), three RGB-D frames, ground truth; distinct stamps."""
    rng = np.random.default_rng(seed)
    out: list[Message] = []
    for i in range(8):
        accel = rng.normal(size=3) + [0.0, 0.0, 9.81]
        out.append(ImuSample(t=0.001 + i / 200, gyro_rad_s=rng.normal(size=3), accel_m_s2=accel))
    out.append(RangeSample(t=0.0123, range_m=1.25))
    out.append(RangeSample(t=0.0323, range_m=0.371, min_range_m=0.04, max_range_m=4.0))
    out.append(RangeSample(t=0.0523, range_m=math.inf, status=RangeStatus.NO_TARGET))
    for i in range(3):
        out.append(_frame(rng, t=(i + 1) / 30))  # 1/30 s: not a whole number of nanoseconds
    for i in range(4):
        T = make_T(_random_rotation(rng), rng.normal(size=3))
        out.append(GroundTruth(t=0.0017 + i * 0.01, T_world_body=T, velocity_m_s=rng.normal(size=3)))
    return out


def assert_same(got: Message, want: Message) -> None:
    assert type(got) is type(want)
    assert abs(got.t - want.t) <= 1e-9
    match want:
        case ImuSample():
            np.testing.assert_array_equal(got.gyro_rad_s, want.gyro_rad_s)
            np.testing.assert_array_equal(got.accel_m_s2, want.accel_m_s2)
        case RangeSample():
            assert (got.range_m, got.status, got.min_range_m, got.max_range_m) == (
                want.range_m,
                want.status,
                want.min_range_m,
                want.max_range_m,
            )
        case RgbdFrame():
            assert got.rgb.dtype == np.uint8 and got.depth_m.dtype == np.float32
            np.testing.assert_array_equal(got.rgb, want.rgb)
            np.testing.assert_array_equal(got.depth_m.view(np.uint32), want.depth_m.view(np.uint32))  # bit for bit
            assert got.intrinsics == want.intrinsics
        case GroundTruth():
            np.testing.assert_allclose(got.T_world_body, want.T_world_body, rtol=0, atol=1e-12)
            np.testing.assert_allclose(got.velocity_m_s, want.velocity_m_s, rtol=0, atol=1e-12)
        case _:
            raise AssertionError(f"unexpected {type(want)}")


def _write(path: Path, messages: list[Message]) -> None:
    with BagWriter(path) as bag:
        for msg in messages:
            bag.write(msg)


def _write_raw(path: Path, records: list[tuple[str, object, int]]) -> None:
    """Write ROS messages with rosbags directly, as another tool (a RealSense recording) would."""
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for topic, msg, ns in records:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=TYPESTORE)
            writer.write(connections[topic], ns, TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


# --- round trips ------------------------------------------------------------------------------


def test_round_trip_is_exact(tmp_path: Path) -> None:
    written = _stream()
    bag = tmp_path / "run"
    _write(bag, written)

    reader = BagReader(bag)
    got = list(reader)

    want = sorted(written, key=lambda m: m.t)
    assert [type(m) for m in got] == [type(m) for m in want]
    for g, w in zip(got, want, strict=True):
        assert_same(g, w)
    no_target = [m for m in got if isinstance(m, RangeSample) and m.status == RangeStatus.NO_TARGET]
    assert len(no_target) == 1 and no_target[0].range_m == math.inf
    n_bag_messages = 8 + 3 + 3 * 3 + 4  # ground truth /tf is written but not read back
    assert reader.stats == {
        "read": n_bag_messages,
        "yielded": len(written),
        "skipped_unpaired": 0,
        "skipped_corrupt": 0,
        "skipped_invalid": 0,
    }


def test_bag_layout_and_topics(tmp_path: Path) -> None:
    bag = tmp_path / "run"
    _write(bag, _stream())
    assert (bag / "metadata.yaml").is_file()
    (mcap,) = bag.glob("*.mcap")
    assert len(list(read_bag(mcap))) == len(_stream())  # the .mcap alone is readable too (as Foxglove does)
    with Reader(bag) as reader:
        types = {name: info.msgtype for name, info in reader.topics.items()}
        counts = {name: info.msgcount for name, info in reader.topics.items()}
        assert types == {
            "/imu/data": "sensor_msgs/msg/Imu",
            "/rangefinder/range": "sensor_msgs/msg/Range",
            "/camera/color/image_raw": "sensor_msgs/msg/Image",
            "/camera/depth/image_raw": "sensor_msgs/msg/Image",
            "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
            "/tf": "tf2_msgs/msg/TFMessage",
            "/groundtruth/odom": "nav_msgs/msg/Odometry",
        }
        assert counts["/tf"] == counts["/groundtruth/odom"] == 4
        by_topic = {}
        for connection, ns, raw in reader.messages():
            msg = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
            stamp = msg.transforms[0].header.stamp if connection.topic == "/tf" else msg.header.stamp
            assert ns == stamp.sec * 1_000_000_000 + stamp.nanosec  # bag time == header stamp
            by_topic.setdefault(connection.topic, msg)
    imu, rng_msg = by_topic["/imu/data"], by_topic["/rangefinder/range"]
    assert imu.header.frame_id == "imu_link" and imu.orientation_covariance[0] == -1.0
    assert rng_msg.header.frame_id == "rangefinder_link" and rng_msg.radiation_type == 1
    assert rng_msg.field_of_view == pytest.approx(0.47)
    color, depth = by_topic["/camera/color/image_raw"], by_topic["/camera/depth/image_raw"]
    info = by_topic["/camera/color/camera_info"]
    assert (color.encoding, depth.encoding) == ("rgb8", "32FC1")
    assert color.header.frame_id == depth.header.frame_id == info.header.frame_id == "camera_color_optical_frame"
    assert info.distortion_model == "plumb_bob" and not np.any(info.d)
    np.testing.assert_array_equal(info.k, INTRINSICS.K.reshape(-1))
    assert info.p[0] == INTRINSICS.fx and info.p[2] == INTRINSICS.cx and info.p[3] == 0.0
    tf = by_topic["/tf"].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("world", "base_link_groundtruth")
    odom = by_topic["/groundtruth/odom"]
    assert (odom.header.frame_id, odom.child_frame_id) == ("world", "base_link_groundtruth")


def test_messages_come_back_in_stamp_order(tmp_path: Path) -> None:
    written = _stream()
    rng = np.random.default_rng(1)
    shuffled = [written[i] for i in rng.permutation(len(written))]
    _write(tmp_path / "run", shuffled)
    got = list(read_bag(tmp_path / "run"))
    assert [m.t for m in got] == sorted(m.t for m in got)
    assert len(got) == len(written)


def test_custom_topics(tmp_path: Path) -> None:
    topics = BagTopics(imu="/drone/imu", rangefinder="/drone/range")
    written = _stream()[:11]
    with BagWriter(tmp_path / "run", topics) as bag:
        for msg in written:
            bag.write(msg)
    assert list(read_bag(tmp_path / "run")) == []  # the default topics are not in this bag
    for g, w in zip(read_bag(tmp_path / "run", topics), sorted(written, key=lambda m: m.t), strict=True):
        assert_same(g, w)


_stamps = st.floats(min_value=0.0, max_value=2.0**31 - 1, allow_nan=False)
_values = st.floats(allow_nan=False, allow_infinity=False)
_ranges = st.floats(min_value=0.0, max_value=1e30, allow_nan=False, allow_infinity=False)


@settings(max_examples=40, deadline=None)
@given(
    t=_stamps,
    gyro=st.lists(_values, min_size=3, max_size=3),
    accel=st.lists(_values, min_size=3, max_size=3),
    range_t=_stamps,
    range_m=_ranges,
    no_target=st.booleans(),
    limits=st.tuples(_ranges, _ranges),
)
def test_imu_and_range_round_trip(
    t: float,
    gyro: list[float],
    accel: list[float],
    range_t: float,
    range_m: float,
    no_target: bool,
    limits: tuple[float, float],
) -> None:
    imu = ImuSample(t=t, gyro_rad_s=np.array(gyro), accel_m_s2=np.array(accel))
    status = RangeStatus.NO_TARGET if no_target else RangeStatus.VALID
    rng_in = RangeSample(t=range_t, range_m=range_m, status=status, min_range_m=limits[0], max_range_m=limits[1])
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        _write(bag, [imu, rng_in])
        got = {type(m): m for m in read_bag(bag)}
    imu_out, rng_out = got[ImuSample], got[RangeSample]
    assert abs(imu_out.t - t) <= 1e-9 and abs(rng_out.t - range_t) <= 1e-9
    np.testing.assert_array_equal(imu_out.gyro_rad_s, imu.gyro_rad_s)
    np.testing.assert_array_equal(imu_out.accel_m_s2, imu.accel_m_s2)
    assert rng_out.status == status
    # sensor_msgs/Range is float32: the float32 value round-trips exactly
    assert np.float32(rng_out.range_m) == (np.float32(np.inf) if no_target else np.float32(range_m))
    assert np.float32(rng_out.min_range_m) == np.float32(limits[0])
    assert np.float32(rng_out.max_range_m) == np.float32(limits[1])


@given(value=st.decimals(min_value=0, max_value=100, places=3))
def test_short_decimal_ranges_read_back_exactly(value: object) -> None:
    from skyscout.sources.rosbag import range_from_ros, range_to_ros

    sample = RangeSample(t=1.0, range_m=float(value))  # type: ignore[arg-type]
    raw = TYPESTORE.serialize_cdr(range_to_ros(sample), "sensor_msgs/msg/Range")
    assert range_from_ros(TYPESTORE.deserialize_cdr(raw, "sensor_msgs/msg/Range")) == sample


# --- errors -----------------------------------------------------------------------------------


def _one_line(exc: pytest.ExceptionInfo[InputError]) -> str:
    text = str(exc.value)
    assert "\n" not in text
    return text


def test_missing_path_is_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError) as exc:
        read_bag(tmp_path / "nope")
    assert "nope" in _one_line(exc)


def test_directory_with_garbage_is_input_error(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "data.mcap").write_bytes(rng.bytes(1000))
    with pytest.raises(InputError) as exc:
        read_bag(tmp_path / "a")
    assert "metadata.yaml" in _one_line(exc)

    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "metadata.yaml").write_text("garbage: [\n")
    with pytest.raises(InputError) as exc:
        BagReader(tmp_path / "b")
    _one_line(exc)

    (tmp_path / "c.mcap").write_bytes(rng.bytes(1000))
    with pytest.raises(InputError) as exc:
        read_bag(tmp_path / "c.mcap")
    _one_line(exc)


def test_corrupt_storage_is_input_error(tmp_path: Path) -> None:
    bag = tmp_path / "run"
    _write(bag, _stream())
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    data[len(data) // 2 :] = b""  # truncated, as by a crash
    mcap.write_bytes(bytes(data))
    with pytest.raises(InputError):
        list(read_bag(bag))


def test_existing_output_directory_is_not_overwritten(tmp_path: Path) -> None:
    bag = tmp_path / "run"
    bag.mkdir()
    (bag / "keep.txt").write_text("precious")
    with pytest.raises(InputError, match="exists"):
        with BagWriter(bag) as writer:
            writer.write(_stream()[0])
    assert [p.name for p in bag.iterdir()] == ["keep.txt"]
    assert (bag / "keep.txt").read_text() == "precious"


def test_bad_messages_are_refused_and_write_nothing(tmp_path: Path) -> None:
    bag = tmp_path / "run"
    with BagWriter(bag) as writer:
        with pytest.raises(TypeError):
            writer.write(PoseEstimate(t=1.0, T_world_body=np.eye(4)))  # type: ignore[arg-type]
        with pytest.raises(InputError):
            writer.write(ImuSample(t=-1.0, gyro_rad_s=np.zeros(3), accel_m_s2=np.zeros(3)))
        bad = RgbdFrame(t=1.0, rgb=np.zeros((48, 64, 3)), depth_m=np.zeros((48, 63)), intrinsics=INTRINSICS)
        with pytest.raises(InputError):
            writer.write(bad)
        assert writer.counts == {}
    with pytest.raises(RuntimeError):
        writer.write(_stream()[0])
    assert list(read_bag(bag)) == []


def test_bag_topics_is_strict() -> None:
    assert BagTopics().depth_image == "/camera/depth/image_raw"
    with pytest.raises(ValueError):
        BagTopics(colour="/x")  # type: ignore[call-arg]
    with pytest.raises(ValueError):
        BagTopics(imu="no slash")
    with pytest.raises(ValueError):
        BagTopics(imu="/tf")
    with pytest.raises(ValueError):
        BagTopics().imu = "/other"  # type: ignore[misc]


# --- skipping ---------------------------------------------------------------------------------


def _frame_records(frame: RgbdFrame, parts: tuple[int, ...] = (0, 1, 2)) -> list[tuple[str, object, int]]:
    topics = BagTopics()
    names = (topics.color_image, topics.depth_image, topics.camera_info)
    ns = round(frame.t * 1e9)
    return [(names[i], msg, ns) for i, msg in enumerate(rgbd_to_ros(frame)) if i in parts]


@pytest.mark.parametrize("lonely_t", [0.5, 3.0], ids=["dropped-mid-bag", "dropped-at-end"])
def test_unpaired_colour_image_is_counted_and_skipped(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, lonely_t: float
) -> None:
    rng = np.random.default_rng(2)
    frames = [_frame(rng, 0.0), _frame(rng, 2.0)]
    lonely = _frame(rng, lonely_t)
    records = _frame_records(frames[0]) + _frame_records(lonely, parts=(0,)) + _frame_records(frames[1])
    _write_raw(tmp_path / "bag", sorted(records, key=lambda r: r[2]))

    reader = BagReader(tmp_path / "bag")
    with caplog.at_level(logging.WARNING, logger="skyscout.sources.rosbag"):
        got = list(reader)
    assert len(got) == 2
    for g, w in zip(got, frames, strict=True):
        assert_same(g, w)
    assert reader.stats["skipped_unpaired"] == 1
    assert reader.stats["read"] == 7
    assert any("partner" in r.getMessage() for r in caplog.records)


def test_corrupt_and_invalid_messages_are_counted_and_skipped(tmp_path: Path) -> None:
    from skyscout.sources.rosbag import imu_to_ros, range_to_ros

    imu = ImuSample(t=1.0, gyro_rad_s=np.ones(3), accel_m_s2=np.ones(3))
    nan_range = range_to_ros(RangeSample(t=1.2, range_m=1.0))
    nan_range.range = math.nan  # REP-117 "invalid reading"
    bag = tmp_path / "bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        imu_conn = writer.add_connection("/imu/data", "sensor_msgs/msg/Imu", typestore=TYPESTORE)
        range_conn = writer.add_connection("/rangefinder/range", "sensor_msgs/msg/Range", typestore=TYPESTORE)
        writer.write(imu_conn, 900_000_000, b"\x00\x01\x00\x00garbage")
        writer.write(imu_conn, 1_000_000_000, TYPESTORE.serialize_cdr(imu_to_ros(imu), "sensor_msgs/msg/Imu"))
        writer.write(range_conn, 1_200_000_000, TYPESTORE.serialize_cdr(nan_range, "sensor_msgs/msg/Range"))
    reader = BagReader(bag)
    got = list(reader)
    assert len(got) == 1
    assert_same(got[0], imu)
    assert reader.stats == {"read": 3, "yielded": 1, "skipped_unpaired": 0, "skipped_corrupt": 1, "skipped_invalid": 1}


# --- foreign bags -----------------------------------------------------------------------------


def test_16uc1_millimetre_depth_reads_back_as_metres(tmp_path: Path) -> None:
    """As a RealSense bag stores it: 16UC1 depth in mm (0 = no data), bgr8 colour here for good measure."""
    rng = np.random.default_rng(3)
    frame = _frame(rng, 5.25)
    color, depth, info = rgbd_to_ros(frame)
    mm = rng.integers(0, 10_000, size=(48, 64), dtype=np.uint16)
    mm[:4] = 0
    depth.encoding, depth.step, depth.data = "16UC1", 2 * 64, mm.astype("<u2").view(np.uint8).reshape(-1)
    bgr = np.ascontiguousarray(frame.rgb[..., ::-1])
    color.encoding, color.data = "bgr8", bgr.reshape(-1)
    topics = BagTopics()
    ns = 5_250_000_000
    _write_raw(
        tmp_path / "bag",
        [(topics.color_image, color, ns), (topics.depth_image, depth, ns), (topics.camera_info, info, ns)],
    )
    (got,) = list(read_bag(tmp_path / "bag"))
    assert isinstance(got, RgbdFrame) and got.t == 5.25
    assert got.depth_m.dtype == np.float32
    np.testing.assert_array_equal(got.depth_m, mm.astype(np.float32) / np.float32(1000))
    np.testing.assert_allclose(got.depth_m, mm / 1000.0, rtol=1e-7)
    assert np.all(got.depth_m[:4] == 0)
    np.testing.assert_array_equal(got.rgb, frame.rgb)
    assert got.intrinsics == INTRINSICS
