"""The one loop: any sensor source through the NavStack and a mission into any flight controller and recorder.

Per sensor step (a physics step of the simulator, one stamp of a bag, one live message)::

    estimation  every message into the NavStack, in arrival order (§4.1-4.3)
    vision      the fused pose to the flight controller as external navigation (§4.3)
    mission     on its schedule, one step from the pose the stack plans from (§5.2.2)
    record      what the run keeps

``explore`` (simulator), ``fly`` (a real vehicle over MAVLink) and ``replay`` (a bag, no vehicle) are
configurations of ``run_loop``: a ``SensorSource``, a ``VisionLink``, a ``LoopMission`` with its
``Schedule``, and a ``Recorder``. The loop reads no clock; pacing is the source's business.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from skyscout.messages import GroundTruth, Message, RgbdFrame

if TYPE_CHECKING:
    from skyscout.stack import FrameOutput, NavStack, PlanningPose


@dataclass(frozen=True)
class SensorStep:
    """One step of a source: its messages in arrival order, on the source clock (``t``, seconds).

    ``index`` counts steps from 1 (the physics step index in the simulator); ``groundtruth`` is the truth the
    source has at this step without extra work (the simulator's on vision, recording and camera steps; a
    bag's recorded ground truth), None otherwise and on a real vehicle."""

    t: float
    index: int
    messages: tuple[Message, ...]
    groundtruth: GroundTruth | None = None


class SensorSource(Protocol):
    """Where sensor steps come from: the simulator, a bag, a live camera and microcontroller."""

    def __iter__(self) -> Iterator[SensorStep]:
        """Steps in time order until the source ends."""
        ...

    def truth(self) -> GroundTruth | None:
        """The truth at the current step (computed when needed in the simulator); None without one."""
        ...

    @property
    def stopped(self) -> str | None:
        """Why the source cannot go on after this step (the simulated vehicle crashed), else None."""
        ...


class VisionLink(Protocol):
    """The flight controller's external-navigation input."""

    def send(self, step: SensorStep, stack: NavStack) -> None:
        """After the step's estimation: hand the stack's pose on (never a lost frame's)."""
        ...


class PhaseLike(Protocol):
    @property
    def value(self) -> str: ...


class LoopMission(Protocol):
    """What the loop drives: ``Mission`` (§5.2.2), the hover of ``fly``, or ``fly``'s readiness gate."""

    @property
    def phase(self) -> PhaseLike:
        """The current phase; ``"done"`` ends the loop."""
        ...

    def step(self, t: float, position_m: np.ndarray | None, yaw_rad: float, lost: bool) -> None:
        """One mission step at ``t`` from the pose the stack plans from (None before the fusion starts)."""
        ...


class Schedule(Protocol):
    def due(self, step: SensorStep) -> bool:
        """Does the mission step on this sensor step?"""
        ...


@dataclass
class EverySteps:
    """Every ``n``-th step by index: the simulator's fixed physics rate (100 Hz missions at 1 kHz: n = 10)."""

    n: int

    def due(self, step: SensorStep) -> bool:
        return step.index % self.n == 0


@dataclass
class AtRate:
    """At most ``rate_hz`` on the source clock: live and replayed sources without a fixed step."""

    rate_hz: float
    _next_t: float = -np.inf

    def due(self, step: SensorStep) -> bool:
        if step.t < self._next_t:
            return False
        self._next_t = step.t + 1.0 / self.rate_hz
        return True


class Recorder(Protocol):
    """What a run keeps (logs, counters, live views); it may read the stack, the mission and the source."""

    def on_frame(self, step: SensorStep, frame: RgbdFrame, out: FrameOutput) -> None:
        """Right after the stack processed an RGB-D frame."""
        ...

    def on_step(self, step: SensorStep, pose: PlanningPose | None) -> None:
        """At the end of every step; ``pose`` is what the mission stepped from (None: not a mission step)."""
        ...


@dataclass(frozen=True)
class LoopEnd:
    """Why the loop ended (``"source ended"``, ``"mission done"``, or the source's ``stopped`` reason) and
    the last step's time on the source clock (None when the source gave no step)."""

    reason: str
    t: float | None
    steps: int


def run_loop(source: SensorSource, stack: NavStack, *, link: VisionLink | None = None,
             mission: LoopMission | None = None, schedule: Schedule | None = None,
             recorder: Recorder | None = None) -> LoopEnd:
    """Drive ``source`` through ``stack`` (and ``mission`` on ``schedule``) into ``link`` and ``recorder``."""
    if mission is not None and schedule is None:
        raise ValueError("a mission needs a schedule")
    t: float | None = None
    n = 0
    for step in source:
        t, n = step.t, n + 1
        truth = None if step.groundtruth is None else step.groundtruth.T_world_body
        for m in step.messages:
            out = stack.on_message(m, truth)  # §4.1-4.3 estimation, in arrival order
            if out is not None and recorder is not None and isinstance(m, RgbdFrame):  # a frame's output
                recorder.on_frame(step, m, out)
        if link is not None:
            link.send(step, stack)  # §4.3 the fused pose as the flight controller's external navigation
        if source.stopped is not None:
            return LoopEnd(source.stopped, t, n)
        pose = None
        if mission is not None and schedule is not None and schedule.due(step):
            gt = source.truth() if stack.estimator == "groundtruth" else None
            pose = stack.planning_pose(step.t, None if gt is None else gt.T_world_body)
            mission.step(step.t, pose.position_m, pose.yaw_rad, stack.lost)  # §5.2.2 the mission's step
        if recorder is not None:
            recorder.on_step(step, pose)
        if mission is not None and mission.phase.value == "done":
            return LoopEnd("mission done", t, n)
    return LoopEnd("source ended", t, n)
