"""The final map's assembly (§4.1.5) on real data: OctoMap through pyoctomap against the compiled pass.

Run: .venv/bin/python benchmarks/map_assembly.py [--kitchen PATH] [--frames 1000] [--every 5] [--repeats 3]

Node clouds: every ``--every``-th frame of 7-Scenes redkitchen (Kinect v1 640x480), ``depth_cloud`` with
the default MapConfig, placed at the ground-truth poses. Rows: one eager ``insert_node`` per node (what
``rebuild`` did before), the lazy batch ``insert_nodes`` (then ``to_max_likelihood``), and
``rebuild_max_likelihood`` (slam.assembly). Each row: the median of ``--repeats`` timings, then the first
``leaves`` of the result (what the evaluation's grid and completeness read): a walk of the OctoMap tree, or
the leaves the compiled pass hands over. The ``.bt``
bytes of every row's maximum-likelihood tree are compared with the first's. The dissertation gives no
figure for this step; it is the post-flight cost of ``skyscout explore`` (its one-core target).
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from skyscout.slam.mapping import MapConfig, OccupancyMap3D, depth_cloud
from skyscout.sources.tum import TumRgbdReader

log = logging.getLogger("bench")
DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "7scenes-redkitchen"


def _nodes(folder: Path, frames: int, every: int, config: MapConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    reader = TumRgbdReader(folder, max_frames=frames)
    nodes = []
    for k, frame in enumerate(reader):
        T = reader.groundtruth(frame.t)
        if k % every or T is None:
            continue
        cloud = depth_cloud(frame.depth_m, reader.intrinsics, config.pixel_stride, config.max_range_m,
                            config.min_range_m, config.cloud_voxel_m)
        nodes.append((T, cloud))
    return nodes


def _eager(nodes, config):
    m = OccupancyMap3D(config)
    for T, cloud in nodes:
        m.insert_node(T, cloud)
    return m


def _lazy(nodes, config):
    m = OccupancyMap3D(config)
    m.insert_nodes(nodes)
    return m


def _compiled(nodes, config):
    m = OccupancyMap3D(config)
    m.rebuild_max_likelihood(nodes)
    return m


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kitchen", type=Path, default=DATA)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stdout)
    if not a.kitchen.is_dir():
        log.error("no redkitchen folder at %s (see ../shared/data/README.md)", a.kitchen)
        sys.exit(2)
    config = MapConfig()
    nodes = _nodes(a.kitchen, a.frames, a.every, config)
    n_pts = int(np.median([len(c) for _, c in nodes]))
    _compiled(nodes[:2], config)  # JIT (cached on disk after the first run)
    load0 = os.getloadavg()[0]
    rows, reference = [], None
    for label, build in (("OctoMap, one insert_node per node", _eager), ("OctoMap, insert_nodes (lazy)", _lazy),
                         ("compiled (rebuild_max_likelihood)", _compiled)):
        times, m = [], None
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            m = build(nodes, config)
            if build is not _compiled:
                m.to_max_likelihood()  # the final map is maximum likelihood either way
            times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        centres, _, occupied = m.leaves()
        walk = time.perf_counter() - t0
        bt = m.tree.writeBinary()
        reference = reference if reference is not None else bt
        rows.append((label, statistics.median(times), walk, len(centres), int(occupied.sum()), bt == reference))
    log.info("redkitchen, %d nodes (every %d-th of %d frames), median %d points each, %d repeats, load %.1f -> %.1f",
             len(nodes), a.every, a.frames, n_pts, a.repeats, load0, os.getloadavg()[0])
    log.info("| assembly | s (median) | per node ms | then leaf walk s | leaves | occupied | .bt = first row |")
    log.info("|---|---|---|---|---|---|---|")
    for label, t, walk, n_leaves, n_occ, same in rows:
        log.info("| %s | %.2f | %.1f | %.2f | %d | %d | %s |", label, t, 1e3 * t / len(nodes), walk, n_leaves, n_occ,
                 "yes" if same else "NO")
    log.info("speed-up of the compiled pass over one insert_node per node: %.1f x", rows[0][1] / rows[2][1])
    if not all(r[5] for r in rows):
        log.error("the trees differ")
        sys.exit(1)


if __name__ == "__main__":
    main()
