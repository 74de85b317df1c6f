"""The one loop (skyscout.loop): order of the stages, schedules, and why it ends."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import pytest

from skyscout.loop import AtRate, EverySteps, SensorStep, run_loop
from skyscout.messages import CameraIntrinsics, GroundTruth, ImuSample, RgbdFrame
from skyscout.planning.safety import StopDecision
from skyscout.stack import FrameOutput, PlanningPose

INTR = CameraIntrinsics(4, 3, 2.0, 2.0, 1.5, 1.0)


def _frame(t: float) -> RgbdFrame:
    return RgbdFrame(t, np.zeros((3, 4, 3), np.uint8), np.ones((3, 4), np.float32), INTR)


def _imu(t: float) -> ImuSample:
    return ImuSample(t, [0.0, 0.0, 0.0], [0.0, 0.0, 9.81])


@dataclass
class _Source:
    steps: list[SensorStep]
    crash_at: float | None = None
    truths: int = 0
    _t: float = 0.0

    def __iter__(self) -> Iterator[SensorStep]:
        for s in self.steps:
            self._t = s.t
            yield s

    def truth(self) -> GroundTruth:
        self.truths += 1
        T = np.eye(4)
        T[:3, 3] = [self._t, 0.0, 1.0]
        return GroundTruth(self._t, T, np.zeros(3))

    @property
    def stopped(self) -> str | None:
        return "crash" if self.crash_at is not None and self._t >= self.crash_at else None


@dataclass
class _Stack:
    """Records what the loop asks; a frame is lost when its stamp is a whole second."""

    calls: list[tuple] = field(default_factory=list)
    estimator: str = "full"
    lost: bool = False

    def on_message(self, msg: object, T_world_body_true: np.ndarray | None = None) -> FrameOutput | None:
        self.calls.append(("msg", type(msg).__name__, getattr(msg, "t", None)))
        if isinstance(msg, RgbdFrame):
            self.lost = float(msg.t).is_integer()
            return FrameOutput(None, self.lost, StopDecision(msg.t, False, False, np.inf, 0))
        return None

    def planning_pose(self, t: float, T_world_body_true: np.ndarray | None = None) -> PlanningPose:
        self.calls.append(("pose", t, None if T_world_body_true is None else float(T_world_body_true[0, 3])))
        return PlanningPose(np.array([t, 0.0, 1.0]), 0.5)


class _Link:
    def __init__(self, stack: _Stack) -> None:
        self.stack = stack

    def send(self, step: SensorStep, stack: object) -> None:
        self.stack.calls.append(("link", step.t))


@dataclass(frozen=True)
class _Phase:
    value: str


class _Mission:
    def __init__(self, stack: _Stack, done_at: float = np.inf) -> None:
        self.stack, self.done_at = stack, done_at
        self.phase = _Phase("fly")

    def step(self, t: float, position_m: np.ndarray | None, yaw_rad: float, lost: bool) -> None:
        self.stack.calls.append(("mission", t, lost))
        if t >= self.done_at:
            self.phase = _Phase("done")


class _Recorder:
    def __init__(self, stack: _Stack) -> None:
        self.stack = stack

    def on_frame(self, step: SensorStep, frame: RgbdFrame, out: FrameOutput) -> None:
        self.stack.calls.append(("frame", frame.t, out.lost))

    def on_step(self, step: SensorStep, pose: PlanningPose | None) -> None:
        self.stack.calls.append(("step", step.t, pose is not None))


def _steps(n: int) -> list[SensorStep]:
    """Steps at 0.25 s: an IMU sample each, a frame on every second one."""
    out = []
    for k in range(1, n + 1):
        t = 0.25 * k
        out.append(SensorStep(t, k, (_imu(t), _frame(t)) if k % 2 == 0 else (_imu(t),)))
    return out


def test_each_step_runs_estimation_then_the_link_then_the_mission_then_the_recorder() -> None:
    stack = _Stack()
    end = run_loop(_Source(_steps(4)), stack, link=_Link(stack), mission=_Mission(stack),  # type: ignore[arg-type]
                   schedule=EverySteps(2), recorder=_Recorder(stack))
    assert end.reason == "source ended" and end.t == 1.0 and end.steps == 4
    assert stack.calls[:3] == [("msg", "ImuSample", 0.25), ("link", 0.25), ("step", 0.25, False)]
    assert stack.calls[3:10] == [("msg", "ImuSample", 0.5), ("msg", "RgbdFrame", 0.5), ("frame", 0.5, False),
                                 ("link", 0.5), ("pose", 0.5, None), ("mission", 0.5, False), ("step", 0.5, True)]
    assert ("mission", 1.0, True) in stack.calls  # the mission sees the stack's loss of the latest frame
    assert [c[1] for c in stack.calls if c[0] == "mission"] == [0.5, 1.0]  # every 2nd step


def test_the_groundtruth_estimator_plans_from_the_sources_truth_only_on_mission_steps() -> None:
    stack = _Stack(estimator="groundtruth")
    source = _Source(_steps(6))
    run_loop(source, stack, mission=_Mission(stack), schedule=EverySteps(3))  # type: ignore[arg-type]
    assert [c for c in stack.calls if c[0] == "pose"] == [("pose", 0.75, 0.75), ("pose", 1.5, 1.5)]
    assert source.truths == 2


def test_a_stopped_source_ends_the_loop_after_the_link_and_before_the_mission() -> None:
    stack = _Stack()
    end = run_loop(_Source(_steps(8), crash_at=1.0), stack, link=_Link(stack), mission=_Mission(stack),  # type: ignore[arg-type]
                   schedule=EverySteps(1))
    assert end.reason == "crash" and end.t == 1.0
    assert stack.calls[-1] == ("link", 1.0) and ("mission", 1.0, True) not in stack.calls


def test_a_done_mission_ends_the_loop_on_that_step() -> None:
    stack = _Stack()
    end = run_loop(_Source(_steps(8)), stack, mission=_Mission(stack, done_at=1.25), schedule=EverySteps(1),  # type: ignore[arg-type]
                   recorder=_Recorder(stack))
    assert end.reason == "mission done" and end.t == 1.25 and end.steps == 5
    assert stack.calls[-1] == ("step", 1.25, True)  # the step is recorded before the loop ends


def test_a_mission_needs_a_schedule() -> None:
    with pytest.raises(ValueError, match="schedule"):
        run_loop(_Source([]), _Stack(), mission=_Mission(_Stack()))  # type: ignore[arg-type]


def test_at_rate_steps_at_most_at_its_rate_on_the_source_clock() -> None:
    rate = AtRate(4.0)  # every 0.25 s
    times = np.arange(0.0, 2.0, 0.1)
    due = [round(float(t), 1) for t in times if rate.due(SensorStep(float(t), 0, ()))]
    assert due == [0.0, 0.3, 0.6, 0.9, 1.2, 1.5, 1.8]  # the first step, then the first at or after +0.25 s
