"""Reader of RGB-D sequences in the TUM RGB-D folder layout.

Layout (Sturm et al. 2012): ``rgb.txt`` and ``depth.txt`` (``t filename`` per line, ``#`` comments),
``rgb/*.png|jpg`` colour images, ``depth/*.png`` uint16 depth, optional ``groundtruth.txt``
(``t tx ty tz qx qy qz qw``, T_world_camera) and an optional ``camera.txt`` with the intrinsics and the
depth scale, either as ``key value`` lines (``width height fx fy cx cy depth_scale``) or as one line
``fx fy cx cy depth_scale``. Without ``camera.txt`` the TUM fr1/fr2/fr3 defaults are chosen from the
folder name (depth scale 5000, the published ROS-default intrinsics per sensor).

Bad frames (unreadable, corrupt or truncated, black, without valid depth, without a depth partner within
``max_dt_s``) and duplicate or backwards timestamps are logged and counted in ``TumRgbdReader.stats``;
they never raise out of the iteration. A missing folder or ``rgb.txt`` raises ``InputError``.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from skyscout.errors import InputError
from skyscout.geometry import make_T
from skyscout.messages import CameraIntrinsics, RgbdFrame
from skyscout.metrics.trajectory import associate, read_tum

log = logging.getLogger(__name__)

#: TUM RGB-D published intrinsics (fx, fy, cx, cy) per sensor; depth scale 5000 for all three.
TUM_DEFAULTS: dict[str, tuple[float, float, float, float]] = {
    "fr1": (517.3, 516.5, 318.6, 255.3),
    "fr2": (520.9, 521.0, 325.1, 249.7),
    "fr3": (535.4, 539.2, 320.1, 247.6),
}
TUM_DEPTH_SCALE = 5000.0
#: ROS default (uncalibrated) intrinsics when the sequence name names no sensor
ROS_DEFAULT = (525.0, 525.0, 319.5, 239.5)


@dataclass(frozen=True, slots=True)
class CameraFile:
    """What a ``camera.txt`` (or the TUM defaults) says: intrinsics and depth units per metre."""

    intrinsics: CameraIntrinsics
    depth_scale: float


def read_stamped_list(path: Path) -> list[tuple[float, str]]:
    """``t filename`` lines of rgb.txt / depth.txt (comments and malformed lines skipped, logged)."""
    out: list[tuple[float, str]] = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            out.append((float(parts[0]), parts[1]))
        except (ValueError, IndexError):
            log.warning("%s:%d: malformed line skipped: %r", path.name, n, line)
    return out


def read_camera_file(folder: Path, width: int = 640, height: int = 480) -> CameraFile:
    """Intrinsics and depth scale from ``folder/camera.txt``, else the TUM defaults by folder name."""
    path = folder / "camera.txt"
    if path.is_file():
        values: dict[str, float] = {}
        numbers: list[float] = []
        for line in path.read_text().splitlines():
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            parts = line.split()
            try:
                if len(parts) == 2 and not _is_number(parts[0]):
                    values[parts[0].lower()] = float(parts[1])
                else:
                    numbers.extend(float(p) for p in parts)
            except ValueError as exc:
                raise InputError(f"{path}: cannot parse line {line!r}") from exc
        if not values and len(numbers) >= 4:
            keys = ("fx", "fy", "cx", "cy", "depth_scale")
            values = dict(zip(keys, numbers, strict=False))
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in values]
        if missing:
            raise InputError(f"{path}: missing {', '.join(missing)} (expected fx fy cx cy depth_scale)")
        K = CameraIntrinsics(
            width=int(values.get("width", width)),
            height=int(values.get("height", height)),
            fx=values["fx"],
            fy=values["fy"],
            cx=values["cx"],
            cy=values["cy"],
        )
        return CameraFile(K, float(values.get("depth_scale", TUM_DEPTH_SCALE)))
    name = folder.name.lower().replace("freiburg", "fr")  # rgbd_dataset_freiburg2_xyz -> ..._fr2_xyz
    fx, fy, cx, cy = next((v for k, v in TUM_DEFAULTS.items() if k in name), ROS_DEFAULT)
    if not any(k in name for k in TUM_DEFAULTS):
        log.warning("%s: no camera.txt and no fr1/fr2/fr3 in the name: ROS default intrinsics", folder)
    return CameraFile(CameraIntrinsics(width, height, fx, fy, cx, cy), TUM_DEPTH_SCALE)


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def read_groundtruth(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """TUM ground truth -> times (N,) and T_world_camera (N, 4, 4); rows that do not parse are skipped."""
    return read_tum(path)


def interpolate_poses(
    t_src: np.ndarray, T_src: np.ndarray, t_query: np.ndarray, max_gap_s: float = 0.1
) -> tuple[np.ndarray, np.ndarray]:
    """Poses at ``t_query`` (Q,) by linear translation / slerp rotation between (N,) samples.

    Returns (Q, 4, 4) and a (Q,) bool mask: False where the query is outside the samples or the bracketing
    samples are more than ``max_gap_s`` apart (the pose is then NaN).
    """
    from scipy.spatial.transform import Rotation, Slerp

    t_query = np.asarray(t_query, dtype=np.float64)
    out = np.full((t_query.size, 4, 4), np.nan)
    ok = np.zeros(t_query.size, bool)
    if t_src.size == 0:
        return out, ok
    order = np.argsort(t_src, kind="stable")
    ts, Ts = t_src[order], T_src[order]
    uniq = np.concatenate([[True], np.diff(ts) > 0])
    ts, Ts = ts[uniq], Ts[uniq]
    if ts.size == 1:
        hit = np.abs(t_query - ts[0]) < 1e-6
        out[hit] = Ts[0]
        return out, hit
    j = np.clip(np.searchsorted(ts, t_query), 1, ts.size - 1)
    inside = (t_query >= ts[0] - 1e-9) & (t_query <= ts[-1] + 1e-9)
    gap_ok = (ts[j] - ts[j - 1]) <= max_gap_s
    ok = inside & gap_ok
    if not ok.any():
        return out, ok
    q = np.clip(t_query[ok], ts[0], ts[-1])
    slerp = Slerp(ts, Rotation.from_matrix(Ts[:, :3, :3]))
    R = slerp(q).as_matrix()
    jj = j[ok]
    a = ((q - ts[jj - 1]) / (ts[jj] - ts[jj - 1]))[:, None]
    p = (1 - a) * Ts[jj - 1, :3, 3] + a * Ts[jj, :3, 3]
    out[ok] = make_T(R, p)
    return out, ok


class TumRgbdReader:
    """Iterate the RGB-D frames of a TUM-layout folder.

    ``for frame in reader`` yields ``RgbdFrame`` (rgb (H, W, 3) uint8 in RGB order, depth_m (H, W) float32
    metres, 0 = invalid). ``reader.groundtruth(t)`` gives T_world_camera (4, 4) interpolated at a frame time
    (or None); ``reader.gt_times``/``reader.gt_poses`` hold the raw ground truth. ``reader.stats`` counts what
    was skipped and why (``skipped`` maps reason -> count; ``skipped_frames`` lists ``(t, reason)``).
    """

    def __init__(
        self,
        folder: str | Path,
        max_dt_s: float = 0.02,
        max_frames: int | None = None,
        min_valid_depth_fraction: float = 0.01,
        black_threshold: float = 2.0,
    ) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise InputError(f"TUM folder not found: {self.folder}")
        rgb_txt = self.folder / "rgb.txt"
        depth_txt = self.folder / "depth.txt"
        if not rgb_txt.is_file():
            raise InputError(f"not a TUM RGB-D folder (no rgb.txt): {self.folder}")
        if not depth_txt.is_file():
            raise InputError(f"not a TUM RGB-D folder (no depth.txt): {self.folder}")
        self.max_dt_s = max_dt_s
        self.max_frames = max_frames
        self.min_valid_depth_fraction = min_valid_depth_fraction
        self.black_threshold = black_threshold
        self.camera = read_camera_file(self.folder)
        self.intrinsics = self.camera.intrinsics
        self.depth_scale = self.camera.depth_scale
        self._skipped: Counter[str] = Counter()
        self._skipped_frames: list[tuple[float, str]] = []
        self._timestamp_issues: list[tuple[float, str]] = []

        rgb = read_stamped_list(rgb_txt)
        depth = read_stamped_list(depth_txt)
        rgb = self._check_stamps(rgb, "rgb")
        depth = self._check_stamps(depth, "depth")
        t_rgb = np.array([t for t, _ in rgb])
        t_depth = np.array([t for t, _ in depth])
        ia, ib = associate(t_rgb, t_depth, max_dt_s)
        unpaired = np.setdiff1d(np.arange(len(rgb)), ia)
        for i in unpaired:
            self._skip(rgb[i][0], "no_depth_partner")
        self.pairs: list[tuple[float, str, str]] = [(rgb[i][0], rgb[i][1], depth[j][1])
                                                    for i, j in zip(ia, ib, strict=True)]
        self.yielded = 0

        gt_path = self.folder / "groundtruth.txt"
        if gt_path.is_file():
            self.gt_times, self.gt_poses = read_groundtruth(gt_path)
        else:
            self.gt_times, self.gt_poses = np.zeros(0), np.zeros((0, 4, 4))
        self.has_groundtruth = self.gt_times.size > 0

    # ------------------------------------------------------------------ bookkeeping
    def _decode(self, t: float, data: np.ndarray, flags: int, kind: str, name: str) -> np.ndarray | None:
        """Decode image bytes; a corrupt image is counted as ``<kind>_corrupt`` and gives None."""
        try:
            image = cv2.imdecode(data, flags) if data.size else None
        except cv2.error as exc:
            self._skip(t, f"{kind}_corrupt", str(exc))
            return None
        if image is None:
            self._skip(t, f"{kind}_corrupt", name)
        return image

    def _skip(self, t: float, reason: str, detail: str = "") -> None:
        self._skipped[reason] += 1
        self._skipped_frames.append((t, reason))
        log.warning("frame t=%.6f skipped: %s%s", t, reason, f" ({detail})" if detail else "")

    def _check_stamps(self, rows: list[tuple[float, str]], kind: str) -> list[tuple[float, str]]:
        """Drop duplicate and backwards timestamps (reported); keep the first of each."""
        out: list[tuple[float, str]] = []
        last = -np.inf
        for t, name in rows:
            if t == last:
                self._timestamp_issues.append((t, f"{kind}_duplicate_timestamp"))
                self._skip(t, f"{kind}_duplicate_timestamp", name)
                continue
            if t < last:
                self._timestamp_issues.append((t, f"{kind}_backwards_timestamp"))
                self._skip(t, f"{kind}_backwards_timestamp", name)
                continue
            out.append((t, name))
            last = t
        return out

    @property
    def stats(self) -> dict:
        """Counts: ``pairs`` associated, ``yielded`` frames, ``skipped`` {reason: n}, ``skipped_frames``."""
        return {
            "pairs": len(self.pairs),
            "yielded": self.yielded,
            "skipped": dict(self._skipped),
            "skipped_total": int(sum(self._skipped.values())),
            "skipped_frames": list(self._skipped_frames),
            "timestamp_issues": list(self._timestamp_issues),
        }

    def __len__(self) -> int:
        return len(self.pairs) if self.max_frames is None else min(self.max_frames, len(self.pairs))

    # ------------------------------------------------------------------ reading
    def groundtruth(self, t: float | np.ndarray) -> np.ndarray | None:
        """T_world_camera (4, 4) interpolated at ``t`` (None when outside the ground truth or absent)."""
        if not self.has_groundtruth:
            return None
        T, ok = interpolate_poses(self.gt_times, self.gt_poses, np.atleast_1d(t))
        return T[0] if ok[0] else None

    def read_pair(self, t: float, rgb_name: str, depth_name: str) -> RgbdFrame | None:
        """Load one pair; None (and a reported reason) when it is unusable."""
        rgb_path = self.folder / rgb_name
        try:
            data = np.fromfile(rgb_path, dtype=np.uint8)
        except OSError:
            self._skip(t, "rgb_missing", rgb_name)
            return None
        if data[:2].tobytes() == b"\xff\xd8" and b"\xff\xd9" not in data[-1024:].tobytes():
            # libjpeg decodes a truncated JPEG with only a warning (grey lower part): refuse it here
            self._skip(t, "rgb_truncated", rgb_name)
            return None
        bgr = self._decode(t, data, cv2.IMREAD_COLOR, "rgb", rgb_name)
        if bgr is None:
            return None
        try:
            depth_bytes = np.fromfile(self.folder / depth_name, dtype=np.uint8)
        except OSError:
            self._skip(t, "depth_missing", depth_name)
            return None
        raw = self._decode(t, depth_bytes, cv2.IMREAD_UNCHANGED, "depth", depth_name)
        if raw is None:
            return None
        if raw.ndim != 2 or raw.shape != bgr.shape[:2]:
            self._skip(t, "depth_shape_mismatch", f"{raw.shape} vs {bgr.shape[:2]}")
            return None
        if float(bgr.mean()) < self.black_threshold:
            self._skip(t, "rgb_black")
            return None
        depth = raw.astype(np.float32) / np.float32(self.depth_scale)
        depth[~np.isfinite(depth)] = 0.0
        depth[depth < 0] = 0.0
        if np.count_nonzero(depth) < self.min_valid_depth_fraction * depth.size:
            self._skip(t, "no_valid_depth")
            return None
        K = self.intrinsics
        if (K.width, K.height) != (bgr.shape[1], bgr.shape[0]):
            K = CameraIntrinsics(bgr.shape[1], bgr.shape[0], K.fx, K.fy, K.cx, K.cy)
        return RgbdFrame(t=t, rgb=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth_m=depth, intrinsics=K)

    def __iter__(self) -> Iterator[RgbdFrame]:
        pairs = self.pairs if self.max_frames is None else self.pairs[: self.max_frames]
        for t, rgb_name, depth_name in pairs:
            try:
                frame = self.read_pair(t, rgb_name, depth_name)
            except Exception as exc:  # noqa: BLE001 - one bad frame must never end the sequence
                self._skip(t, "read_error", f"{type(exc).__name__}: {exc}")
                frame = None
            if frame is not None:
                self.yielded += 1
                yield frame
