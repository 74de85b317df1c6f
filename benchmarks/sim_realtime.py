"""Simulator real-time factor: physics + RGB-D 640x480@30 Hz + rangefinder + IMU, controller in the loop.

Run: .venv/bin/python benchmarks/sim_realtime.py [--seconds 10] [--repeats 3]
Same library function as `skyscout sim bench --json`. Target: >= 3x real time on one core.
"""

from __future__ import annotations

import argparse
import logging

from skyscout.config import load_settings
from skyscout.tools.bench import simulator_benchmark

log = logging.getLogger("bench")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scene", default="room")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    rows = []
    cameras = [("640x480 @ 30 Hz", []), ("320x240 @ 30 Hz", ["sim.camera.width=320", "sim.camera.height=240"])]
    for label, overrides in cameras:
        r = simulator_benchmark(args.scene, load_settings(None, overrides), args.seconds, args.repeats)
        rows.append((label, r))
    log.info("%-18s %12s %10s %11s   %s", "camera", "real-time x", "render ms", "physics us", "target")
    for label, r in rows:
        log.info(
            "%-18s %12.2f %10.2f %11.1f   >= 3x (design: ~9 ms render)",
            label, r["realtime_factor"], r["render_ms"], r["physics_us"],
        )


if __name__ == "__main__":
    main()
