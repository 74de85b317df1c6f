"""``make bench``: the per-block benchmarks one after another, each printing its table beside the
dissertation's figures.

Run: .venv/bin/python benchmarks/run_all.py [--with-missions]

Default (about 10-20 min on 2 cores): simulator real-time factor, height block (Hough), F2M odometry (real
data + a 60 s simulated flight), fusion, WFD frontiers, VFF / reachability / reactive stop, the final map's assembly
(real data).
``--with-missions`` adds three full ``room`` missions (benchmarks/mission.py), about 15-25 min more.
Not included: the GPL peers (benchmarks/odometry_peers.py, needs the ``bench`` extra) and the 30-minute
memory flight (benchmarks/slam_memory.py).
"""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
from pathlib import Path

log = logging.getLogger("bench")
HERE = Path(__file__).resolve().parent
QUICK = [
    ["sim_realtime.py"],
    ["height_hough.py"],
    ["odometry.py", "--repeats", "1"],
    ["fusion.py"],
    ["frontiers.py"],
    ["vff.py"],
    ["map_assembly.py", "--repeats", "3"],
]
MISSIONS = [["mission.py", "--scene", "room", "--runs", "3"], ["mission.py", "--scene", "doorways", "--runs", "1"]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--with-missions", action="store_true")
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stdout)
    failed = []
    for cmd in QUICK + (MISSIONS if a.with_missions else []):
        log.info("\n==== %s", " ".join(cmd))
        r = subprocess.run([sys.executable, str(HERE / cmd[0]), *cmd[1:]])
        if r.returncode != 0:
            failed.append(cmd[0])
    if failed:
        log.info("failed: %s", ", ".join(failed))
        sys.exit(1)


if __name__ == "__main__":
    main()
