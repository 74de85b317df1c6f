"""Intel RealSense (D435/D435i) RGB-D frames through ``pyrealsense2``: live, or its own ``.bag`` recordings.

``pyrealsense2`` is the optional ``realsense`` extra (``pip install 'skyscout[realsense]'``) and is imported
only when a camera is opened. Depth is aligned to the colour camera (``rs.align``): the frame's depth is on
the colour pixel grid, with the colour intrinsics, in metres along the optical axis (0 = invalid), as every
skyscout ``RgbdFrame``. Time: the frame timestamp in seconds; live cameras use the global time domain (the
host clock), so UART and MAVLink readings stamped with ``time.time()`` share its clock.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from skyscout.errors import InputError
from skyscout.hardware_config import RealsenseConfig
from skyscout.messages import CameraIntrinsics, RgbdFrame

log = logging.getLogger(__name__)

PREFIX = "realsense"


def _rs() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise InputError("RealSense support needs pyrealsense2: pip install 'skyscout[realsense]' "
                         "(Intel's wheels exist for x86_64 and aarch64 Linux)") from exc
    return rs


def rgbd_from_arrays(t: float, color_rgb: np.ndarray, depth_raw: np.ndarray, depth_scale_m: float,
                     intrinsics: CameraIntrinsics, max_depth_m: float | None = None) -> RgbdFrame:
    """(H, W, 3) uint8 RGB + (H, W) uint16 depth in units of ``depth_scale_m`` metres -> ``RgbdFrame``.

    Depth beyond ``max_depth_m`` (and 0) is invalid (0)."""
    if color_rgb.shape[:2] != depth_raw.shape or color_rgb.ndim != 3 or color_rgb.shape[2] != 3:
        raise InputError(f"RealSense colour {color_rgb.shape} and aligned depth {depth_raw.shape} differ in size")
    depth = depth_raw.astype(np.float32) * np.float32(depth_scale_m)
    if max_depth_m is not None:
        depth[depth > max_depth_m] = 0.0
    return RgbdFrame(t, color_rgb, depth, intrinsics)


class RealsenseCamera:
    """A started RealSense pipeline (live device or ``.bag`` playback) yielding aligned ``RgbdFrame`` s."""

    def __init__(self, config: RealsenseConfig, bag: Path | None = None, max_depth_m: float | None = 8.0) -> None:
        rs = _rs()
        self.rs, self.config, self.bag, self.max_depth_m = rs, config, bag, max_depth_m
        if bag is not None and not Path(bag).is_file():
            raise InputError(f"no such RealSense recording: {bag}")
        self.pipeline = rs.pipeline()
        cfg = rs.config()
        if bag is not None:
            cfg.enable_device_from_file(str(bag), repeat_playback=False)
        else:
            if config.serial:
                cfg.enable_device(config.serial)
            cfg.enable_stream(rs.stream.depth, config.width, config.height, rs.format.z16, config.fps)
            cfg.enable_stream(rs.stream.color, config.width, config.height, rs.format.rgb8, config.fps)
        try:
            profile = self.pipeline.start(cfg)
        except RuntimeError as exc:
            what = f"recording {bag}" if bag is not None else "camera (is it plugged into USB 3?)"
            raise InputError(f"cannot start the RealSense {what}: {exc}") from exc
        device = profile.get_device()
        if bag is not None:
            device.as_playback().set_real_time(False)  # every frame, as fast as we read
        self.depth_scale_m = float(device.first_depth_sensor().get_depth_scale())
        color = profile.get_stream(rs.stream.color).as_video_stream_profile()
        i = color.get_intrinsics()
        self.intrinsics = CameraIntrinsics(int(i.width), int(i.height), float(i.fx), float(i.fy), float(i.ppx),
                                           float(i.ppy))
        self._bgr = color.format() in (rs.format.bgr8, rs.format.bgra8)
        self._channels = 4 if color.format() in (rs.format.rgba8, rs.format.bgra8) else 3
        if color.format() not in (rs.format.rgb8, rs.format.bgr8, rs.format.rgba8, rs.format.bgra8):
            self.close()
            raise InputError(f"RealSense colour format {color.format()} is not RGB/BGR 8-bit")
        self.align = rs.align(rs.stream.color)
        self.frames_read = 0
        log.info("RealSense %s: %dx%d, depth scale %.6f m", "playback" if bag else "live", i.width, i.height,
                 self.depth_scale_m)

    def frames(self) -> Iterator[RgbdFrame]:
        """Aligned frames until the recording ends (live: until closed; a silent camera is an InputError)."""
        timeout_ms = int(1e3 * self.config.frame_timeout_s)
        while True:
            ok, fs = self.pipeline.try_wait_for_frames(timeout_ms)
            if not ok:
                if self.bag is not None:
                    return
                raise InputError(f"no RealSense frame within {self.config.frame_timeout_s:.0f} s")
            aligned = self.align.process(fs)
            d, c = aligned.get_depth_frame(), aligned.get_color_frame()
            if not d or not c:
                continue
            color = np.asanyarray(c.get_data())[..., :3]
            if self._bgr:
                color = color[..., ::-1]
            self.frames_read += 1
            yield rgbd_from_arrays(1e-3 * fs.get_timestamp(), np.ascontiguousarray(color),
                                   np.asanyarray(d.get_data()), self.depth_scale_m, self.intrinsics,
                                   self.max_depth_m)

    def close(self) -> None:
        try:
            self.pipeline.stop()
        except RuntimeError:
            pass


def parse_spec(spec: str) -> Path | None:
    """``realsense`` / ``realsense:`` -> live (None); ``realsense:FILE.bag`` -> that recording."""
    rest = spec[len(PREFIX):].lstrip(":")
    return Path(rest) if rest else None


class RealsenseFrames:
    """The FrameSource of ``realsense[:FILE.bag]`` (no ground truth)."""

    def __init__(self, spec: str, settings: Any, max_frames: int | None = None) -> None:
        self.camera = RealsenseCamera(settings.hardware.realsense, parse_spec(spec), settings.sim.camera.max_depth_m)
        self.max_frames = max_frames
        self.spec = spec

    def run(self, consumer: Any) -> None:
        try:
            for k, frame in enumerate(self.camera.frames()):
                if (self.max_frames is not None and k >= self.max_frames) or consumer(frame, None) is False:
                    break
        finally:
            self.camera.close()

    def groundtruth(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(0), np.zeros((0, 4, 4))

    def describe(self) -> dict[str, Any]:
        return {"kind": "realsense", "source": self.spec, "frames": self.camera.frames_read}
