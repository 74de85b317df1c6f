"""Replay of recorded bags through the NavStack (ROS 2 from the simulator, ROS 1 files), and the live sources."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from typer.testing import CliRunner

from skyscout.autopilot.base import FlightMode
from skyscout.config import load_settings
from skyscout.errors import InputError
from skyscout.flight import SimFlight, SimSource, SimVisionLink
from skyscout.loop import EverySteps, SensorStep, run_loop
from skyscout.messages import CameraIntrinsics, ImuSample, RangeSample, RgbdFrame
from skyscout.metrics.trajectory import read_tum
from skyscout.sim.scene import load_scene
from skyscout.sources.rosbag import (
    TYPESTORE_ROS1,
    BagReader,
    BagTopics,
    BagWriter,
    imu_to_ros,
    range_to_ros,
    rgbd_to_ros,
)
from skyscout.stack import FrameOutput, NavStack, PlanningPose
from skyscout.tools.replay import parse_topic_overrides, run_replay

LIVE_S = 2.0


def _settings(tmp_path: Path, *extra: str):
    # 640x480: the odometry's feature thresholds are tuned for it (at 320x240 most frames are lost)
    return load_settings(None, ["run.seed=3", f"run.runs_dir={tmp_path / 'runs'}", *extra])


class _LiveLog:
    """A ``Recorder`` of the loop: per frame the pose the autopilot is sent; per step what ``sim fly --record``
    writes (the step's messages, then its ground truth)."""

    def __init__(self, stack: NavStack, source: SimSource, writer: BagWriter) -> None:
        self.stack, self.source, self.writer = stack, source, writer
        self.times: list[float] = []
        self.est: list[np.ndarray] = []
        self.lost: list[bool] = []

    def on_frame(self, step: SensorStep, frame: RgbdFrame, out: FrameOutput) -> None:
        pose = self.stack.pose_for_autopilot(frame.t)
        self.times.append(frame.t)
        self.lost.append(out.lost)
        self.est.append(np.full(3, np.nan) if pose is None else pose.position_m.copy())

    def on_step(self, step: SensorStep, pose: PlanningPose | None) -> None:
        if step.messages:
            for m in step.messages:
                self.writer.write(m)
            self.writer.write(self.source.truth())


def _live_run(tmp_path: Path, settings) -> tuple[list[float], np.ndarray, list[bool]]:
    """The simulator's sensor stream through the one loop (as ``explore`` flies it), recorded into a bag; a
    hover mission arms and takes off at 0.5 s."""
    from skyscout.tools.fly_live import HoverMission

    stack = NavStack(settings, estimator="full")
    flight = SimFlight(load_scene("room"), settings, render=True, vision=lambda gt: stack.pose_for_autopilot(gt.t))
    source = SimSource(flight, LIVE_S)
    writer = BagWriter(tmp_path / "bag")
    writer.open()
    rec = _LiveLog(stack, source, writer)
    try:
        end = run_loop(source, stack, link=SimVisionLink(flight), mission=HoverMission(flight.autopilot, 1.0, 30.0),
                       schedule=EverySteps(10), recorder=rec)
        assert end.reason == "source ended" and end.t is not None and end.t >= LIVE_S
        assert flight.autopilot.mode == FlightMode.TAKEOFF and flight.sim.crash is None
    finally:
        flight.close()
        writer.close()
        stack.close()
    return rec.times, np.array(rec.est), rec.lost


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory):
    """One recorded live run for the module: (folder with bag/, settings, frame times, positions, lost)."""
    tmp = tmp_path_factory.mktemp("live")
    settings = _settings(tmp)
    return (tmp, settings, *_live_run(tmp, settings))


def test_replay_of_a_simulator_bag_gives_the_live_estimate(sim_bag) -> None:
    tmp_path, settings, t_live, p_live, lost_live = sim_bag
    summary = run_replay(tmp_path / "bag", settings)
    run = Path(summary["run_dir"])
    assert {"config.yaml", "summary.json", "estimate.tum", "trajectory.csv", "groundtruth.tum"} <= \
        {p.name for p in run.iterdir()}
    assert json.loads((run / "summary.json").read_text())["frames"] == len(t_live) == summary["frames"]
    assert summary["frames_lost"] == sum(lost_live) and sum(lost_live) < 0.2 * len(lost_live)
    t_rep, T_rep = read_tum(run / "estimate.tum")
    have = ~np.isnan(p_live[:, 0])
    assert have.sum() > 0.8 * len(t_live)  # the stack did estimate (a trajectory, not an empty comparison)
    np.testing.assert_allclose(t_rep, np.array(t_live)[have], rtol=0, atol=1e-6)  # TUM: microseconds
    diff = np.abs(T_rep[:, :3, 3] - p_live[have])
    # equal up to the float32 of sensor_msgs/Range (the only lossy field of the bag) and TUM's 9 decimals
    assert diff.max() < 1e-5, diff.max()
    climb = p_live[have][-1, 2] - p_live[have][0, 2]
    assert climb > 0.2  # the vehicle took off: the estimate moved
    assert summary["ate_m"] is not None and summary["ate_m"] < 0.1


def _ros1(msg):
    """A ROS 2 message of the Humble store as the same message of the ROS 1 Noetic store (seq = 0)."""
    cls = TYPESTORE_ROS1.types[msg.__msgtype__]
    values = {}
    for f in dataclasses.fields(cls):
        if f.name == "__msgtype__" or f.name.isupper() and len(f.name) > 1 and not hasattr(msg, f.name.lower()):
            continue
        src = f.name if hasattr(msg, f.name) else f.name.lower()
        if f.name == "seq":
            values["seq"] = 0
            continue
        v = getattr(msg, src)
        values[f.name] = _ros1(v) if hasattr(v, "__msgtype__") else v
    return cls(**values)


def test_ros1_bag_reads_back(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    intr = CameraIntrinsics(32, 24, 30.0, 30.5, 15.5, 11.5)
    frame = RgbdFrame(0.5, rng.integers(0, 256, (24, 32, 3), dtype=np.uint8),
                      rng.uniform(0.3, 4.0, (24, 32)).astype(np.float32), intr)
    imu = ImuSample(0.25, [0.1, 0.2, 0.3], [0.0, 0.0, 9.81])
    rng_s = RangeSample(0.3, 1.25)
    topics = BagTopics()
    path = tmp_path / "flight.bag"
    with Ros1Writer(path) as w:
        records = [(topics.imu, imu_to_ros(imu), 250_000_000), (topics.rangefinder, range_to_ros(rng_s), 300_000_000)]
        records += list(zip((topics.color_image, topics.depth_image, topics.camera_info), rgbd_to_ros(frame),
                            [500_000_000] * 3, strict=True))
        conns = {}
        for topic, msg, ns in records:
            r1 = _ros1(msg)
            if topic not in conns:
                conns[topic] = w.add_connection(topic, r1.__msgtype__, typestore=TYPESTORE_ROS1)
            w.write(conns[topic], ns, TYPESTORE_ROS1.serialize_ros1(r1, r1.__msgtype__))
    back = list(BagReader(path))
    assert [type(m) for m in back] == [ImuSample, RangeSample, RgbdFrame]
    assert np.array_equal(back[0].accel_m_s2, imu.accel_m_s2) and back[1].range_m == 1.25
    assert np.array_equal(back[2].rgb, frame.rgb) and np.array_equal(back[2].depth_m, frame.depth_m)
    assert back[2].intrinsics == intr and back[2].t == 0.5


def test_topic_overrides() -> None:
    s = load_settings(None, ["hardware.replay.imu=/mavros/imu/data_raw"])
    t = parse_topic_overrides(["rangefinder=/vl53/range", "color_image=/cam/rgb"], s)
    assert (t.imu, t.rangefinder, t.color_image) == ("/mavros/imu/data_raw", "/vl53/range", "/cam/rgb")
    for bad in (["nope=/x"], ["imu"], ["imu=not a topic"], ["imu=/camera/color/image_raw"]):
        with pytest.raises(InputError):
            parse_topic_overrides(bad, s)


def test_replay_cli_with_custom_topics_and_a_bag_without_frames(tmp_path: Path) -> None:
    from skyscout.cli import app

    topics = BagTopics(imu="/my/imu", rangefinder="/my/range", color_image="/c/rgb", depth_image="/c/depth",
                       camera_info="/c/info")
    rng = np.random.default_rng(1)
    intr = CameraIntrinsics(64, 48, 60.0, 60.0, 31.5, 23.5)
    with BagWriter(tmp_path / "bag", topics) as w:
        for i in range(5):
            t = 0.1 * i
            w.write(ImuSample(t, [0, 0, 0], [0, 0, 9.81]))
            w.write(RgbdFrame(t, rng.integers(0, 256, (48, 64, 3), dtype=np.uint8),
                              np.full((48, 64), 2.0, np.float32), intr))
    runs = f"run.runs_dir={tmp_path / 'runs'}"
    res = CliRunner().invoke(app, ["replay", str(tmp_path / "bag"), "--set", runs, "--json"])
    assert res.exit_code != 0 and isinstance(res.exception, InputError) and "--topics" in str(res.exception)
    args = ["replay", str(tmp_path / "bag"), "--topics", "imu=/my/imu", "--topics", "rangefinder=/my/range",
            "--topics", "color_image=/c/rgb", "--topics", "depth_image=/c/depth", "--topics", "camera_info=/c/info",
            "--set", runs, "--json"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["frames"] == 5 and out["messages"]["imu"] == 5 and out["ate_m"] is None


def test_realsense_without_pyrealsense2_is_a_clear_input_error(fail_import) -> None:
    from skyscout.sources.frames import open_frames

    fail_import("pyrealsense2", "No module named 'pyrealsense2'")
    with pytest.raises(InputError, match=r"skyscout\[realsense\]"):
        open_frames("realsense:", load_settings())
    with pytest.raises(InputError, match=r"skyscout\[realsense\]"):
        open_frames("realsense:/data/d435i.bag", load_settings())


def test_realsense_frame_conversion() -> None:
    from skyscout.sources.realsense import rgbd_from_arrays

    color = np.zeros((4, 6, 3), np.uint8)
    color[..., 0] = 200
    depth = np.array([[0, 1000, 65535, 250, 0, 1]] * 4, np.uint16)
    intr = CameraIntrinsics(6, 4, 5.0, 5.0, 2.5, 1.5)
    f = rgbd_from_arrays(12.5, color, depth, 0.001, intr, max_depth_m=10.0)
    assert f.t == 12.5 and f.rgb[0, 0, 0] == 200
    np.testing.assert_allclose(f.depth_m[0], [0.0, 1.0, 0.0, 0.25, 0.0, 0.001], rtol=1e-6)  # > max: invalid
    with pytest.raises(InputError):
        rgbd_from_arrays(0.0, color[:2], depth, 0.001, intr)
    assert math.isfinite(float(f.depth_m.max()))


def test_fly_replay_source_against_the_fake_autopilot(sim_bag, tmp_path: Path) -> None:
    """``skyscout fly --source replay:BAG --mission hover`` end to end against the fake ArduPilot."""
    from skyscout.tools.fly_live import run_fly_live

    from ardupilot_fake import FakeArduPilot

    bag_dir, _, t_live, _, _ = sim_bag
    fake = FakeArduPilot("tcp", prearm_delay_s=0.3, vision_timeout_s=0.6)
    try:
        settings = _settings(tmp_path, f"hardware.mavlink.connection={fake.url}", "hardware.mavlink.heartbeat_hz=5",
                             "hardware.mavlink.ready_timeout_s=5", "hardware.mavlink.land_timeout_s=10",
                             "hardware.fly.hover_s=0.3", "mission.takeoff_altitude_m=0.5",
                             "hardware.fly.replay_speed=1.0",
                             "hardware.fly.max_pose_age_s=2")  # the flow, not real time (shared machine)
        result = run_fly_live(settings, f"replay:{bag_dir}", "hover")
        assert result["ready"] and result["armed_ever"] and result["landed"], result
        # the mission ends (done) once the vehicle is down, or the bag ends first and skyscout lands it
        assert result["phase"] == "done" or result["frames"] == len(t_live), result
        assert result["frames"] > 40 and result["frames_lost"] == 0
        commands = [c for c, r in fake.commands if r == 0]
        assert 400 in commands and 22 in commands  # ARM_DISARM and NAV_TAKEOFF accepted
        assert fake.dropped_odometry == 0 and len(fake.odometry) == result["poses_sent"]
        assert fake.odometry_rate_hz(window_s=1.0) >= 30.0 and result["pose_rate_hz"] >= 30.0
        run = Path(result["run_dir"])
        assert (run / "estimate.tum").stat().st_size > 0 and (run / "summary.json").is_file()
        assert "armed" in (run / "events.jsonl").read_text()
    finally:
        fake.close()


def test_fly_cli_explore_mission_over_replay(sim_bag, tmp_path: Path) -> None:
    from skyscout.cli import app

    from ardupilot_fake import FakeArduPilot

    bag_dir = sim_bag[0]
    fake = FakeArduPilot("tcp", prearm_delay_s=0.3, vision_timeout_s=0.6)
    try:
        sets = [f"run.runs_dir={tmp_path / 'runs'}", "hardware.fly.replay_speed=1.0",
                "hardware.mavlink.ready_timeout_s=5", "hardware.fly.max_pose_age_s=2"]
        args = ["fly", "--connect", fake.url, "--source", f"replay:{bag_dir}", "--mission", "explore", "--json"]
        for s in sets:
            args += ["--set", s]
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 0, res.output
        out = json.loads(res.stdout.strip().splitlines()[-1])
        assert out["mission"] == "explore" and out["ready"] and out["armed_ever"] and out["landed"]
        assert out["phase"] in ("takeoff", "spin")  # the bag (2 s) ends during the mission: skyscout lands
        assert fake.dropped_odometry == 0 and out["pose_rate_hz"] >= 30.0
    finally:
        fake.close()


def test_fly_cli_rejects_unknown_sources_and_missions(tmp_path: Path) -> None:
    from skyscout.cli import app

    res = CliRunner().invoke(app, ["fly", "--source", "webcam", "--connect", "tcp:127.0.0.1:9"])
    assert isinstance(res.exception, InputError) and "replay:BAG" in str(res.exception)
    res = CliRunner().invoke(app, ["fly", "--source", "replay:/x", "--mission", "dance"])
    assert isinstance(res.exception, InputError) and "explore" in str(res.exception)
    res = CliRunner().invoke(app, ["fly", "--source", f"replay:{tmp_path / 'missing'}", "--connect", "tcp:127.0.0.1:9"])
    assert isinstance(res.exception, InputError) and "no such bag" in str(res.exception)


def test_fly_stops_the_mission_and_lands_when_the_vehicle_refuses(sim_bag, tmp_path: Path) -> None:
    """The vehicle refuses the take-off after arming: the runner records the refusal (with the vehicle's
    reason), lands and reports instead of crashing out."""
    from skyscout.tools.fly_live import run_fly_live

    from ardupilot_fake import FakeArduPilot

    fake = FakeArduPilot("tcp", prearm_delay_s=0.3, vision_timeout_s=0.6, refuse_takeoff=True)
    try:
        settings = _settings(tmp_path, f"hardware.mavlink.connection={fake.url}", "hardware.mavlink.ready_timeout_s=5",
                             "hardware.fly.replay_speed=1.0", "hardware.fly.max_pose_age_s=2")
        result = run_fly_live(settings, f"replay:{sim_bag[0]}", "explore")
        assert "take-off refused" in result["error"] and "throttle too low" in result["error"]
        assert result["armed_ever"] and result["landed"] and not fake.armed
        assert "mission_error" in (Path(result["run_dir"]) / "events.jsonl").read_text()
    finally:
        fake.close()


def test_a_fly_that_fails_still_writes_its_estimate_events_and_summary(sim_bag, tmp_path: Path) -> None:
    """The vehicle never passes its pre-arm checks: ``fly`` raises the readiness error, and the run folder
    still holds the poses it sent, the autopilot's events and a summary naming the error."""
    from skyscout.errors import AutopilotError
    from skyscout.tools.fly_live import run_fly_live

    from ardupilot_fake import FakeArduPilot

    fake = FakeArduPilot("tcp", prearm_delay_s=1e6)
    try:
        settings = _settings(tmp_path, f"hardware.mavlink.connection={fake.url}",
                             "hardware.mavlink.ready_timeout_s=1.5", "hardware.fly.replay_speed=1.0",
                             "hardware.fly.max_pose_age_s=2")
        with pytest.raises(AutopilotError, match="not ready to arm.*pre-arm"):
            run_fly_live(settings, f"replay:{sim_bag[0]}", "hover")
    finally:
        fake.close()
    run_dir = (tmp_path / "runs" / "latest").resolve()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert "not ready to arm" in summary["error"] and not summary["ready"] and not summary["armed_ever"]
    assert summary["poses_sent"] > 10
    assert len((run_dir / "estimate.tum").read_text().splitlines()) >= summary["poses_sent"] - 2
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    kinds = [e["event"] for e in events]
    assert "error" in kinds and "link_up" in kinds


def test_pose_relay_sends_fresh_states_only() -> None:
    """The relay carries the fused state forward to the present, and sends nothing lost or stale."""
    import time

    from skyscout.fusion.kalman import FusedState
    from skyscout.tools.fly_live import PoseRelay, extrapolate

    z3 = np.zeros(3)
    state = FusedState(10.0, np.array([1.0, 2.0, 1.0]), np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.0, 0.2]),
                       np.array([0.0, 0.0, 0.3]), np.array([0.0, 0.0, 0.1]), z3, np.zeros(18), 2)
    e = extrapolate(state, 12.0)
    np.testing.assert_allclose(e.position_m, [2.0, 2.0, 1.4])  # p + v dt + a dt^2 / 2
    np.testing.assert_allclose(e.velocity_m_s, [0.5, 0.0, 0.4])
    assert e.euler_rad[2] == pytest.approx(0.5) and e.t == 12.0

    class Sink:
        def __init__(self) -> None:
            self.poses = []

        def send_vision_pose(self, pose) -> None:
            self.poses.append(pose)

    clock = {"t": 10.1}
    sink = Sink()
    relay = PoseRelay(sink, 100.0, lambda: clock["t"], max_age_s=0.25)
    try:
        time.sleep(0.1)
        assert sink.poses == []  # nothing published yet
        relay.publish(state)
        deadline = time.monotonic() + 3.0
        while len(sink.poses) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        p = sink.poses[-1]
        assert p.t == pytest.approx(10.1) and p.reset_counter == 2
        np.testing.assert_allclose(p.position_m, [1.05, 2.0, 1.001])
        relay.publish(None)  # lost
        time.sleep(0.05)
        n = len(sink.poses)
        time.sleep(0.1)
        assert len(sink.poses) == n
        relay.publish(state)
        clock["t"] = 10.5  # the stack has fallen 0.5 s behind its sensors: stale
        stale0 = relay.stale
        time.sleep(0.05)
        n = len(sink.poses)
        time.sleep(0.1)
        assert len(sink.poses) == n and relay.stale > stale0
    finally:
        relay.close()


def test_live_streams_are_put_in_stamp_order() -> None:
    from skyscout.tools.fly_live import reorder

    # a camera frame arrives 30 ms after capture, IMU samples at once
    arrivals = [ImuSample(1.000, [0, 0, 0], [0, 0, 9.81]), ImuSample(1.010, [0, 0, 0], [0, 0, 9.81]),
                RangeSample(1.020, 1.0), ImuSample(1.030, [0, 0, 0], [0, 0, 9.81]),
                RangeSample(1.005, 1.1),  # late
                ImuSample(1.100, [0, 0, 0], [0, 0, 9.81])]
    out = list(reorder(iter(arrivals), 0.05))
    assert [m.t for m in out] == [1.000, 1.005, 1.010, 1.020, 1.030, 1.100]
    consumed = []

    def stream():
        for m in arrivals + [ImuSample(1.2, [0, 0, 0], [0, 0, 9.81])]:
            consumed.append(m.t)
            yield m

    first = next(reorder(stream(), 0.05))
    assert first.t == 1.0 and consumed[-1] == 1.100  # released once a message 50 ms newer arrived
