"""Intel RealSense (D435/D435i) RGB-D frames through ``pyrealsense2``: live, or its own recordings.

Recordings are what the RealSense Viewer / ``rs.recorder`` write: ROS 1 ``.bag`` files, or, since
librealsense 2.57, ROS 2 ``.db3`` files (``rs.recorder`` 2.59 refuses any other extension).

``pyrealsense2`` is the optional ``realsense`` extra (``pip install 'skyscout[realsense]'``) and is imported
only when a camera is opened. Depth is aligned to the colour camera (``rs.align``; skipped when both streams
already share intrinsics and have identity extrinsics, as aligning would only add rounding holes): the
frame's depth is on the colour pixel grid, with the colour intrinsics, in metres along the optical axis
(0 = invalid), as every skyscout ``RgbdFrame``. Time: the frame timestamp in seconds; live cameras use the
global time domain (the host clock), so UART and MAVLink readings stamped with ``time.time()`` share its clock.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from skyscout.errors import InputError
from skyscout.messages import CameraIntrinsics, RgbdFrame
from skyscout.sources.config import RealsenseConfig

log = logging.getLogger(__name__)

PREFIX = "realsense"


def _rs() -> Any:
    """The ``pyrealsense2`` module, or an InputError that says why it does not import."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # a missing package, or a missing libusb-1.0 / librealsense2 shared library
        raise InputError(f"RealSense support needs pyrealsense2, which does not import ({exc}): "
                         "pip install 'skyscout[realsense]' (Intel's wheels exist for x86_64 and aarch64 Linux; "
                         "they also need the system libusb-1.0)") from exc
    return rs


def _same_geometry(depth: Any, color: Any) -> bool:
    """Whether the depth and colour stream profiles share intrinsics and have identity extrinsics.

    Then depth is already on the colour pixel grid and ``rs.align`` would only punch rounding holes in it."""
    try:
        di, ci = depth.get_intrinsics(), color.get_intrinsics()
        ext = depth.get_extrinsics_to(color)
    except RuntimeError:
        return False
    same_k = (di.width, di.height, di.model) == (ci.width, ci.height, ci.model) and np.allclose(
        [di.fx, di.fy, di.ppx, di.ppy, *di.coeffs], [ci.fx, ci.fy, ci.ppx, ci.ppy, *ci.coeffs], atol=1e-6)
    identity = np.allclose(np.asarray(ext.rotation, float), np.eye(3).ravel(), atol=1e-9) and np.allclose(
        np.asarray(ext.translation, float), 0.0, atol=1e-9)
    return bool(same_k and identity)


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


_END_DRAIN_MS = 1000  # after a recording reports its end: this long without a frame ends it

class RealsenseCamera:
    """A started RealSense pipeline (live device or ``.bag`` playback) yielding aligned ``RgbdFrame`` s."""

    def __init__(self, config: RealsenseConfig, bag: Path | None = None, max_depth_m: float | None = 8.0,
                 align: bool | None = None) -> None:
        """``bag``: a recording (``.bag``; pyrealsense2 >= 2.57 records ``.db3``), None: the live camera.

        ``align``: None aligns depth to colour unless both streams already share intrinsics and have identity
        extrinsics; True / False force it on / off."""
        rs = _rs()
        self.rs, self.config, self.bag, self.max_depth_m = rs, config, bag, max_depth_m
        if bag is not None and not Path(bag).is_file():
            raise InputError(f"no such RealSense recording: {bag}")
        self.pipeline = rs.pipeline()
        cfg = rs.config()
        what = f"recording {bag}" if bag is not None else "camera (is it plugged into USB 3?)"
        try:
            if bag is not None:
                cfg.enable_device_from_file(str(bag), repeat_playback=False)
                # resolve first, so playback is non-real-time before its first frame (start reuses this device);
                # set after start, the first frames race by in real time and can be lost
                resolved = cfg.resolve(rs.pipeline_wrapper(self.pipeline))
                resolved.get_device().as_playback().set_real_time(False)  # every frame, as fast as we read
            else:
                if config.serial:
                    cfg.enable_device(config.serial)
                cfg.enable_stream(rs.stream.depth, config.width, config.height, rs.format.z16, config.fps)
                cfg.enable_stream(rs.stream.color, config.width, config.height, rs.format.rgb8, config.fps)
            profile = self.pipeline.start(cfg)
        except RuntimeError as exc:
            raise InputError(f"cannot start the RealSense {what}: {exc}") from exc
        try:
            device = profile.get_device()
            self.playback = device.as_playback() if bag is not None else None
            self.depth_scale_m = float(device.first_depth_sensor().get_depth_scale())
            color = profile.get_stream(rs.stream.color).as_video_stream_profile()
            depth = profile.get_stream(rs.stream.depth).as_video_stream_profile()
            i = color.get_intrinsics()
        except RuntimeError as exc:  # a recording without a depth sensor, or without colour / depth streams
            self.close()
            raise InputError(f"RealSense {what} lacks a colour + depth stream pair: {exc}") from exc
        self.intrinsics = CameraIntrinsics(int(i.width), int(i.height), float(i.fx), float(i.fy), float(i.ppx),
                                           float(i.ppy))
        if color.format() not in (rs.format.rgb8, rs.format.bgr8, rs.format.rgba8, rs.format.bgra8):
            self.close()
            raise InputError(f"RealSense colour format {color.format()} is not RGB/BGR 8-bit")
        self._bgr = color.format() in (rs.format.bgr8, rs.format.bgra8)
        self._half_period_ms = 500.0 / max(int(color.fps()), 1)
        if align is None:
            align = not _same_geometry(depth, color)
        self.align = rs.align(rs.stream.color) if align else None
        self.frames_read = 0
        self._seen_playing = False
        self._last_pair: tuple[int, int] | None = None
        log.info("RealSense %s: %dx%d, depth scale %.6f m, %s", "playback" if bag else "live", i.width, i.height,
                 self.depth_scale_m, "aligning depth to colour" if self.align else "depth already on colour grid")

    def _ended(self) -> bool:
        """Whether a recording has played to its end: stopped after it was seen playing or gave a frame (a
        playback not yet started also reads 'stopped': taken for the end, a loaded machine lost every frame)."""
        if self.playback is None:
            return False
        status = self.playback.current_status()
        if status == self.rs.playback_status.playing:
            self._seen_playing = True
        return status == self.rs.playback_status.stopped and (self._seen_playing or self.frames_read > 0)

    def frames(self) -> Iterator[RgbdFrame]:
        """Aligned frames until the recording ends (live: until closed; a silent camera is an InputError).

        The pipeline's syncer also emits sets pairing a new depth frame with the previous colour one; only
        pairs whose timestamps agree within half a frame period are yielded, each pair once."""
        poll_ms = 100
        waited_ms = 0
        after_end_ms = 0
        while True:
            ok, fs = self.pipeline.try_wait_for_frames(poll_ms)
            if not ok:
                if self._ended():
                    # the playback reads ahead (non-real-time): 'stopped' comes while its last pairs still
                    # wait in the pipeline's queue, so wait for them a while before calling it the end
                    after_end_ms += poll_ms
                    if after_end_ms >= _END_DRAIN_MS:
                        return
                    continue
                waited_ms += poll_ms
                if waited_ms >= 1e3 * self.config.frame_timeout_s:
                    if self.bag is not None:
                        log.warning("RealSense recording %s: no frame within %.1f s, stopping", self.bag,
                                    self.config.frame_timeout_s)
                        return
                    raise InputError(f"no RealSense frame within {self.config.frame_timeout_s:.0f} s")
                continue
            waited_ms = after_end_ms = 0
            d0, c0 = fs.get_depth_frame(), fs.get_color_frame()
            if not d0 or not c0 or abs(d0.get_timestamp() - c0.get_timestamp()) > self._half_period_ms:
                continue
            pair = (int(d0.get_frame_number()), int(c0.get_frame_number()))
            if pair == self._last_pair:
                continue
            self._last_pair = pair
            if self.align is not None:
                aligned = self.align.process(fs)
                d, c = aligned.get_depth_frame(), aligned.get_color_frame()
                if not d or not c:
                    continue
            else:
                d, c = d0, c0
            color = np.asanyarray(c.get_data())[..., :3]
            if self._bgr:
                color = color[..., ::-1]
            self.frames_read += 1
            yield rgbd_from_arrays(1e-3 * c.get_timestamp(), np.ascontiguousarray(color),
                                   np.asanyarray(d.get_data()), self.depth_scale_m, self.intrinsics,
                                   self.max_depth_m)

    def close(self) -> None:
        try:
            self.pipeline.stop()
        except RuntimeError:
            pass


def parse_spec(spec: str) -> Path | None:
    """``realsense`` / ``realsense:`` -> live (None); ``realsense:FILE.bag`` (or ``.db3``) -> that recording."""
    rest = spec[len(PREFIX):].lstrip(":")
    return Path(rest) if rest else None


class RealsenseFrames:
    """The FrameSource of ``realsense[:FILE.bag|FILE.db3]`` (no ground truth)."""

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
