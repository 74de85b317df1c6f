"""RGB-D frame sources for the SLAM runners: a Protocol plus an explicit registry.

A source pushes ``(RgbdFrame, T_world_camera or None)`` to a consumer (the simulator renders inside its
own loop, so every source is driven the same way: ``source.run(consumer)``). The consumer returns False to
stop early. Ground truth is the pose of the camera's optical frame; after ``run``, ``groundtruth()``
gives all reference poses the source knows (TUM: the whole groundtruth.txt).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from skyscout.config import Settings
from skyscout.errors import InputError
from skyscout.messages import GroundTruth, RgbdFrame
from skyscout.rig import T_body_camera

log = logging.getLogger(__name__)

Consumer = Callable[[RgbdFrame, np.ndarray | None], bool]
SIM_PREFIX = "sim:"


class FrameSource(Protocol):
    """Pushes frames to a consumer; knows its ground truth and describes itself."""

    def run(self, consumer: Consumer) -> None: ...

    def groundtruth(self) -> tuple[np.ndarray, np.ndarray]:
        """(M,) times and (M, 4, 4) T_world_camera of the reference (empty when there is none)."""
        ...

    def describe(self) -> dict[str, Any]: ...


class TumFrames:
    """A TUM RGB-D folder (rgb.txt, depth.txt, optional groundtruth.txt and camera.txt)."""

    def __init__(self, path: Path, settings: Settings, max_frames: int | None = None) -> None:
        from skyscout.sources.tum import TumRgbdReader

        self.reader = TumRgbdReader(path, max_frames=max_frames)
        self.intrinsics = self.reader.intrinsics

    def run(self, consumer: Consumer) -> None:
        for frame in self.reader:
            if consumer(frame, self.reader.groundtruth(frame.t)) is False:
                break

    def groundtruth(self) -> tuple[np.ndarray, np.ndarray]:
        return self.reader.gt_times, self.reader.gt_poses

    def describe(self) -> dict[str, Any]:
        return {"kind": "tum", "path": str(self.reader.folder), **self.reader.stats}


class BagFrames:
    """A ROS 1/2 bag with the topics ``skyscout sim fly --record`` writes (ground truth from /groundtruth)."""

    def __init__(self, path: Path, settings: Settings, max_frames: int | None = None) -> None:
        self.path = path
        self._T_bc = T_body_camera(settings.rig)
        self._times: list[float] = []
        self._poses: list[np.ndarray] = []
        self._stats: dict[str, Any] = {}

    def run(self, consumer: Consumer) -> None:
        from skyscout.sources.rosbag import BagReader

        reader = BagReader(self.path)
        last_gt: np.ndarray | None = None
        for msg in reader:
            if isinstance(msg, GroundTruth):
                last_gt = msg.T_world_body @ self._T_bc
                self._times.append(msg.t)
                self._poses.append(last_gt)
            elif isinstance(msg, RgbdFrame):
                if consumer(msg, None) is False:
                    break
        self._stats = dict(reader.stats)

    def groundtruth(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self._times), np.array(self._poses).reshape(-1, 4, 4)

    def describe(self) -> dict[str, Any]:
        return {"kind": "bag", "path": str(self.path), **self._stats}


class SimFrames:
    """``sim:<scene>``: a scripted flight (the scene's survey path, or ``waypoints_m``) rendering the camera."""

    def __init__(self, scene: str, settings: Settings, waypoints_m: np.ndarray | None = None,
                 max_time_s: float = 600.0) -> None:
        from skyscout.sim.scene import load_scene
        from skyscout.tools.fly import default_waypoints

        self.scene = load_scene(scene)
        self.settings = settings
        self.waypoints_m = default_waypoints(self.scene) if waypoints_m is None else np.asarray(waypoints_m, float)
        self.max_time_s = max_time_s
        self._times: list[float] = []
        self._poses: list[np.ndarray] = []
        self.crashed = False

    def run(self, consumer: Consumer) -> None:
        from skyscout.sources.sim import SimCameraSample, fly_camera

        class _Stop(Exception):
            pass

        def on_sample(s: SimCameraSample) -> None:
            self._times.append(s.frame.t)
            self._poses.append(s.T_world_camera)
            if consumer(s.frame, s.T_world_camera) is False:
                raise _Stop

        try:
            self.crashed = fly_camera(self.scene, self.settings, self.waypoints_m, on_sample,
                                      max_time_s=self.max_time_s).crashed
        except _Stop:
            pass

    def groundtruth(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self._times), np.array(self._poses).reshape(-1, 4, 4)

    def describe(self) -> dict[str, Any]:
        return {"kind": "sim", "scene": self.scene.name, "seed": self.settings.run.seed, "crashed": self.crashed}


def _realsense(spec: str, settings: Settings, max_frames: int | None) -> FrameSource:
    """``realsense`` (live) or ``realsense:FILE.bag`` (its recording) through pyrealsense2."""
    from skyscout.sources.realsense import RealsenseFrames

    return RealsenseFrames(spec, settings, max_frames)


def _is_bag(p: Path) -> bool:
    return (p.is_dir() and ((p / "metadata.yaml").is_file() or any(p.glob("*.mcap")))) or p.suffix == ".bag"


def _sim(s: str, st: Settings, n: int | None, tmax: float, wps: np.ndarray | None = None) -> SimFrames:
    return SimFrames(s[len(SIM_PREFIX):], st, wps, tmax)


# the explicit registry: name -> (does this path look like it, constructor)
REGISTRY: dict[str, tuple[Callable[[str], bool], Callable[..., FrameSource]]] = {
    "sim": (lambda s: s.startswith(SIM_PREFIX), _sim),
    # before "bag": realsense:FILE.bag is the camera's own recording, not a ROS bag of skyscout topics
    "realsense": (lambda s: s == "realsense" or s.startswith("realsense:"),
                  lambda s, st, n, tmax: _realsense(s, st, n)),
    "tum": (lambda s: (Path(s) / "rgb.txt").is_file(), lambda s, st, n, tmax: TumFrames(Path(s), st, n)),
    "bag": (lambda s: _is_bag(Path(s)), lambda s, st, n, tmax: BagFrames(Path(s), st, n)),
    "run": (lambda s: _is_bag(Path(s) / "bag"), lambda s, st, n, tmax: BagFrames(Path(s) / "bag", st, n)),
}


def open_frames(path: str, settings: Settings, max_frames: int | None = None, max_time_s: float = 600.0,
                waypoints_m: np.ndarray | None = None) -> FrameSource:
    """The source for ``path``: ``sim:<scene>`` (flying ``waypoints_m`` (N, 3), default the scene's survey),
    ``realsense[:FILE.bag]``, a TUM folder, a bag, or a run folder with ``bag/``."""
    if not max_time_s > 0:
        raise InputError(f"--max-time must be more than 0 seconds, not {max_time_s:g}")
    for name, (matches, make) in REGISTRY.items():
        if matches(path):
            log.debug("%s: %s source", path, name)
            if name == "sim":
                return make(path, settings, max_frames, max_time_s, waypoints_m)
            if waypoints_m is not None:
                raise InputError("--waypoints applies to sim:<scene> sources only")
            return make(path, settings, max_frames, max_time_s)
    if not Path(path).exists():
        raise InputError(f"no such file or folder: {path}")
    raise InputError(f"{path} is neither a TUM RGB-D folder (rgb.txt), a bag, nor 'sim:<scene>'")
