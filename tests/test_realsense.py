"""RealSense source against real pyrealsense2: a recording made here with ``rs.software_device``.

The recording has a depth (z16) and a colour (rgb8 / bgr8) sensor with the same known intrinsics, identity
extrinsics and a depth-units option, and a few frames with a depth ramp and a colour pattern. pyrealsense2
2.59's ``rs.recorder`` writes ROS 2 ``.db3`` files only (it refuses ``.bag``), so that is what is read back.
"""

from __future__ import annotations

import gc
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

rs = pytest.importorskip("pyrealsense2", exc_type=ImportError)

from skyscout.config import Settings, load_settings  # noqa: E402 - after the importorskip
from skyscout.errors import InputError  # noqa: E402 - after the importorskip
from skyscout.messages import CameraIntrinsics  # noqa: E402 - after the importorskip
from skyscout.sources.frames import open_frames  # noqa: E402 - after the importorskip
from skyscout.sources.realsense import RealsenseCamera, RealsenseFrames  # noqa: E402 - after the importorskip

W, H, FPS, N = 64, 48, 30, 5
DEPTH_UNITS = 0.0005  # metres per z16 unit (not the D435's 0.001, so the scale is really read)
K = CameraIntrinsics(W, H, 50.0, 51.0, 31.5, 23.5)
T0_MS, DT_MS = 1000.0, 1000.0 / FPS


@dataclass
class Recording:
    """A recording on disk and what was written into it."""

    path: Path
    depth_raw: list[np.ndarray]  # (H, W) uint16 per frame
    rgb: list[np.ndarray]  # (H, W, 3) uint8 RGB per frame (as written, or reversed from BGR)
    t_s: list[float]


def _intrinsics() -> object:
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = K.width, K.height, K.fx, K.fy, K.cx, K.cy
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


def _stream(kind: object, fmt: object, bpp: int, uid: int) -> object:
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = kind, 0, uid
    vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = W, H, FPS, bpp, fmt
    vs.intrinsics = _intrinsics()
    return vs


def _frame(pixels: np.ndarray, bpp: int, t_ms: float, k: int, profile: object) -> object:
    f = rs.software_video_frame()
    f.pixels, f.bpp, f.stride = pixels, bpp, bpp * W
    f.timestamp, f.domain, f.frame_number = t_ms, rs.timestamp_domain.system_time, k
    f.profile = profile.as_video_stream_profile()
    return f


def record(path: Path, color_format: str = "rgb8") -> Recording:
    """Write ``N`` frames (depth ramp + colour pattern, timestamps ``T0_MS + k * DT_MS``) with ``rs.recorder``."""
    dev = rs.software_device()
    depth_sensor, color_sensor = dev.add_sensor("Depth"), dev.add_sensor("Color")
    depth_profile = depth_sensor.add_video_stream(_stream(rs.stream.depth, rs.format.z16, 2, 0))
    depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS)
    color_profile = color_sensor.add_video_stream(_stream(rs.stream.color, getattr(rs.format, color_format), 3, 1))
    identity = rs.extrinsics()
    identity.rotation, identity.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
    depth_profile.register_extrinsics_to(color_profile, identity)
    dev.create_matcher(rs.matchers.default)
    recorder = rs.recorder(str(path), dev)
    depth_sensor.open(depth_profile)
    color_sensor.open(color_profile)
    depth_sensor.start(lambda f: None)
    color_sensor.start(lambda f: None)
    out = Recording(path, [], [], [])
    ramp = np.arange(W * H, dtype=np.uint16).reshape(H, W)
    for k in range(N):
        depth = (ramp + 1 + 100 * k).astype(np.uint16)  # 1 .. 3472 units: 0.5 mm .. 1.74 m, none invalid
        rgb = np.zeros((H, W, 3), np.uint8)
        rgb[..., 0] = (np.arange(W) * 3)[None, :]
        rgb[..., 1] = (np.arange(H) * 5)[:, None]
        rgb[..., 2] = 10 * k + 7
        pixels = rgb[..., ::-1].copy() if color_format == "bgr8" else rgb
        t_ms = T0_MS + k * DT_MS
        depth_sensor.on_video_frame(_frame(depth, 2, t_ms, k, depth_profile))
        color_sensor.on_video_frame(_frame(pixels, 3, t_ms, k, color_profile))
        out.depth_raw.append(depth)
        out.rgb.append(rgb)
        out.t_s.append(1e-3 * t_ms)
    for s in (depth_sensor, color_sensor):
        s.stop()
        s.close()
    del recorder  # the recorder writes the file out when it goes
    gc.collect()
    assert path.is_file() and path.stat().st_size > 0
    return out


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Recording]:
    folder = tmp_path_factory.mktemp("realsense")
    return {fmt: record(folder / f"{fmt}.db3", fmt) for fmt in ("rgb8", "bgr8")}


def _settings(*overrides: str) -> Settings:
    return load_settings(overrides=["hardware.realsense.frame_timeout_s=2.0", *overrides])


def _read(read: Callable[[], list]) -> list:
    """``read()`` again (up to 6 times) while it gives fewer than ``N`` frames: librealsense's non-real-time
    playback now and then delivers none or loses the last pair when the other test worker loads the machine
    (2 of 3 fresh-clone CI runs here, never alone); what is checked is what skyscout makes of the frames."""
    frames = read()
    for attempt in range(2, 7):  # 3 attempts were not always enough on a loaded fresh-clone CI run (1 of 5 thrice)
        if len(frames) == N:
            break
        logging.getLogger(__name__).warning("RealSense playback gave %d of %d frames: reading again (%d)",
                                            len(frames), N, attempt)
        time.sleep(0.5 * attempt)  # let the other worker's burst pass
        frames = read()
    return frames


def _check(frames: list, rec: Recording, aligned: bool) -> None:
    assert len(frames) == N
    ts = np.array([f.t for f in frames])
    np.testing.assert_allclose(ts, rec.t_s, atol=1e-6)
    assert np.all(np.diff(ts) > 0)
    for f, raw, rgb in zip(frames, rec.depth_raw, rec.rgb, strict=True):
        assert f.intrinsics == K
        assert f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.uint8
        np.testing.assert_array_equal(f.rgb, rgb)
        assert f.depth_m.shape == (H, W) and f.depth_m.dtype == np.float32
        expected = raw.astype(np.float32) * np.float32(DEPTH_UNITS)
        if not aligned:  # same intrinsics + identity extrinsics: no rs.align, depth bit-for-bit
            np.testing.assert_allclose(f.depth_m, expected, rtol=1e-6, atol=0)
        else:
            # rs.align deprojects each depth pixel's corners, projects them onto the colour grid and rounds, so
            # even with identical geometry a colour pixel may get a neighbour's depth (the nearer one wins where
            # two land) or stay a hole (0): every valid pixel holds its own or an 8-neighbour's written value
            valid = f.depth_m > 0
            assert valid.mean() > 0.85
            padded = np.pad(expected, 1, constant_values=np.nan)
            near = np.stack([padded[1 + dy:1 + dy + H, 1 + dx:1 + dx + W]
                             for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
            err = np.nanmin(np.abs(near - f.depth_m[None]), axis=0)
            assert np.all(err[valid] <= 1e-6 * f.depth_m[valid])
            assert np.mean(f.depth_m[valid] == expected[valid]) > 0.9  # mostly its own value


def test_recording_reads_back_frames_depth_colour_intrinsics_and_time(recordings: dict[str, Recording]) -> None:
    rec = recordings["rgb8"]

    def read() -> list:
        cam = RealsenseCamera(_settings().hardware.realsense, rec.path, max_depth_m=None)
        try:
            assert cam.align is None  # identical geometry: depth already on the colour grid
            assert cam.depth_scale_m == pytest.approx(DEPTH_UNITS, rel=1e-6)
            assert cam.intrinsics == K
            frames = list(cam.frames())
        finally:
            cam.close()
        assert cam.frames_read == len(frames)
        return frames

    _check(_read(read), rec, aligned=False)


def test_bgr_recording_through_forced_alignment(recordings: dict[str, Recording]) -> None:
    rec = recordings["bgr8"]

    def read() -> list:
        cam = RealsenseCamera(_settings().hardware.realsense, rec.path, max_depth_m=None, align=True)
        try:
            assert cam.align is not None
            return list(cam.frames())
        finally:
            cam.close()

    _check(_read(read), rec, aligned=True)  # colour comes back RGB although recorded BGR


def test_open_frames_registry_and_max_depth(recordings: dict[str, Recording]) -> None:
    rec = recordings["rgb8"]
    settings = _settings("sim.camera.max_depth_m=1.0")
    sources: list = []

    def read() -> list:
        source = open_frames(f"realsense:{rec.path}", settings)
        assert isinstance(source, RealsenseFrames)
        sources.append(source)
        got: list = []
        source.run(lambda frame, T: got.append((frame, T)) is None)
        assert all(T is None for _, T in got)
        return [f for f, _ in got]

    frames = _read(read)
    assert len(frames) == N
    for f, raw in zip(frames, rec.depth_raw, strict=True):
        expected = raw.astype(np.float32) * np.float32(DEPTH_UNITS)
        expected[expected > 1.0] = 0.0  # beyond max_depth_m is invalid
        np.testing.assert_allclose(f.depth_m, expected, rtol=1e-6, atol=0)
    source = sources[-1]
    assert source.describe() == {"kind": "realsense", "source": f"realsense:{rec.path}", "frames": N}
    gt_t, gt_T = source.groundtruth()
    assert gt_t.shape == (0,) and gt_T.shape == (0, 4, 4)

    limited: list = []
    open_frames(f"realsense:{rec.path}", settings, max_frames=2).run(lambda frame, T: limited.append(frame) is None)
    assert len(limited) == 2


@pytest.mark.parametrize("name, content", [
    ("truncated.db3", None),  # the first 40 % of a real recording
    ("empty.db3", b""),
    ("garbage.bag", bytes(range(256)) * 12),  # not a ROS 1 bag
])
def test_damaged_recording_is_an_input_error(recordings: dict[str, Recording], tmp_path: Path, name: str,
                                             content: bytes | None) -> None:
    path = tmp_path / name
    if content is None:
        data = recordings["rgb8"].path.read_bytes()
        content = data[: int(0.4 * len(data))]
    path.write_bytes(content)
    with pytest.raises(InputError, match="cannot start the RealSense recording"):
        RealsenseCamera(_settings().hardware.realsense, path)
    with pytest.raises(InputError, match="cannot start the RealSense recording"):
        open_frames(f"realsense:{path}", _settings())


def test_missing_recording_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such RealSense recording"):
        open_frames(f"realsense:{tmp_path / 'absent.db3'}", _settings())


def test_import_error_keeps_the_original_reason(fail_import) -> None:
    """A pyrealsense2 that is installed but cannot load libusb must not read as a missing package."""
    fail_import("pyrealsense2", "libusb-1.0.so.0: cannot open shared object file: No such file or directory")
    with pytest.raises(InputError, match=r"libusb-1\.0\.so\.0: cannot open shared object.*skyscout\[realsense\]"):
        open_frames("realsense:", _settings())
