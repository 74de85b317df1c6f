"""TUM RGB-D folder reader: real 7-Scenes redkitchen frames and a damaged temporary copy."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from skyscout.errors import InputError
from skyscout.sources.tum import TumRgbdReader, associate, interpolate_poses, read_camera_file

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
KITCHEN = DATA / "7scenes-redkitchen"
needs_kitchen = pytest.mark.skipif(
    not (KITCHEN / "rgb.txt").is_file(), reason=f"real data absent: {KITCHEN} (see shared/data/README.md)"
)


@needs_kitchen
def test_reads_first_100_real_frames_with_depth_and_groundtruth() -> None:
    reader = TumRgbdReader(KITCHEN, max_frames=100)
    assert reader.depth_scale == 1000.0
    K = reader.intrinsics
    assert (K.fx, K.fy, K.cx, K.cy, K.width, K.height) == (585.0, 585.0, 320.0, 240.0, 640, 480)
    frames = list(reader)
    assert len(frames) == 100
    assert reader.stats["skipped_total"] == 0 and reader.stats["yielded"] == 100
    ts = np.array([f.t for f in frames])
    assert np.all(np.diff(ts) > 0)
    for f in frames[::10]:
        assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
        assert f.depth_m.shape == (480, 640) and f.depth_m.dtype == np.float32
        valid = f.depth_m[f.depth_m > 0]
        assert valid.size > 0.3 * f.depth_m.size
        assert 0.3 < float(np.median(valid)) < 5.0  # metres (scale 1000 read from camera.txt, not 5000)
        T = reader.groundtruth(f.t)
        assert T is not None and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
    # colour order: the file is BGR on disk, the frame is RGB
    bgr = cv2.imread(str(KITCHEN / reader.pairs[0][1]))
    assert np.array_equal(frames[0].rgb, bgr[:, :, ::-1])
    # ground truth at a frame time equals the groundtruth.txt row there (synthetic stamps coincide)
    assert np.allclose(reader.groundtruth(reader.gt_times[5]), reader.gt_poses[5], atol=1e-9)


def _write_list(path: Path, rows: list[tuple[str, str]]) -> None:
    path.write_text("# timestamp filename\n" + "".join(f"{t} {n}\n" for t, n in rows))


@pytest.fixture()
def damaged_copy(tmp_path: Path) -> Path:
    """8 real frames: #1 black rgb, #2 zero depth, #3 corrupt JPEG, #4 missing depth file, #5 duplicated stamp,
    #7 truncated JPEG; plus a backwards stamp at the end."""
    if not (KITCHEN / "rgb.txt").is_file():
        pytest.skip(f"real data absent: {KITCHEN}")
    src = TumRgbdReader(KITCHEN)
    out = tmp_path / "seq"
    (out / "rgb").mkdir(parents=True)
    (out / "depth").mkdir()
    for name in ("camera.txt", "groundtruth.txt"):
        shutil.copy(KITCHEN / name, out / name)
    rgb_rows, depth_rows = [], []
    for k, (t, rgb, depth) in enumerate(src.pairs[:8]):
        stamp = f"{t:.6f}"
        shutil.copy(KITCHEN / rgb, out / rgb)
        shutil.copy(KITCHEN / depth, out / depth)
        rgb_rows.append((stamp, rgb))
        depth_rows.append((stamp, depth))
        if k == 1:
            cv2.imwrite(str(out / rgb), np.zeros((480, 640, 3), np.uint8))
        elif k == 2:
            cv2.imwrite(str(out / depth), np.zeros((480, 640), np.uint16))
        elif k == 3:
            (out / rgb).write_bytes(b"GIF89a this is not an image at all" + bytes(200))
        elif k == 4:
            (out / depth).unlink()
        elif k == 7:
            jpeg = (out / rgb).read_bytes()
            (out / rgb).write_bytes(jpeg[: len(jpeg) // 2])
    # a duplicated timestamp (a second rgb line with the stamp of frame 5) and a backwards one
    rgb_rows.insert(6, (rgb_rows[5][0], rgb_rows[5][1]))
    rgb_rows.append((rgb_rows[0][0], rgb_rows[0][1]))
    _write_list(out / "rgb.txt", rgb_rows)
    _write_list(out / "depth.txt", depth_rows)
    return out


def test_damaged_frames_are_reported_and_skipped(damaged_copy: Path) -> None:
    reader = TumRgbdReader(damaged_copy)
    frames = list(reader)  # must not raise
    stats = reader.stats
    assert [f.t for f in frames] == [float(reader.pairs[i][0]) for i in (0, 5, 6)]
    assert stats["yielded"] == 3
    assert stats["skipped"] == {
        "rgb_duplicate_timestamp": 1,
        "rgb_backwards_timestamp": 1,
        "rgb_black": 1,
        "no_valid_depth": 1,
        "rgb_corrupt": 1,
        "depth_missing": 1,
        "rgb_truncated": 1,
    }
    assert len(stats["timestamp_issues"]) == 2
    for f in frames:
        assert reader.groundtruth(f.t) is not None


def test_missing_folder_and_missing_rgb_txt_raise_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        TumRgbdReader(tmp_path / "nope")
    (tmp_path / "depth.txt").write_text("")
    with pytest.raises(InputError, match="no rgb.txt"):
        TumRgbdReader(tmp_path)


def test_camera_file_formats_and_tum_defaults(tmp_path: Path) -> None:
    seq = tmp_path / "rgbd_dataset_freiburg2_xyz"
    seq.mkdir()
    cam = read_camera_file(seq)
    assert (cam.intrinsics.fx, cam.intrinsics.cx, cam.depth_scale) == (520.9, 325.1, 5000.0)
    other = tmp_path / "my_sequence"
    other.mkdir()
    assert read_camera_file(other).intrinsics.fx == 525.0  # ROS default when the name names no sensor
    seq2 = tmp_path / "fr3_office"
    seq2.mkdir()
    cam = read_camera_file(seq2)
    assert (cam.intrinsics.fx, cam.intrinsics.cy, cam.depth_scale) == (535.4, 247.6, 5000.0)
    (seq2 / "camera.txt").write_text("# fx fy cx cy depth_scale\n500 501 320 240 1000\n")
    cam = read_camera_file(seq2)
    assert (cam.intrinsics.fx, cam.intrinsics.fy, cam.depth_scale) == (500.0, 501.0, 1000.0)
    (seq2 / "camera.txt").write_text("fx 1\n")
    with pytest.raises(InputError, match="missing fy"):
        read_camera_file(seq2)


def test_association_nearest_within_20_ms() -> None:
    t_rgb = np.array([0.0, 0.033, 0.066, 0.100, 0.5])
    t_depth = np.array([0.001, 0.030, 0.080, 0.101])
    ia, ib = associate(t_rgb, t_depth, 0.02)
    assert ia.tolist() == [0, 1, 2, 3] and ib.tolist() == [0, 1, 2, 3]
    ia, ib = associate(t_rgb, t_depth, 0.01)
    assert ia.tolist() == [0, 1, 3] and ib.tolist() == [0, 1, 3]
    # one-to-one: two rgb stamps near one depth stamp take only the nearer
    ia, ib = associate(np.array([1.0, 1.004]), np.array([1.003]), 0.02)
    assert ia.tolist() == [1] and ib.tolist() == [0]


def test_groundtruth_interpolation_linear_and_slerp() -> None:
    from skyscout.geometry import euler_to_matrix, make_T, matrix_to_euler

    T = np.stack([make_T(euler_to_matrix(0, 0, 0.0), [0, 0, 0]), make_T(euler_to_matrix(0, 0, 0.4), [1, 2, 0])])
    Ti, ok = interpolate_poses(np.array([0.0, 0.1]), T, np.array([0.025, 0.2, -0.1]))
    assert ok.tolist() == [True, False, False]
    assert np.allclose(Ti[0, :3, 3], [0.25, 0.5, 0])
    assert np.isclose(matrix_to_euler(Ti[0, :3, :3])[2], 0.1)
    _, ok = interpolate_poses(np.array([0.0, 1.0]), T, np.array([0.5]), max_gap_s=0.1)
    assert not ok[0]
