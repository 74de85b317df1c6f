"""Peer benchmark of the RGB-D visual odometry: ours vs ORB-SLAM3 RGB-D vs OpenCV 5 cv2.Odometry.

Same machine, same decoded frames, same metrics (``skyscout.metrics.trajectory.evaluate`` on the tracked
poses only; tracked ratio = tracked / frames). fps = frames / seconds spent inside the method's own
tracking calls (frames are decoded before the clock starts), median over ``--repeats``.

* ``ours``: ``skyscout.slam.odometry.RgbdOdometry`` with the default ``OdometryConfig``.
* ``orbslam3``: the ``pyorbslam3`` wheel (GPL) in RGB-D mode, per-frame live ``pose_wc`` (T_world_camera)
  while the state is OK. The official ORBvoc.txt is not available offline: the vocabulary is trained
  on MuJoCo simulator frames by ``benchmarks/orb_vocabulary.py`` (cached under ~/.cache/skyscout/orbvoc).
* ``opencv``: ``cv2.Odometry(OdometryType_RGB_DEPTH)`` frame to frame; a failed ``compute`` is a lost
  frame (no pose); the next frame is matched against the last tracked one.

Peers live only in benchmarks/ and are never imported by src/. Writes ``<method>.tum`` per method
(T_world_camera, ``t tx ty tz qx qy qz qw``) and ``results.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from skyscout.messages import CameraIntrinsics, RgbdFrame
from skyscout.metrics.trajectory import evaluate, read_tum, write_tum
from skyscout.sources.tum import TumRgbdReader

log = logging.getLogger("odometry_peers")

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "7scenes-redkitchen"
METHODS = ("ours", "orbslam3", "opencv")


@dataclass
class Track:
    """One method's run: tracked poses (T_world_camera) and the time spent in its tracking calls."""

    t: list[float] = field(default_factory=list)
    T: list[np.ndarray] = field(default_factory=list)
    frames: int = 0
    elapsed_s: float = 0.0
    info: dict = field(default_factory=dict)
    final: tuple[np.ndarray, np.ndarray] | None = None  # a re-optimised trajectory saved at the end (ORB-SLAM3)


# ---------------------------------------------------------------------------------------- methods
def run_ours(frames: list[RgbdFrame], K: CameraIntrinsics) -> Track:
    from skyscout.slam.config import OdometryConfig
    from skyscout.slam.odometry import RgbdOdometry

    odo = RgbdOdometry(OdometryConfig(), K)
    tr = Track(frames=len(frames))
    t0 = time.perf_counter()
    results = [odo.update(f) for f in frames]
    tr.elapsed_s = time.perf_counter() - t0
    for r in results:
        if r.pose is not None:
            tr.t.append(r.t)
            tr.T.append(r.pose)
    tr.info = {"resets": odo.reset_counter}
    return tr


def orbslam3_settings(K: CameraIntrinsics, folder: Path, fps: float = 30.0, n_features: int = 1000) -> Path:
    """ORB-SLAM3 (settings v1.0) RGB-D YAML for depth in metres (DepthMapFactor 1), RGB order, no distortion."""
    text = f"""%YAML:1.0
File.version: "1.0"
Camera.type: "PinHole"
Camera1.fx: {K.fx:.6f}
Camera1.fy: {K.fy:.6f}
Camera1.cx: {K.cx:.6f}
Camera1.cy: {K.cy:.6f}
Camera.width: {K.width}
Camera.height: {K.height}
Camera.fps: {round(fps)}
Camera.RGB: 1
Stereo.ThDepth: 40.0
Stereo.b: 0.07732
RGBD.DepthMapFactor: 1.0
ORBextractor.nFeatures: {n_features}
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
Viewer.KeyFrameSize: 0.05
Viewer.KeyFrameLineWidth: 1.0
Viewer.GraphLineWidth: 0.9
Viewer.PointSize: 2.0
Viewer.CameraSize: 0.08
Viewer.CameraLineWidth: 3.0
Viewer.ViewpointX: 0.0
Viewer.ViewpointY: -0.7
Viewer.ViewpointZ: -1.8
Viewer.ViewpointF: 500.0
"""
    path = folder / "orbslam3_rgbd.yaml"
    path.write_text(text)
    return path


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Send C++ ``std::cout`` (fd 1) to stderr so stdout keeps only the table/JSON."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def run_orbslam3(frames: list[RgbdFrame], K: CameraIntrinsics, vocab_path: Path) -> Track:
    import pyorbslam3

    tr = Track(frames=len(frames))
    depths = [np.ascontiguousarray(f.depth_m, dtype=np.float32) for f in frames]
    with tempfile.TemporaryDirectory(prefix="skyscout-orbslam3-") as tmp, stdout_to_stderr():
        settings = orbslam3_settings(K, Path(tmp))
        t_load = time.perf_counter()
        slam = pyorbslam3.Slam(vocab_file=vocab_path, settings_file=settings, sensor=pyorbslam3.Sensor.RGBD)
        load_s = time.perf_counter() - t_load
        states: dict[str, int] = {}
        try:
            for f, d in zip(frames, depths, strict=True):
                t0 = time.perf_counter()
                r = slam.track_rgbd(f.rgb, d, f.t)
                tr.elapsed_s += time.perf_counter() - t0
                states[r.state.name] = states.get(r.state.name, 0) + 1
                if r.pose_valid and r.state == pyorbslam3.TrackingState.OK:
                    tr.t.append(f.t)
                    tr.T.append(np.asarray(r.pose_wc, dtype=np.float64))
        finally:
            slam.shutdown()
        final = Path(tmp) / "final.tum"
        slam.save_trajectory_tum(str(final))  # key-frame-relative poses after local BA / loop closing
        if final.is_file():
            tr.final = read_tum(final)
    tr.info = {"states": states, "vocabulary_load_s": round(load_s, 2)}
    return tr


def run_opencv(frames: list[RgbdFrame], K: CameraIntrinsics) -> Track:
    import cv2

    s = cv2.OdometrySettings()
    s.setCameraMatrix(np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1]], np.float32))
    odo = cv2.Odometry(cv2.OdometryType_RGB_DEPTH, s, cv2.OdometryAlgoType_COMMON)
    grey = [cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY) for f in frames]
    depth = [np.ascontiguousarray(f.depth_m, dtype=np.float32) for f in frames]
    tr = Track(frames=len(frames))
    lost = 0
    ref, T_ref = None, np.eye(4)
    for f, g, d in zip(frames, grey, depth, strict=True):
        t0 = time.perf_counter()
        cur = cv2.OdometryFrame(d, g)  # (depth, image)
        odo.prepareFrame(cur)
        ok, Rt = (True, np.eye(4)) if ref is None else odo.compute(cur, ref)  # Rt = T_ref_cur
        tr.elapsed_s += time.perf_counter() - t0
        if ok and np.all(np.isfinite(Rt)):
            T_ref = T_ref @ np.asarray(Rt, dtype=np.float64)
            ref = cur
            tr.t.append(f.t)
            tr.T.append(T_ref.copy())
        else:
            lost += 1
    tr.info = {"failed_compute": lost}
    return tr


# ---------------------------------------------------------------------------------------- benchmark
def evaluate_track(tr: Track, reader: TumRgbdReader) -> dict:
    """Metrics of the tracked poses (identical for every method) plus fps and counts."""
    out = {"frames": tr.frames, "tracked": len(tr.t), "tracked_ratio": len(tr.t) / max(tr.frames, 1),
           "fps": tr.frames / tr.elapsed_s if tr.elapsed_s > 0 else float("nan"), "elapsed_s": tr.elapsed_s,
           **tr.info}
    if reader.has_groundtruth and len(tr.t) >= 3:
        m = evaluate(np.array(tr.t), np.array(tr.T), reader.gt_times, reader.gt_poses, n_frames=tr.frames)
        out["metrics"] = {k: v for k, v in m.as_dict().items() if k != "T_ref_est"}
        if tr.final is not None and len(tr.final[0]) >= 3:
            m = evaluate(*tr.final, reader.gt_times, reader.gt_poses, n_frames=tr.frames)
            out["metrics_final"] = {k: v for k, v in m.as_dict().items() if k != "T_ref_est"}
    return out


def _median(runs: list[dict], key: str, sub: str | None = None) -> float:
    vals = [(r.get(sub, {}) if sub else r).get(key, float("nan")) for r in runs]
    vals = [v for v in vals if v is not None and np.isfinite(v)]
    return float(statistics.median(vals)) if vals else float("nan")


def summarise(runs: list[dict]) -> dict:
    """Medians over repeats."""
    return {
        "ate_rmse_m": _median(runs, "ate_rmse_m", "metrics"),
        "rpe_trans_m_s": _median(runs, "rpe_trans_m_s", "metrics"),
        "rpe_rot_deg_s": _median(runs, "rpe_rot_deg_s", "metrics"),
        "fps": _median(runs, "fps"),
        "tracked_ratio": _median(runs, "tracked_ratio"),
        "frames": runs[0]["frames"],
        "tracked": int(_median(runs, "tracked")),
        **({"ate_rmse_final_m": _median(runs, "ate_rmse_m", "metrics_final"),
            "rpe_trans_final_m_s": _median(runs, "rpe_trans_m_s", "metrics_final")}
           if any("metrics_final" in r for r in runs) else {}),
    }


def table(summary: dict[str, dict]) -> str:
    head = f"{'method':<10} {'ATE RMSE [m]':>12} {'RPE t [m/s]':>12} {'RPE r [deg/s]':>14} {'fps':>8} {'tracked':>18}"
    lines = [head, "-" * len(head)]
    for name, s in summary.items():
        tracked = f"{s['tracked_ratio']:.3f} ({s['tracked']}/{s['frames']})"
        lines.append(f"{name:<10} {s['ate_rmse_m']:>12.4f} {s['rpe_trans_m_s']:>12.4f} {s['rpe_rot_deg_s']:>14.3f} "
                     f"{s['fps']:>8.1f} {tracked:>18}")
    for name, s in summary.items():
        if "ate_rmse_final_m" in s:
            lines.append(f"{name}: live per-frame poses above; its final re-optimised trajectory (SaveTrajectoryTUM) "
                         f"has ATE {s['ate_rmse_final_m']:.4f} m, RPE t {s['rpe_trans_final_m_s']:.4f} m/s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="RGB-D odometry peer benchmark: ours vs ORB-SLAM3 vs OpenCV")
    p.add_argument("path", nargs="?", default=str(DEFAULT_DATA), help="TUM-layout RGB-D folder")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--out", default=None, help="output folder (default runs/peers-<UTC>/)")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.add_argument("--vocab-k", type=int, default=10)
    p.add_argument("--vocab-L", type=int, default=5)
    p.add_argument("--vocab-images", type=int, default=480)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(name)s: %(message)s")
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    unknown = set(methods) - set(METHODS)
    if unknown:
        p.error(f"unknown methods {sorted(unknown)} (choose from {', '.join(METHODS)})")
    out = Path(a.out) if a.out else REPO / "runs" / f"peers-{datetime.now(UTC):%Y%m%dT%H%M%SZ}"
    out.mkdir(parents=True, exist_ok=True)

    reader = TumRgbdReader(a.path, max_frames=a.max_frames)
    frames = list(reader)  # decoded once, before any clock
    K = reader.intrinsics
    log.info("%s: %d frames decoded, intrinsics %s", a.path, len(frames), K)

    vocab_info: dict = {}
    runners: dict[str, Callable[[], Track]] = {
        "ours": lambda: run_ours(frames, K),
        "opencv": lambda: run_opencv(frames, K),
    }
    if "orbslam3" in methods:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from orb_vocabulary import VocabParams, cached_vocabulary

        vocab_path, stats = cached_vocabulary(VocabParams(k=a.vocab_k, L=a.vocab_L, n_images=a.vocab_images))
        vocab_info = {"path": str(vocab_path), **stats,
                      "note": "trained on MuJoCo simulator frames (not the test sequence); "
                              "official ORBvoc.txt unavailable"}
        runners["orbslam3"] = lambda: run_orbslam3(frames, K, vocab_path)

    load_before = os.getloadavg()
    results: dict[str, dict] = {}
    for name in methods:
        runs = []
        for rep in range(a.repeats):
            log.info("%s: repeat %d/%d", name, rep + 1, a.repeats)
            tr = runners[name]()
            res = evaluate_track(tr, reader)
            runs.append(res)
            log.info("%s: %s", name, {k: v for k, v in res.items() if k != "metrics"} | res.get("metrics", {}))
            suffix = "" if rep == 0 else f"-r{rep}"
            write_tum(out / f"{name}{suffix}.tum", np.array(tr.t), np.array(tr.T).reshape(-1, 4, 4))
            if tr.final is not None:
                write_tum(out / f"{name}-final{suffix}.tum", *tr.final)
        results[name] = {"summary": summarise(runs), "runs": runs}
    load_after = os.getloadavg()

    summary = {n: r["summary"] for n, r in results.items()}
    report = {"data": str(Path(a.path).resolve()), "frames": len(frames), "repeats": a.repeats,
              "command": " ".join([".venv/bin/python", "benchmarks/odometry_peers.py", *(argv or sys.argv[1:])]),
              "utc": datetime.now(UTC).isoformat(timespec="seconds"), "cpus": os.cpu_count(),
              "loadavg_before": load_before, "loadavg_after": load_after, "vocabulary": vocab_info,
              "summary": summary, "methods": results}
    (out / "results.json").write_text(json.dumps(report, indent=2, default=str))
    log.info("wrote %s", out)
    if a.json:
        sys.stdout.write(json.dumps(report, indent=2, default=str) + "\n")
    else:
        sys.stdout.write(table(summary) + "\n")
        sys.stdout.write(f"({len(frames)} frames, median of {a.repeats} repeat(s), load "
                         f"{load_before[0]:.2f} -> {load_after[0]:.2f} on {os.cpu_count()} cores; "
                         f"trajectories in {out})\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
