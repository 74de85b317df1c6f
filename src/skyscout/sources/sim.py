"""The simulator's RGB-D camera stream as a data source, with the exact camera pose for every frame.

A scripted flight (the autopilot flies on ground-truth vision, so the path does not depend on the
estimator under test) renders the camera; each frame comes with ``T_world_camera``, the true pose of the
camera's optical frame (x right, y down, z forward) in the world (ENU).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from skyscout.config import Settings
from skyscout.flight import FlightResult, fly_waypoints
from skyscout.messages import GroundTruth, Message, RgbdFrame
from skyscout.rig import T_body_camera
from skyscout.sim.scene import Scene


@dataclass(frozen=True)
class SimCameraSample:
    """One rendered frame and the true ``T_world_camera`` (4, 4) at its timestamp."""

    frame: RgbdFrame
    T_world_camera: np.ndarray


def fly_camera(
    scene: Scene,
    settings: Settings,
    waypoints_m: np.ndarray,
    on_sample: Callable[[SimCameraSample], None],
    *,
    max_time_s: float = 600.0,
    hold_s: float = 0.5,
) -> FlightResult:
    """Fly ``waypoints_m`` (N, 3) and hand every camera frame to ``on_sample`` as it is rendered.

    Frames are consumed online (a 60 s flight at 640x480 is ~4 GB of frames, too much to keep).
    """
    T_bc = T_body_camera(settings.rig)

    def on_messages(msgs: list[Message]) -> None:
        gt = msgs[-1]
        assert isinstance(gt, GroundTruth)
        for m in msgs:
            if isinstance(m, RgbdFrame):
                on_sample(SimCameraSample(m, gt.T_world_body @ T_bc))

    return fly_waypoints(scene, settings, waypoints_m, render=True, on_messages=on_messages,
                         hold_s=hold_s, max_time_s=max_time_s)
