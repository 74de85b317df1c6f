"""Height estimation (§4.2): time per rangefinder sample, default vs paper mode, and what each difference buys.

Run: .venv/bin/python benchmarks/height_hough.py [--repeats 3] [--ablation]

Timing: one ``HeightEstimator.update_range`` call = add the point (Hough votes) + ground plane (peak
search, refinement) + gate + filter update, on a synthetic zig-zag flight over two tables (50 Hz
rangefinder, 200 Hz IMU, 30 Hz odometry). Beside: the dissertation's 165-205 ms per ground-plane update
(§4.2.2, run every 200 ms) and our target of <= 2 ms per sample (50 Hz sustained on one core).

--ablation: accuracy on three synthetic flights for default mode with each of its differences from the
paper switched off in turn (docs/height.md quotes this table). Measures only; no test asserts times.
"""

from __future__ import annotations

import argparse
import logging
import math
import time

import numpy as np

from skyscout.height import HeightConfig, HeightEstimator, HoughConfig, Plane, plane_angle_deg, plane_distance_m
from skyscout.height.synthetic import Box, Flight, Scene, Trajectory, simulate_flight, zigzag_trajectory
from skyscout.messages import ImuSample, PoseEstimate, RangeSample

log = logging.getLogger("bench")

# the height course (src/skyscout/sim/scenes/height-course.yaml): 6 m legs, a 1.0 m and a 0.8 m table
# under legs 2 and 4 (axis-aligned here, covering the path where it crosses them), and a 0.5 m box by
# the first corner, where the vehicle hovers over it for a while
COURSE = Scene(
    boxes=(
        Box((6.6, 1.2, 0.0), (7.8, 2.4, 1.0)),
        Box((16.2, 1.2, 0.0), (17.4, 2.4, 0.8)),
        Box((4.4, 2.6, 0.0), (5.2, 3.4, 0.5)),
    )
)
# 3 m legs at 1 m with a 0.5 m box where the vehicle brakes for a corner: the tilted beam also hits the
# box's side, between the floor and the 0.3 m gate
EDGE = Scene(boxes=(Box((2.0, 0.8, 0.0), (2.8, 1.6, 0.5)),))
# white noise as configured for the estimator (kalman.accel_std_m_s2 = 0.1 allows for vibration), a
# constant accelerometer bias like the simulator's random walk reaches in a few minutes, 30 Hz odometry
NOISE = dict(accel_std_m_s2=0.1, accel_bias_m_s2=(0.02, -0.02, 0.05), range_std_m=0.003, pose_std_m=0.005,
             pose_rate_hz=30.0)  # fmt: skip


def run(cfg: HeightConfig, flight: Flight) -> tuple[HeightEstimator, np.ndarray, np.ndarray, np.ndarray]:
    """Replay; per-sample wall time of update_range (s), height error (m), plane-update flags."""
    est = HeightEstimator(cfg)
    times, errors, plane_updates = [], [], []
    truth = dict(zip(flight.range_t, flight.true_height_m, strict=False))
    for m in flight.messages:
        if isinstance(m, RangeSample):
            t0 = time.perf_counter()
            e = est.update_range(m)
            times.append(time.perf_counter() - t0)
            plane_updates.append(est.ground._t_plane == m.t)
            errors.append(e.height_m - truth[m.t] if e is not None else math.nan)
        elif isinstance(m, ImuSample):
            est.update_imu(m)
        elif isinstance(m, PoseEstimate):
            est.update_odometry(m)
    return est, np.array(times), np.array(errors), np.array(plane_updates)


def timing(repeats: int) -> None:
    flight = simulate_flight(zigzag_trajectory(1.5, 6.0, 2, 0.5), COURSE, seed=0, **NOISE)  # type: ignore[arg-type]
    rows = [("default (hough)", HeightConfig()), ("paper", HeightConfig(mode="paper")),
            ("default, ransac", HeightConfig(baseline="ransac"))]  # fmt: skip
    log.info("%d rangefinder samples per run, %d runs each", len(flight.range_t), repeats)
    log.info("%-17s %10s %9s %9s %9s %14s   %s", "mode", "median ms", "mean ms", "p95 ms", "max ms",
             "plane upd. ms", "dissertation / target")  # fmt: skip
    for name, cfg in rows:
        per_run = [run(cfg, flight) for _ in range(repeats)]
        t = np.median(np.stack([r[1] for r in per_run]), axis=0) * 1e3  # per-sample median over repeats
        upd = per_run[0][3]
        plane_ms = float(np.median(t[upd])) if upd.any() else math.nan
        log.info("%-17s %10.3f %9.3f %9.3f %9.2f %14.2f   165-205 ms per plane update / <= 2 ms per sample",
                 name, np.median(t), t.mean(), np.percentile(t, 95), t.max(), plane_ms)  # fmt: skip


def ablation() -> None:
    course = simulate_flight(zigzag_trajectory(1.5, 6.0, 5, 0.5), COURSE, seed=1, **NOISE)  # type: ignore[arg-type]
    takeoff = simulate_flight(  # vertical take-off, then a quick 1.5 m dash (the vehicle tilts ~10 deg)
        Trajectory([(0.0, (0, 0, 0.1)), (1.0, (0, 0, 0.1)), (4.0, (0, 0, 1.5)), (5.0, (0, 0, 1.5)),
                    (6.5, (1.5, 0, 1.5)), (7.5, (1.5, 0, 1.5))]),  # fmt: skip
        seed=2, **NOISE,  # type: ignore[arg-type]
    )
    tilt = Plane.from_angles(math.radians(30.0), math.radians(3.0), 0.0)
    tilted = simulate_flight(
        Trajectory([(0.0, (0, 0, 0.1)), (1.0, (0, 0, 0.1)), (4.0, (0, 0, 1.2)), (14.0, (4, 3, 1.4)),
                    (24.0, (8, 0, 1.2)), (25.0, (8, 0, 1.2))]),  # fmt: skip
        Scene(tilt), seed=3, **NOISE,  # type: ignore[arg-type]
    )
    edge = simulate_flight(zigzag_trajectory(), EDGE, seed=1, **NOISE)  # type: ignore[arg-type]
    climb = simulate_flight(  # 2 m/s peak climb to 3 m
        Trajectory([(0.0, (0, 0, 0.1)), (0.5, (0, 0, 0.1)), (2.7, (0, 0, 3.0)), (3.5, (0, 0, 3.0))]),
        seed=4, **NOISE,  # type: ignore[arg-type]
    )
    paper_hough = HeightConfig(mode="paper").effective().hough
    variants = [
        ("default", {}),
        ("paper", {"mode": "paper"}),
        ("- cone grid (paper's sphere, 0.1 m)", {"hough": HoughConfig(**paper_hough.model_dump())}),
        ("- finer rho (0.1 m)", {"hough": HoughConfig(rho_step_m=0.1)}),
        ("- least-squares refinement", {"refine": False}),
        ("- beam-direction point", {"tilt_correction": False}),
        ("- pose interpolation", {"interpolate_pose": False}),
        ("- beam observation (z - z_plane)", {"observation": "plane"}),
        ("- take-off prior", {"takeoff_prior": False}),
        ("- take-off prior & refinement", {"takeoff_prior": False, "refine": False}),
        ("- odometry carry-over", {"odometry_carry": False}),
        ("- innovation gate", {"innovation_gate_sigma": 0.0}),
        ("- accelerometer bias tracking", {"accel_bias_tau_s": 0.0}),
        ("- plane every sample (200 ms)", {"plane_period_s": 0.2}),
        ("baseline ransac", {"baseline": "ransac"}),
    ]
    log.info("%-37s %8s %8s %9s %9s %9s %9s %7s %10s %10s %9s %8s %8s", "variant", "rms cm", "max cm", "obj. cm",
             "angle deg", "dist cm", "t-off cm", "no est", "tilt rms", "tilt deg", "climb cm", "edge cm",
             "ms/smp")  # fmt: skip
    for name, upd in variants:
        cfg = HeightConfig(**upd)
        est, t, err, _ = run(cfg, course)
        obj = course.over_object
        _, _, err_to, _ = run(cfg, takeoff)
        est_tilt, _, err_ti, _ = run(cfg, tilted)
        plane = est.plane or Plane.level(math.nan)
        log.info(
            "%-37s %8.2f %8.2f %9.2f %9.3f %9.2f %9.2f %7d %10.2f %10.3f %9.2f %8.2f %8.3f",
            name, 100 * np.sqrt(np.nanmean(err**2)), 100 * np.nanmax(np.abs(err)), 100 * np.nanmax(np.abs(err[obj])),
            plane_angle_deg(plane, Plane.level(0.0)), 100 * plane_distance_m(plane, Plane.level(0.0)),
            100 * np.nanmax(np.abs(err_to)), int(np.isnan(err_to).sum()), 100 * np.sqrt(np.nanmean(err_ti**2)),
            plane_angle_deg(est_tilt.plane, tilt) if est_tilt.plane else math.nan,
            100 * np.nanmax(np.abs(run(cfg, climb)[2])), 100 * np.nanmax(np.abs(run(cfg, edge)[2])),
            1e3 * np.median(t),
        )  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ablation", action="store_true", help="also the accuracy table of docs/height.md")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("skyscout").setLevel(logging.WARNING)
    timing(args.repeats)
    if args.ablation:
        ablation()


if __name__ == "__main__":
    main()
