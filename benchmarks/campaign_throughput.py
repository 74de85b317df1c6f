"""Campaign throughput: runs per minute with 1 and 2 local workers and through a 2-worker Dask LocalCluster.

Run: .venv/bin/python benchmarks/campaign_throughput.py [--runs 2] [--repeats 2] [--keep DIR]

The same small spec every time (``--runs`` short height-test-5 flights and ``--runs`` short explore
flights on a 5 x 4 m room, as in tests/test_campaign.py), each repeat into a fresh output folder (so
nothing is skipped). A repeat's time is the whole ``run_campaign`` call: pool start-up, worker imports,
the runs, the report; the Dask cluster is started before the clock (a cluster outlives a campaign) but its
workers import skyscout on their first run, inside the clock. Median of the repeats; the ratio is to
1 local worker. The machine load (os.getloadavg) is printed before and after: on a shared machine the
ratios are only as good as the load was steady.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import yaml

from skyscout.campaign.runner import run_campaign
from skyscout.campaign.spec import load_spec

log = logging.getLogger("bench")

SMALL_ROOM = {
    "name": "small-room",
    "floor": {"size": [7.0, 6.0], "centre": [2.5, 2.0]},
    "walls": [
        {"start": [0.0, 0.0], "end": [5.0, 0.0]}, {"start": [5.0, 0.0], "end": [5.0, 4.0]},
        {"start": [5.0, 4.0], "end": [0.0, 4.0]}, {"start": [0.0, 4.0], "end": [0.0, 0.0]},
    ],
    "boxes": [{"centre": [3.5, 1.0, 0.5], "size": [0.6, 0.6, 1.0]}],
    "spawn": {"x": 1.2, "y": 2.0, "yaw_deg": 0.0},
}


def write_spec(folder: Path, runs: int) -> Path:
    (folder / "small.yaml").write_text(yaml.safe_dump(SMALL_ROOM))
    spec = {"name": "throughput", "experiments": [
        {"kind": "height-test", "test": 5, "runs": runs, "seed": 1,
         "overrides": {"sim.physics_rate_hz": 100, "sim.imu.rate_hz": 100, "sim.camera.rate_hz": 20,
                       "sim.rangefinder.rate_hz": 20}},
        {"kind": "explore", "scene": "small.yaml", "estimator": "groundtruth", "runs": runs, "max_time_s": 5.0,
         "mission_report": False, "overrides": {"sim.physics_rate_hz": 200, "sim.camera.rate_hz": 10,
                                                   "mission.camera_rate_hz": 10}},
    ]}
    path = folder / "spec.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=2, help="runs per experiment (2 experiments)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None, help="keep the output folders here")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for name in ("skyscout", "distributed"):
        logging.getLogger(name).setLevel(logging.WARNING)
    root = args.keep or Path(tempfile.mkdtemp(prefix="campaign-bench-"))
    root.mkdir(parents=True, exist_ok=True)
    spec = load_spec(write_spec(root, args.runs))
    n = 2 * args.runs
    load_before = os.getloadavg()
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        modes = {"local, 1 worker": ("local1", {"workers": 1}), "local, 2 workers": ("local2", {"workers": 2}),
                 "Dask LocalCluster, 2 workers": ("dask2", {"scheduler": cluster.scheduler_address})}
        times: dict[str, list[float]] = {label: [] for label in modes}
        for rep in range(args.repeats):
            for label, (slug, how) in modes.items():
                out = root / f"{slug}-{rep}"
                shutil.rmtree(out, ignore_errors=True)
                t0 = time.perf_counter()
                s = run_campaign(spec, out, tty=False, **how)
                dt = time.perf_counter() - t0
                if s["runs"]["ok"] != n:
                    log.warning("%s repeat %d: %d of %d runs ok", label, rep, s["runs"]["ok"], n)
                times[label].append(dt)
                log.info("%-30s repeat %d: %d runs in %.1f s (load %.2f)", label, rep, n, dt, os.getloadavg()[0])
    load_after = os.getloadavg()
    base = n / statistics.median(times["local, 1 worker"]) * 60.0
    log.info("")
    log.info("%-30s %9s %12s %10s   %s", "executor", "runs", "runs/minute", "ratio", "seconds per repeat")
    for label, ts in times.items():
        rate = n / statistics.median(ts) * 60.0
        log.info("%-30s %9d %12.2f %9.2fx   %s", label, n, rate, rate / base, ", ".join(f"{t:.1f}" for t in ts))
    log.info("load average (1, 5, 15 min): before %s, after %s; cores: %d", " ".join(f"{v:.2f}" for v in load_before),
             " ".join(f"{v:.2f}" for v in load_after), os.cpu_count() or 0)
    if args.keep is None:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
