"""``skyscout replay BAG``: the estimation side of the NavStack (§4.1-4.3) on a recorded ROS 1 or ROS 2 bag.

Messages are fed in the bag's order, grouped by equal stamp: one group is what one sensor step of the live
runner saw (``sim fly --record`` writes each physics step's IMU, range and camera messages with one stamp and
that step's ground truth), so a bag recorded from the simulator replays to the live run's estimate. The first
frame starts the SLAM at the ground-truth pose when the bag has one (the known take-off pose, as the live
runner does), else at the world origin (the world is the take-off pose: docs/design.md).

Output, like a flight's run folder: ``config.yaml``, ``events.jsonl``, ``groundtruth.tum`` (if the bag has
ground truth), ``estimate.tum`` (the fused pose, world ENU / body FLU, at every frame), ``trajectory.csv``
and ``summary.json``.
"""

from __future__ import annotations

import csv
import logging
import math
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from skyscout.config import Settings
from skyscout.errors import InputError
from skyscout.loop import SensorStep, run_loop
from skyscout.messages import GroundTruth, ImuSample, Message, PoseEstimate, RangeSample, RgbdFrame
from skyscout.runs import RunFolder, tum_line
from skyscout.stack import FrameOutput, NavStack, PlanningPose

log = logging.getLogger(__name__)

TOPIC_KINDS = ("color_image", "depth_image", "camera_info", "rangefinder", "imu", "tf", "groundtruth_odom")


def parse_topic_overrides(items: list[str] | None, settings: Settings) -> Any:
    """``hardware.replay`` topics with ``KIND=/topic`` overrides -> ``BagTopics``; InputError naming a bad item."""
    from pydantic import ValidationError

    from skyscout.sources.rosbag import BagTopics

    names = settings.hardware.replay.model_dump()
    for item in items or []:
        kind, sep, topic = item.partition("=")
        kind = kind.strip()
        if not sep or kind not in TOPIC_KINDS:
            raise InputError(f"--topics '{item}': expected KIND=/topic with KIND one of {', '.join(TOPIC_KINDS)}")
        names[kind] = topic.strip()
    try:
        return BagTopics(**names)
    except ValidationError as exc:
        raise InputError(f"--topics: {exc.errors()[0]['msg']}") from None


def resolve_bag(path: Path) -> Path:
    """A bag path, or a run folder holding ``bag/`` (what ``sim fly --record`` writes)."""
    path = Path(path)
    if path.is_dir() and not (path / "metadata.yaml").is_file() and (path / "bag").is_dir():
        return path / "bag"
    return path


def step_groups(messages: Iterable[Message]) -> Iterator[list[Message]]:
    """Consecutive messages with equal stamps, as lists (one live sensor step each)."""
    group: list[Message] = []
    for m in messages:
        if group and m.t != group[0].t:
            yield group
            group = []
        group.append(m)
    if group:
        yield group


class BagSource:
    """A bag as a ``SensorSource`` (skyscout.loop): one step per stamp, carrying the bag's ground truth of that
    stamp when it has one, until ``max_time_s`` after the first stamp."""

    def __init__(self, messages: Iterable[Message], max_time_s: float | None = None) -> None:
        self._messages, self.max_time_s = messages, max_time_s
        self._gt: GroundTruth | None = None

    def __iter__(self) -> Iterator[SensorStep]:
        t_first: float | None = None
        for k, group in enumerate(step_groups(self._messages), 1):
            t = group[0].t
            t_first = t if t_first is None else t_first
            if self.max_time_s is not None and t - t_first > self.max_time_s:
                return
            self._gt = next((m for m in group if isinstance(m, GroundTruth)), None)
            yield SensorStep(t, k, tuple(group), self._gt)

    def truth(self) -> GroundTruth | None:
        return self._gt

    @property
    def stopped(self) -> str | None:
        return None


@dataclass
class EstimateLog:
    """What the stack estimated, one row per RGB-D frame: the fused pose for the autopilot (None before the
    fusion starts) and whether the SLAM lost that frame."""

    t: list[float] = field(default_factory=list)
    poses: list[PoseEstimate | None] = field(default_factory=list)
    lost: list[bool] = field(default_factory=list)


class _ReplayRecorder:
    """Per frame the pose the autopilot would be sent (and a ``frame_lost`` event); per step the message
    counts and the bag's ground truth (``groundtruth.tum``)."""

    def __init__(self, run: RunFolder, stack: NavStack) -> None:
        self.run, self.stack = run, stack
        self.est = EstimateLog()
        self.gt_t: list[float] = []
        self.gt_T: list[np.ndarray] = []
        self.counts = {"imu": 0, "range": 0, "frames": 0, "groundtruth": 0}

    def on_frame(self, step: SensorStep, frame: RgbdFrame, out: FrameOutput) -> None:
        self.est.t.append(frame.t)
        self.est.lost.append(out.lost)
        self.est.poses.append(self.stack.pose_for_autopilot(frame.t))
        self.counts["frames"] += 1
        if out.lost:
            self.run.event(frame.t, "frame_lost")

    def on_step(self, step: SensorStep, pose: PlanningPose | None) -> None:
        for m in step.messages:
            if isinstance(m, GroundTruth):
                self.counts["groundtruth"] += 1
                self.gt_t.append(m.t)
                self.gt_T.append(m.T_world_body)
                self.run.pose(m.t, m.T_world_body)
            elif isinstance(m, ImuSample):
                self.counts["imu"] += 1
            elif isinstance(m, RangeSample):
                self.counts["range"] += 1


def run_replay(bag: Path, settings: Settings, topics: Any = None, *, max_time_s: float | None = None,
               runs_name: str = "replay") -> dict[str, Any]:
    """Replay ``bag`` through a NavStack; write ``runs/<name>-<UTC>/`` and return summary.json's object."""
    from skyscout.sources.rosbag import BagReader

    if max_time_s is not None and not max_time_s > 0:
        raise InputError(f"--max-time must be more than 0 bag seconds, not {max_time_s:g}")
    bag = resolve_bag(bag)
    if topics is None:
        topics = parse_topic_overrides(None, settings)
    reader = BagReader(bag, topics)
    run = RunFolder(settings.run.runs_dir, runs_name, settings)
    run.event(0.0, "start", bag=str(bag), topics=topics.model_dump())
    stack = NavStack(settings, estimator="full")
    recorder = _ReplayRecorder(run, stack)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    try:
        run_loop(BagSource(reader, max_time_s), stack, recorder=recorder)  # estimate: no vehicle, no mission
    finally:
        stack.close()
    wall_s, cpu_s = time.perf_counter() - wall0, time.process_time() - cpu0
    if recorder.counts["frames"] == 0:
        err = InputError(f"bag {bag} has no RGB-D frames on {topics.color_image} + {topics.depth_image} + "
                         f"{topics.camera_info}: name the topics with --topics KIND=/topic")
        run.event(0.0, "error", detail=str(err), type=type(err).__name__)  # the folder says why it is empty
        run.close()
        raise err
    summary = _write(run, recorder.est, np.array(recorder.gt_t), np.array(recorder.gt_T).reshape(-1, 4, 4),
                     recorder.counts, bag, reader.stats, wall_s, cpu_s)  # evaluate, write
    run.close()
    return summary


def _write(run: RunFolder, est: EstimateLog, gt_t: np.ndarray, gt_T: np.ndarray, counts: dict[str, int],
           bag: Path, bag_stats: dict[str, int], wall_s: float, cpu_s: float) -> dict[str, Any]:
    from skyscout.metrics.trajectory import associate_times, ate

    p = run.path
    with open(p / "estimate.tum", "w") as fh:
        for pose in est.poses:
            if pose is not None:
                fh.write(tum_line(pose.t, pose.T_world_body))
    with open(p / "trajectory.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "x_est", "y_est", "z_est", "yaw_est", "lost"])
        for t, pose, lost in zip(est.t, est.poses, est.lost, strict=True):
            if pose is None:
                w.writerow([f"{t:.6f}", "", "", "", "", int(lost)])
            else:
                T = pose.T_world_body
                w.writerow([f"{t:.6f}", *(f"{v:.6f}" for v in T[:3, 3]), f"{math.atan2(T[1, 0], T[0, 0]):.6f}",
                            int(lost)])
    have = [i for i, pose in enumerate(est.poses) if pose is not None]
    ate_m = None
    if len(gt_t) and have:
        t_est = np.array([est.t[i] for i in have])
        T_est = np.array([pose.T_world_body for pose in est.poses if pose is not None])  # in the order of have
        i_e, i_r = associate_times(t_est, gt_t, 0.02)
        if len(i_e):
            ate_m = ate(T_est[i_e], gt_T[i_r], align=False)[0]
    n_lost = int(sum(est.lost))
    summary = {
        "run_dir": str(p),
        "bag": str(bag),
        "messages": counts,
        "bag_stats": dict(bag_stats),
        "frames": len(est.t),
        "frames_lost": n_lost,
        "tracked_ratio": round(1.0 - n_lost / max(len(est.t), 1), 4),
        "estimates": len(have),
        "duration_s": round(est.t[-1] - est.t[0], 3) if est.t else 0.0,
        "ate_m": None if ate_m is None else round(ate_m, 4),
        "wall_time_s": round(wall_s, 3),
        "cpu_time_s": round(cpu_s, 3),
    }
    run.write_json("summary.json", summary)
    log.info("replay of %s: %d frames (%d lost), ATE %s m; run folder %s", bag, len(est.t), n_lost,
             "n/a" if ate_m is None else f"{ate_m:.3f}", p)
    return summary
