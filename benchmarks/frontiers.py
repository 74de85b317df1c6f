"""Frontier detection (§4.4): time of one ``detect_frontiers`` call on a 20 x 20 m grid at 5 cm (400 x 400).

Run: .venv/bin/python benchmarks/frontiers.py [--repeats 200] [--pin-core 0] [--python]

The grid is a partially observed floor plan: four rooms and a corridor (10 cm walls with doors, pillars
and furniture blocks), seen by ray casting from a take-off spin plus a few 60-degree RGB-D views along a
short flight (4 m range, 0.25 degree rays), with 0.2 % of the seen free cells knocked back to unknown
(the holes a projected OctoMap has). Everything unseen is UNKNOWN. Times: the median over ``--repeats``
calls (with the 10th/90th percentiles) for ``method="wfd"`` (Numba) and ``method="vectorised"``
(scipy.ndimage), first-call JIT time separately; ``--python`` also times the same WFD kernel in pure
Python once. The machine is shared: the load average is printed beside the table. Measures only; no
test asserts times. Target (docs/design.md): <= 5 ms on one core.
"""

from __future__ import annotations

import argparse
import logging
import os
import time

import numpy as np

from skyscout.explore import ExploreConfig, detect_frontiers
from skyscout.explore import frontiers as fr
from skyscout.slam.mapping import CellState, OccupancyGrid2D

log = logging.getLogger("bench")

RES_M = 0.05
SIZE_M = 20.0


def floor_plan(res_m: float = RES_M) -> np.ndarray:
    """(H, W) bool ground-truth occupancy of the 20 x 20 m plan (row = y, column = x)."""
    n = round(SIZE_M / res_m)
    occ = np.zeros((n, n), bool)

    def box(x0: float, y0: float, x1: float, y1: float, value: bool = True) -> None:
        occ[round(y0 / res_m):round(y1 / res_m), round(x0 / res_m):round(x1 / res_m)] = value

    t = 0.1  # wall thickness
    box(0, 0, SIZE_M, t), box(0, SIZE_M - t, SIZE_M, SIZE_M), box(0, 0, t, SIZE_M), box(SIZE_M - t, 0, SIZE_M, SIZE_M)
    # corridor along y = 9..11 m between two rows of rooms; rooms split at x = 10 m
    box(0, 9.0 - t, SIZE_M, 9.0), box(0, 11.0, SIZE_M, 11.0 + t)
    box(10.0, 0, 10.0 + t, 9.0), box(10.0, 11.0, 10.0 + t, SIZE_M)
    for x_door in (3.0, 14.0):  # doors 1 m wide into each room
        box(x_door, 9.0 - t, x_door + 1.0, 9.0, False), box(x_door, 11.0, x_door + 1.0, 11.0 + t, False)
    box(10.0, 4.0, 10.0 + t, 5.0, False)  # a door between the two lower rooms
    # furniture and pillars
    for x0, y0, x1, y1 in [(2, 2, 4, 3), (6, 5, 6.4, 5.4), (12, 2, 13.5, 2.8), (16, 6, 18, 7), (5, 14, 7, 15),
                           (13, 13, 13.4, 13.4), (16, 16, 18.5, 17), (1, 17, 2, 19), (8, 9.8, 8.4, 10.2)]:
        box(x0, y0, x1, y1)
    return occ


def observe(occ: np.ndarray, views: list[tuple[float, float, float, float]], rng: np.random.Generator,
            res_m: float = RES_M, range_m: float = 4.0, step_deg: float = 0.25) -> np.ndarray:
    """(H, W) int8 CellState grid seen by ray casting from views (x, y, yaw_deg, fov_deg)."""
    h, w = occ.shape
    seen_free = np.zeros_like(occ)
    seen_occ = np.zeros_like(occ)
    steps = np.arange(0.0, range_m, res_m / 2)
    for x, y, yaw_deg, fov_deg in views:
        ang = np.deg2rad(yaw_deg + np.arange(-fov_deg / 2, fov_deg / 2, step_deg))
        px = x + np.cos(ang)[:, None] * steps[None, :]
        py = y + np.sin(ang)[:, None] * steps[None, :]
        c = np.clip((px / res_m).astype(np.int64), 0, w - 1)
        r = np.clip((py / res_m).astype(np.int64), 0, h - 1)
        hit = occ[r, c]
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), len(steps))
        before = np.arange(len(steps))[None, :] < first[:, None]
        seen_free[r[before], c[before]] = True
        rays = np.flatnonzero(first < len(steps))
        seen_occ[r[rays, first[rays]], c[rays, first[rays]]] = True
    data = np.full((h, w), CellState.UNKNOWN, np.int8)
    data[seen_free] = CellState.FREE
    data[seen_occ] = CellState.OCCUPIED
    free = np.flatnonzero(data.ravel() == CellState.FREE)
    holes = rng.choice(free, size=int(0.002 * len(free)), replace=False)
    data.ravel()[holes] = CellState.UNKNOWN
    return data


EARLY = [(3.0, 5.0, 0.0, 360.0), (5.0, 6.5, 20.0, 60.0), (7.0, 7.0, -30.0, 60.0), (3.5, 8.5, 90.0, 60.0),
         (3.5, 10.0, 0.0, 60.0), (6.0, 10.0, 0.0, 60.0), (8.0, 10.0, 180.0, 60.0), (3.5, 12.0, 80.0, 60.0)]
# late in the flight: a spin in every room and along the corridor, plus the early views
LATE = EARLY + [(x, y, 0.0, 360.0) for x, y in [(7.5, 3.0), (14.0, 3.0), (17.0, 4.0), (12.0, 10.0), (17.0, 10.0),
                                                (3.0, 15.0), (7.5, 17.0), (14.5, 15.0), (12.0, 18.0)]]


def benchmark_grid(state: str = "early", seed: int = 0) -> tuple[OccupancyGrid2D, tuple[float, float]]:
    """The benchmark grid ("early" or "late" in the flight) and the robot position (world x, y metres)."""
    views = EARLY if state == "early" else LATE
    data = observe(floor_plan(), views, np.random.default_rng(seed))
    return OccupancyGrid2D(data, (0.0, 0.0), RES_M), (3.5, 10.0)


def _timed(fn, repeats: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out * 1e3


def run_state(state: str, repeats: int, python: bool) -> None:
    grid, robot = benchmark_grid(state)
    counts = grid.counts()
    log.info("\n== %s: grid %dx%d at %.2f m (%.0f x %.0f m): free %d, occupied %d, unknown %d; robot at (%.1f, %.1f) m",
             state, grid.shape[1], grid.shape[0], grid.resolution_m, grid.shape[1] * RES_M, grid.shape[0] * RES_M,
             counts["free"], counts["occupied"], counts["unknown"], *robot)
    cfg = ExploreConfig()
    results = {m: detect_frontiers(grid, robot, cfg, method=m) for m in ("wfd", "vectorised")}
    a, b = results["wfd"], results["vectorised"]
    same = len(a.frontiers) == len(b.frontiers) and all(
        np.array_equal(p.cells, q.cells) for p, q in zip(a.frontiers, b.frontiers, strict=True))
    log.info("frontiers: %d kept (%d cells), %d below %.2f m dropped; reachable free cells %d; methods agree: %s",
             len(a.frontiers), sum(f.size for f in a.frontiers), a.dropped, cfg.min_frontier_size_m,
             a.reachable_cells, same)
    assert a.map_dequeues is not None and a.frontier_dequeues is not None
    log.info("WFD dequeues: outer %d (max per cell %d), inner %d (max per cell %d)",
             a.map_dequeues.sum(), a.map_dequeues.max(), a.frontier_dequeues.sum(), a.frontier_dequeues.max())
    rows = []
    for m in ("wfd", "vectorised"):
        t = _timed(lambda m=m: detect_frontiers(grid, robot, cfg, method=m), repeats)
        rows.append((f"detect_frontiers(method={m!r})", t))
    data = np.ascontiguousarray(grid.data)
    r0, c0 = a.start_cell
    kernel = fr._wfd_kernel()
    rows.append(("  WFD kernel only (with padding)",
                 _timed(lambda: fr._run_wfd(kernel, data, r0, c0, cfg.connectivity), repeats)))
    rows.append(("  vectorised labelling only",
                 _timed(lambda: fr._vectorised(data, r0, c0, cfg.connectivity), repeats)))
    rows.append(("  grid check only", _timed(lambda: fr._check_grid(grid), repeats)))
    if python:
        rows.append(("WFD kernel, pure Python (1 call)",
                     _timed(lambda: fr._run_wfd(fr._wfd_python, data, r0, c0, cfg.connectivity), 1)))
    log.info("\n%-40s %9s %9s %9s", "step", "p10 ms", "median ms", "p90 ms")
    for name, t in rows:
        log.info("%-40s %9.3f %9.3f %9.3f", name, *np.percentile(t, [10, 50, 90]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--pin-core", type=int, default=None, help="pin this process to one CPU core")
    ap.add_argument("--python", action="store_true", help="also time the pure-Python WFD kernel once")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.pin_core is not None:
        os.sched_setaffinity(0, {args.pin_core})
    t0 = time.perf_counter()
    fr.warmup()
    log.info("WFD backend %s, first-call JIT compile %.2f s", fr.wfd_backend(), time.perf_counter() - t0)
    for state in ("early", "late"):
        run_state(state, args.repeats, args.python)
    log.info("target: <= 5 ms per detection on one core (docs/design.md; the dissertation says only 'fast')")
    log.info("load average (1, 5, 15 min): %.2f %.2f %.2f on %d CPUs; pinned: %s", *os.getloadavg(),
             os.cpu_count() or 0, args.pin_core)


if __name__ == "__main__":
    main()
