"""The Autopilot Protocol: what the stack asks of a flight controller, simulated or real (MAVLink)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from skyscout.messages import PoseEstimate


class FlightMode(enum.Enum):
    DISARMED = "disarmed"
    ARMED = "armed"  # on the ground, motors idling
    TAKEOFF = "takeoff"
    GUIDED = "guided"
    LAND = "land"


@dataclass(frozen=True)
class AutopilotEvent:
    """Something the flight controller reports (mode change, failsafe, refusal)."""

    t: float
    kind: str
    detail: str = ""


@dataclass(frozen=True)
class AutopilotState:
    """The flight controller's own belief (never ground truth), world ENU."""

    t: float
    mode: FlightMode
    armed: bool
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    yaw_rad: float
    target_m: np.ndarray | None = None
    vision_age_s: float = float("inf")
    events: tuple[AutopilotEvent, ...] = field(default=())

    @property
    def flying(self) -> bool:
        return self.mode in (FlightMode.TAKEOFF, FlightMode.GUIDED, FlightMode.LAND)


@runtime_checkable
class Autopilot(Protocol):
    """A flight controller fed by external navigation (vision poses) and commanded by position targets."""

    def arm(self) -> None:
        """Arm the motors; raises AutopilotError when the vehicle is not ready."""

    def takeoff(self, altitude_m: float) -> None:
        """Climb vertically to ``altitude_m`` above the take-off point."""

    def goto(self, position_m: np.ndarray, yaw_rad: float) -> None:
        """Fly to a world ENU position target (3,) and hold it, facing ``yaw_rad``."""

    def land(self) -> None:
        """Descend where the vehicle believes it is and disarm on touchdown."""

    def send_vision_pose(self, pose: PoseEstimate) -> None:
        """External navigation input: the pose estimate of the stack (never a lost frame)."""

    def state(self) -> AutopilotState:
        """The autopilot's current belief and mode."""

    def at_target(self, radius_m: float | None = None) -> bool:
        """True when the vehicle is within the radius (default: the waypoint radius) of its target and nearly
        still."""
