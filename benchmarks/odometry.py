"""Our F2M odometry on real data and in the simulator, beside the dissertation and the targets.

Run: .venv/bin/python benchmarks/odometry.py [--repeats 3] [--one-core] [--kitchen PATH] [--sim-seconds 60]

Rows: 7-Scenes redkitchen (1000 frames, Kinect v1 640x480) and a 60 s survey flight through ``room``
(640x480 at 30 Hz). The same library function as ``skyscout odometry PATH --json``. ATE is deterministic
for a given input; fps is the median over the repeats (odometry alone; "loop" includes decoding or
simulation and rendering). ``--one-core`` pins the process to one CPU and OpenCV to one thread.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
from pathlib import Path

import cv2

from skyscout.config import load_settings
from skyscout.tools.odometry import run_odometry

log = logging.getLogger("bench")
DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "7scenes-redkitchen"


def _row(label: str, runs: list[dict], anchor: str) -> str:
    r = runs[0]
    fps = statistics.median(x["fps"] for x in runs)
    loop = statistics.median(x["fps_loop"] for x in runs)
    cpu = statistics.median(x["fps_cpu"] for x in runs)
    ax = r["rmse_axes"]
    return (f"{label:<24} {r['frames']:>6} {r['tracked_ratio']:>7.3f} {100 * r['ate_rmse_m']:>8.2f} "
            f"{100 * r['rpe_trans_m_per_s']:>8.2f} {r['rpe_rot_deg_per_s']:>8.2f} "
            f"{100 * ax['x_m']:>5.1f}/{100 * ax['y_m']:.1f}/{100 * ax['z_m']:.1f} {ax['yaw_deg']:>6.2f} "
            f"{fps:>7.1f} {cpu:>7.1f} {loop:>7.1f} {r['resets']:>4}   {anchor}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--one-core", action="store_true", help="pin to CPU 0 and cv2.setNumThreads(1)")
    ap.add_argument("--kitchen", type=Path, default=DATA)
    ap.add_argument("--sim-seconds", type=float, default=60.0, help="0: skip the simulated flight")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for name in ("skyscout.flight", "skyscout.slam.odometry", "skyscout.sources.tum"):
        logging.getLogger(name).setLevel(logging.WARNING)
    if args.one_core:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        cv2.setNumThreads(1)
    settings = load_settings(None, ["run.runs_dir=runs/bench"])
    rows = []
    if args.kitchen.is_dir():
        runs = [run_odometry(str(args.kitchen), settings) for _ in range(args.repeats)]
        rows.append(_row("7-Scenes redkitchen", runs, "ORB-SLAM3 4.76 cm / 57 fps; target <= 4.8 cm, >= 30 fps"))
    else:
        log.warning("no %s: the real-data row is skipped", args.kitchen)
    if args.sim_seconds > 0:
        runs = [run_odometry("sim:room", settings, max_time_s=args.sim_seconds) for _ in range(args.repeats)]
        rows.append(_row(f"sim room {args.sim_seconds:.0f} s", runs, "target ATE < 3 cm; dissertation 5.5-6.9 Hz"))
    log.info("cores: %s, OpenCV threads: %d, load average: %s", "1 (pinned)" if args.one_core else os.cpu_count(),
             cv2.getNumThreads(), " ".join(f"{x:.2f}" for x in os.getloadavg()))
    log.info("%-24s %6s %7s %8s %8s %8s %14s %6s %7s %7s %7s %4s   %s", "sequence", "frames", "tracked", "ATE cm",
             "RPE cm/s", "RPE d/s", "RMSE x/y/z cm", "yaw d", "fps", "fps cpu", "loop", "rst", "anchor")
    for row in rows:
        log.info(row)


if __name__ == "__main__":
    main()
