"""Frontier detection on the 2-D grid (dissertation §4.4): the Wavefront Frontier Detector.

WFD (Keidar & Kaminka 2012/2014) runs two breadth-first searches. The outer BFS starts at the
robot's cell and spreads over known-free space. When it dequeues a *frontier cell* it starts an inner
BFS from that cell, which collects the connected group of frontier cells (one ``Frontier``). Four marks
per cell make sure no cell is scanned twice:

- Map-Open-List (``MAP_OPEN``): put on the outer queue;
- Map-Close-List (``MAP_CLOSE``): dequeued and expanded by the outer BFS;
- Frontier-Open-List (``FRONTIER_OPEN``): put on an inner queue;
- Frontier-Close-List (``FRONTIER_CLOSE``): dequeued and tested by an inner BFS.

The outer BFS enqueues a neighbour only if it is not Map-Open/Map-Close; the inner BFS only if it is not
Frontier-Open/Frontier-Close/Map-Close. So every cell is dequeued at most once by the outer BFS and at
most once by all inner BFSs together; ``FrontierResult.map_dequeues`` / ``frontier_dequeues`` count it.

Definitions and choices (docs/exploration.md):

- A frontier cell is a FREE cell with at least one UNKNOWN cell among its 8 neighbours. Cells outside
  the grid are not unknown (the grid bounds are the exploration bounds).
- The outer BFS moves only through FREE cells (the paper also lets it step onto unknown cells that touch
  free space; we keep to known-free space, so frontiers behind a one-cell unknown gap are not
  reported). Outer and inner BFS use the same ``connectivity`` (4 by default: no leaks through
  one-cell diagonal walls). With the 8-neighbour frontier test, the frontier along a straight or
  diagonal boundary is 4-connected, so 4 does not split it.
- The paper marks a whole new frontier Map-Close-List, so the outer BFS never expands *through* its
  cells: free space reachable only through frontier cells (a corridor whose walls are not yet seen)
  would never be scanned. Here a frontier cell is Map-Close only when the outer BFS itself dequeues it
  (extraction marks it Frontier-Close, which is what keeps it from being extracted again), so every
  frontier of the robot's free component is found.
- Frontiers are reported in raster order of their first cell (lowest row-major index), cells in raster
  order, so both methods give identical lists.

``method="vectorised"`` computes the same set with scipy.ndimage: label the FREE cells, keep the
robot's component, intersect with the frontier-cell mask, label that with the same connectivity.

Conventions as ``skyscout.slam.mapping.OccupancyGrid2D``: row = y index, column = x index, world ENU
metres, cell centres at ``origin + (index + 0.5) * resolution``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage

from skyscout.errors import InputError
from skyscout.explore.config import ExploreConfig
from skyscout.slam.mapping import CellState, OccupancyGrid2D

__all__ = [
    "FRONTIER_CLOSE",
    "FRONTIER_OPEN",
    "MAP_CLOSE",
    "MAP_OPEN",
    "Frontier",
    "FrontierDetector",
    "FrontierResult",
    "NoFreeCell",
    "detect_frontiers",
    "frontier_mask",
    "warmup",
    "wfd_backend",
]

log = logging.getLogger(__name__)

MAP_OPEN = 1
MAP_CLOSE = 2
FRONTIER_OPEN = 4
FRONTIER_CLOSE = 8

_FREE = int(CellState.FREE)
_UNKNOWN = int(CellState.UNKNOWN)

# neighbour offsets (row, col); the order only changes the BFS order, never the result
_OFFSETS = {
    4: (np.array([-1, 0, 0, 1], np.int64), np.array([0, -1, 1, 0], np.int64)),
    8: (np.array([-1, -1, -1, 0, 0, 1, 1, 1], np.int64), np.array([-1, 0, 1, -1, 1, -1, 0, 1], np.int64)),
}


# ------------------------------------------------------------------------------------------- records


@dataclass(frozen=True, eq=False)
class Frontier:
    """One connected group of frontier cells.

    ``cells`` (K, 2) int64 (row, col), raster order, read-only; ``size`` = K. ``centroid_xy_m``: mean of
    the cell centres (world x, y; may fall outside free space for a curved frontier). ``centroid_cell``:
    the frontier cell whose centre is nearest the centroid; ``nearest_cell``: the frontier cell whose
    centre is nearest (Euclidean) to the robot position. Every frontier cell lies in the robot's free
    component, so both are grid-reachable. Ties: lowest raster index.
    """

    cells: np.ndarray
    size: int
    centroid_xy_m: tuple[float, float]
    centroid_cell: tuple[int, int]
    centroid_cell_xy_m: tuple[float, float]
    nearest_cell: tuple[int, int]
    nearest_xy_m: tuple[float, float]
    resolution_m: float = 0.0  # the grid's cell size; 0 for a hand-made record without a grid

    def cells_xy_m(self) -> np.ndarray:
        """(K, 2) world x, y of the cell centres (needs ``resolution_m`` > 0)."""
        if not self.resolution_m > 0:
            raise InputError("this frontier has no resolution_m: its cells have no world position")
        offset = (self.cells[:, ::-1] - np.array(self.centroid_cell[::-1])) * self.resolution_m
        return np.asarray(self.centroid_cell_xy_m) + offset  # type: ignore[no-any-return]


@dataclass(frozen=True, eq=False)
class FrontierResult:
    """The output of one detection.

    ``robot_cell``: the cell holding the robot position; ``start_cell``: where the wavefront started
    (differs when the robot cell was not FREE and was snapped, ``start_snapped``). ``reachable_cells``:
    FREE cells connected to the start cell. ``dropped``: frontiers below ``min_frontier_size_m``.
    ``marks`` (H, W) uint8 bit field of ``MAP_OPEN | MAP_CLOSE | FRONTIER_OPEN | FRONTIER_CLOSE`` and the
    per-cell dequeue counters ``map_dequeues`` / ``frontier_dequeues`` (H, W) uint8 (saturating at
    255) are filled by
    ``method="wfd"`` only (None for "vectorised").
    """

    frontiers: tuple[Frontier, ...]
    robot_cell: tuple[int, int]
    start_cell: tuple[int, int]
    start_snapped: bool
    reachable_cells: int
    dropped: int
    method: str
    marks: np.ndarray | None = field(default=None, repr=False)
    map_dequeues: np.ndarray | None = field(default=None, repr=False)
    frontier_dequeues: np.ndarray | None = field(default=None, repr=False)


# ------------------------------------------------------------------------------------------- kernels


def _build_wfd(jit: Callable[[Any], Any]) -> Callable[..., Any]:
    """The WFD kernel, compiled with ``jit`` (numba.njit, or the identity for pure Python).

    It runs on the grid padded with a one-cell OCCUPIED border (``pad``: never free, never unknown, so
    the border changes no result and no neighbour needs a bounds check), on flat indices;
    ``offsets`` are the flat neighbour offsets of the connectivity, ``ring`` those of the 8 neighbours.
    Returns frontier cells (flat padded index, frontier after frontier, each in inner-BFS order), the
    frontier start offsets, the reachable-cell count, and the marks and dequeue counters (padded, flat).
    """

    @jit
    def wfd(padded, start, offsets, ring):  # type: ignore[no-untyped-def]
        n = padded.shape[0]
        nk = offsets.shape[0]
        # small zeroed arrays only (fresh large pages cost more than the search); np.empty pages that
        # are never written are never touched
        marks = np.zeros(n, np.uint8)
        map_deq = np.zeros(n, np.uint8)  # saturating at 255 (any value > 1 is already a bug)
        fr_deq = np.zeros(n, np.uint8)
        queue_m = np.empty(n, np.int32)
        queue_f = np.empty(n, np.int32)
        fcells = np.empty(n, np.int32)  # frontier cells, frontier after frontier
        fstarts = np.empty(n + 1, np.int32)  # frontier k = fcells[fstarts[k]:fstarts[k + 1]]
        n_cells = 0
        n_frontiers = 0
        reachable = 0
        head = 0
        tail = 0
        queue_m[tail] = start
        tail += 1
        marks[start] |= MAP_OPEN
        while head < tail:
            p = queue_m[head]
            head += 1
            if map_deq[p] < 255:
                map_deq[p] += 1
            if marks[p] & MAP_CLOSE:
                continue
            reachable += 1
            if not (marks[p] & FRONTIER_CLOSE):
                frontier = False  # p is FREE: a frontier cell if an 8-neighbour is UNKNOWN
                for j in range(8):
                    if padded[p + ring[j]] == _UNKNOWN:
                        frontier = True
                        break
                if frontier:
                    # inner BFS: the connected frontier of p
                    fstarts[n_frontiers] = n_cells
                    fhead = 0
                    ftail = 0
                    queue_f[ftail] = p
                    ftail += 1
                    marks[p] |= FRONTIER_OPEN
                    while fhead < ftail:
                        q = queue_f[fhead]
                        fhead += 1
                        if fr_deq[q] < 255:
                            fr_deq[q] += 1
                        if marks[q] & (MAP_CLOSE | FRONTIER_CLOSE):
                            continue
                        is_frontier = False
                        if padded[q] == _FREE:
                            for j in range(8):
                                if padded[q + ring[j]] == _UNKNOWN:
                                    is_frontier = True
                                    break
                        if is_frontier:
                            fcells[n_cells] = q
                            n_cells += 1
                            for k in range(nk):
                                v = q + offsets[k]
                                if not (marks[v] & (FRONTIER_OPEN | FRONTIER_CLOSE | MAP_CLOSE)):
                                    queue_f[ftail] = v
                                    ftail += 1
                                    marks[v] |= FRONTIER_OPEN
                        marks[q] |= FRONTIER_CLOSE
                    n_frontiers += 1
            for k in range(nk):
                v = p + offsets[k]
                if padded[v] == _FREE and not (marks[v] & (MAP_OPEN | MAP_CLOSE)):
                    queue_m[tail] = v
                    tail += 1
                    marks[v] |= MAP_OPEN
            marks[p] |= MAP_CLOSE
        fstarts[n_frontiers] = n_cells
        return fcells[:n_cells].copy(), fstarts[:n_frontiers + 1].copy(), reachable, marks, map_deq, fr_deq

    return wfd  # type: ignore[no-any-return]


def _offsets(width: int, connectivity: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat neighbour offsets in a row-major grid ``width`` wide: (connectivity,) and the 8-ring."""
    dr, dc = _OFFSETS[connectivity]
    ring_r, ring_c = _OFFSETS[8]
    return (dr * width + dc).astype(np.int64), (ring_r * width + ring_c).astype(np.int64)


def _run_wfd(kernel: Callable[..., Any], data: np.ndarray, r0: int, c0: int, connectivity: int
             ) -> tuple[np.ndarray, np.ndarray, int, np.ndarray, np.ndarray, np.ndarray]:
    """Pad, run ``kernel``, map back: cells (M,) flat index, (M,) group, reachable, marks and counters (H, W)."""
    h, w = data.shape
    padded = np.full((h + 2, w + 2), CellState.OCCUPIED, np.int8)
    padded[1:-1, 1:-1] = data
    offsets, ring = _offsets(w + 2, connectivity)
    fcells, fstarts, reachable, marks, map_deq, fr_deq = kernel(padded.ravel(), (r0 + 1) * (w + 2) + c0 + 1,
                                                                offsets, ring)
    rows, cols = np.divmod(fcells.astype(np.int64), w + 2)
    cells = (rows - 1) * w + (cols - 1)
    group = np.repeat(np.arange(len(fstarts) - 1, dtype=np.int64), np.diff(fstarts))

    def crop(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a.reshape(h + 2, w + 2)[1:-1, 1:-1])

    return cells, group, int(reachable), crop(marks), crop(map_deq), crop(fr_deq)


_wfd_python = _build_wfd(lambda f: f)
_wfd_compiled: Callable[..., Any] | None = None
_backend: str | None = None


def _wfd_kernel() -> Callable[..., Any]:
    """The Numba-compiled kernel (compiled lazily, once per process) or the pure-Python one."""
    global _wfd_compiled, _backend
    if _backend is None:
        try:
            import numba
        except ImportError:  # pragma: no cover - numba is a dependency; keep working without it
            log.warning("numba is not installed: WFD runs in pure Python (slow on large grids)")
            _wfd_compiled, _backend = _wfd_python, "python"
        else:
            _wfd_compiled, _backend = _build_wfd(numba.njit(nogil=True, cache=True)), "numba"
    assert _wfd_compiled is not None
    return _wfd_compiled


def wfd_backend() -> str:
    """"numba" or "python": what ``method="wfd"`` runs on."""
    _wfd_kernel()
    assert _backend is not None
    return _backend


def warmup() -> None:
    """Compile the WFD kernel now (the first call otherwise pays ~1-3 s of JIT compilation)."""
    data = np.full((3, 3), CellState.UNKNOWN, np.int8)
    data[1, 1] = CellState.FREE
    _run_wfd(_wfd_kernel(), data, 1, 1, 4)


def frontier_mask(data: np.ndarray) -> np.ndarray:
    """(H, W) bool: FREE cells with at least one UNKNOWN 8-neighbour (outside the grid is not unknown)."""
    unknown = np.pad(data == _UNKNOWN, 1)
    h, w = data.shape
    near = np.zeros((h, w), bool)
    for dr in range(3):
        for dc in range(3):
            near |= unknown[dr:dr + h, dc:dc + w]
    return near & (data == _FREE)


def _vectorised(data: np.ndarray, r0: int, c0: int, connectivity: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Frontier cells (M,) flat index and (M,) group label, and the reachable-cell count, by scipy.ndimage."""
    structure = ndimage.generate_binary_structure(2, 1 if connectivity == 4 else 2)
    free_labels, _ = ndimage.label(data == _FREE, structure=structure)
    reachable = free_labels == free_labels[r0, c0]
    labels, _ = ndimage.label(frontier_mask(data) & reachable, structure=structure)
    flat = labels.ravel()
    idx = np.flatnonzero(flat)
    return idx, flat[idx], int(np.count_nonzero(reachable))


# ----------------------------------------------------------------------------------------- detector


def _check_grid(grid: OccupancyGrid2D) -> np.ndarray:
    if not isinstance(grid, OccupancyGrid2D):
        raise InputError(f"grid must be an OccupancyGrid2D, got {type(grid).__name__}")
    data = grid.data
    if not isinstance(data, np.ndarray) or data.dtype != np.int8:
        raise InputError(f"grid data must be an int8 array, got {getattr(data, 'dtype', type(data))}")
    if data.ndim != 2 or data.size == 0:
        raise InputError(f"grid data must be a non-empty 2-D (H, W) array, got shape {data.shape}")
    if not ((data == _FREE) | (data == _UNKNOWN) | (data == CellState.OCCUPIED)).all():
        raise InputError("grid data must hold only -1 (unknown), 0 (free), 100 (occupied)")
    return np.ascontiguousarray(data)


def _check_position(position_xy_m: Any, name: str = "position_xy_m") -> np.ndarray:
    try:
        p = np.asarray(position_xy_m, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be 2 or 3 finite numbers, got {position_xy_m!r}") from exc
    if p.shape not in ((2,), (3,)) or not np.all(np.isfinite(p)):
        raise InputError(f"{name} must be 2 or 3 finite numbers (x, y[, z]), got {position_xy_m!r}")
    return p[:2].copy()


@dataclass(frozen=True)
class NoFreeCell:
    """No detection from here: the robot lies outside the grid, or on a cell that is not FREE with no FREE
    cell within ``start_search_radius_m`` (expected early in a flight, before the map has seen the floor
    around the vehicle). ``robot_cell`` (row, col) may lie outside the grid."""

    robot_cell: tuple[int, int]
    reason: str


def _start_cell(grid: OccupancyGrid2D, data: np.ndarray, xy: np.ndarray, radius_m: float
                ) -> tuple[int, int] | NoFreeCell:
    """The robot's cell if FREE, else the FREE cell nearest ``xy`` within ``radius_m``, else ``NoFreeCell``."""
    h, w = data.shape
    r, c = (int(v) for v in grid.index_of(xy)[0])
    if not (0 <= r < h and 0 <= c < w):
        return NoFreeCell((r, c), f"robot position ({xy[0]:.3f}, {xy[1]:.3f}) m lies outside the grid")
    if data[r, c] == _FREE:
        return r, c
    state = CellState(int(data[r, c])).name
    k = math.floor(radius_m / grid.resolution_m + 1e-9)
    if k > 0:
        r_lo, r_hi, c_lo, c_hi = max(r - k, 0), min(r + k + 1, h), max(c - k, 0), min(c + k + 1, w)
        rows, cols = np.nonzero(data[r_lo:r_hi, c_lo:c_hi] == _FREE)
        if len(rows):
            x_c, y_c = grid.cell_centres()
            rows, cols = rows + r_lo, cols + c_lo  # raster order: argmin keeps the lowest index on ties
            d2 = (x_c[cols] - xy[0]) ** 2 + (y_c[rows] - xy[1]) ** 2
            best = int(np.argmin(d2))
            if d2[best] <= radius_m * radius_m + 1e-12:
                log.debug("robot cell %s is %s: wavefront starts at the nearest free cell %s",
                          (r, c), state, (int(rows[best]), int(cols[best])))
                return int(rows[best]), int(cols[best])
    return NoFreeCell((r, c), f"robot position ({xy[0]:.3f}, {xy[1]:.3f}) m is on an {state} cell {(r, c)} and "
                              f"no FREE cell lies within start_search_radius_m = {radius_m} m")


def _records(idx: np.ndarray, group: np.ndarray, grid: OccupancyGrid2D, xy: np.ndarray,
             min_cells: int) -> tuple[list[Frontier], int]:
    """Frontier records from cells (M,) flat index with (M,) group ids, canonical order; and the dropped count."""
    if len(idx) == 0:
        return [], 0
    w = grid.shape[1]
    idx = idx.astype(np.int64)
    group = group.astype(np.int64)
    order = np.argsort(group * grid.data.size + idx)  # by group, each group in ascending raster order
    idx, group = idx[order], group[order]
    starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])
    sizes = np.diff(np.r_[starts, len(idx)])
    keep = sizes >= min_cells
    dropped = int(len(sizes) - np.count_nonzero(keep))
    if dropped:
        cell_keep = np.repeat(keep, sizes)
        idx, starts, sizes = idx[cell_keep], np.r_[0, np.cumsum(sizes[keep])[:-1]], sizes[keep]
        if len(idx) == 0:
            return [], dropped
    rows, cols = np.divmod(idx, w)
    res = grid.resolution_m
    cx = grid.origin_xy_m[0] + (cols + 0.5) * res
    cy = grid.origin_xy_m[1] + (rows + 0.5) * res
    gid = np.repeat(np.arange(len(sizes)), sizes)
    mean_x = np.add.reduceat(cx, starts) / sizes
    mean_y = np.add.reduceat(cy, starts) / sizes

    def first_argmin(d2: np.ndarray) -> np.ndarray:  # per group, lowest raster index on ties
        hits = np.flatnonzero(d2 == np.minimum.reduceat(d2, starts)[gid])
        return hits[np.searchsorted(hits, starts)]  # type: ignore[no-any-return]

    i_c = first_argmin((cx - mean_x[gid]) ** 2 + (cy - mean_y[gid]) ** 2)
    i_n = first_argmin((cx - xy[0]) ** 2 + (cy - xy[1]) ** 2)
    cells = np.stack([rows, cols], axis=1)
    cells.setflags(write=False)
    perm = np.argsort(idx[starts], kind="stable")  # canonical order: by each frontier's first cell
    i_c, i_n = i_c[perm], i_n[perm]
    out = [
        Frontier(cells=cells[s:e], size=k, centroid_xy_m=(x, y), centroid_cell=(rc, cc), centroid_cell_xy_m=(xc, yc),
                 nearest_cell=(rn, cn), nearest_xy_m=(xn, yn), resolution_m=res)
        for s, e, k, x, y, rc, cc, xc, yc, rn, cn, xn, yn in zip(
            starts[perm].tolist(), (starts + sizes)[perm].tolist(), sizes[perm].tolist(), mean_x[perm].tolist(),
            mean_y[perm].tolist(), rows[i_c].tolist(), cols[i_c].tolist(), cx[i_c].tolist(), cy[i_c].tolist(),
            rows[i_n].tolist(), cols[i_n].tolist(), cx[i_n].tolist(), cy[i_n].tolist(), strict=True)
    ]
    return out, dropped


def detect_frontiers(
    grid: OccupancyGrid2D,
    position_xy_m: Any,
    config: ExploreConfig | None = None,
    method: str | None = None,
) -> FrontierResult:
    """The frontiers of ``grid`` reachable from the robot at ``position_xy_m`` (world x, y[, z] metres).

    ``method`` overrides ``config.method`` ("wfd" or "vectorised"). Raises InputError for a malformed
    grid or position, a robot outside the grid, or a robot cell that is not FREE with no FREE cell
    within ``config.start_search_radius_m``.
    """
    out = _detect(grid, position_xy_m, config or ExploreConfig(), method)
    if isinstance(out, NoFreeCell):
        raise InputError(out.reason)
    return out


def _detect(grid: OccupancyGrid2D, position_xy_m: Any, cfg: ExploreConfig, method: str | None
            ) -> FrontierResult | NoFreeCell:
    """``detect_frontiers`` with its expected failure as a value; malformed input still raises."""
    method = method or cfg.method
    if method not in ("wfd", "vectorised"):
        raise InputError(f"method must be 'wfd' or 'vectorised', got {method!r}")
    data = _check_grid(grid)
    xy = _check_position(position_xy_m)
    robot_cell = tuple(int(v) for v in grid.index_of(xy)[0])
    start = _start_cell(grid, data, xy, cfg.start_search_radius_m)
    if isinstance(start, NoFreeCell):
        return start
    r0, c0 = start
    marks = map_deq = fr_deq = None
    if method == "wfd":
        cells, group, reachable, marks, map_deq, fr_deq = _run_wfd(_wfd_kernel(), data, r0, c0, cfg.connectivity)
    else:
        cells, group, reachable = _vectorised(data, r0, c0, cfg.connectivity)
    min_cells = max(1, math.ceil(cfg.min_frontier_size_m / grid.resolution_m - 1e-9))
    frontiers, dropped = _records(cells, group, grid, xy, min_cells)
    return FrontierResult(
        frontiers=tuple(frontiers),
        robot_cell=(robot_cell[0], robot_cell[1]),
        start_cell=(r0, c0),
        start_snapped=(r0, c0) != robot_cell,
        reachable_cells=int(reachable),
        dropped=dropped,
        method=method,
        marks=marks,
        map_dequeues=map_deq,
        frontier_dequeues=fr_deq,
    )


class FrontierDetector:
    """The §4.4 detection block: ``update(grid, position_xy_m)`` -> ``FrontierResult`` (also kept as ``last``),
    or ``NoFreeCell`` when there is no FREE cell to start from yet (``last`` is then kept)."""

    def __init__(self, config: ExploreConfig | None = None) -> None:
        self.config = config or ExploreConfig()
        self.last: FrontierResult | None = None

    def update(self, grid: OccupancyGrid2D, position_xy_m: Any) -> FrontierResult | NoFreeCell:
        out = _detect(grid, position_xy_m, self.config, None)
        if isinstance(out, FrontierResult):
            self.last = out
        return out
