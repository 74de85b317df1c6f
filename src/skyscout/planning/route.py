"""A route over the known free cells of the 2-D grid, as sub-goals for the virtual force field.

The dissertation's planner is the VFF alone (§4.5), whose known weakness is local minima. Here the VFF
stays the local planner (it keeps the vehicle off obstacles and reacts to the newest map), but it is led
along a least-cost route through known free space with the vehicle's clearance, so it never has to escape
a dead end on its own. The search is Dijkstra's compiled with numba (a breadth-first wavefront when every
cell costs one step; cells with less than the preferred clearance cost more), then a descent of the cost
field from the start.
"""

from __future__ import annotations

import heapq

import numba
import numpy as np
from scipy.ndimage import distance_transform_edt, label

from skyscout.slam.mapping import CellState, OccupancyGrid2D

_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], bool)


def _nearest_open(open_: np.ndarray, rc: tuple[int, int], radius: int) -> tuple[int, int] | None:
    r, c = rc
    h, w = open_.shape
    r0, r1, c0, c1 = max(r - radius, 0), min(r + radius + 1, h), max(c - radius, 0), min(c + radius + 1, w)
    rr, cc = np.nonzero(open_[r0:r1, c0:c1])
    if rr.size == 0:
        return None
    k = int(np.argmin((rr + r0 - r) ** 2 + (cc + c0 - c) ** 2))
    return int(rr[k] + r0), int(cc[k] + c0)


def cell_clearance(grid: OccupancyGrid2D) -> np.ndarray:
    """(H, W) metres from each cell to the nearest OCCUPIED cell centre: from its centre, or from the middle of
    an edge it shares with a neighbour across a gap (the two cells' nearest occupied cells on either side of
    that edge); inf on a grid without an occupied cell.

    A straight gap of n free cells then has (n + 1) / 2 cells of clearance on its middle line for odd and even
    n alike: at cell centres alone an even gap loses half a cell, though the virtual force field centres the
    vehicle between the jambs. The edge rule does not apply along a gap (through a wall's thickness).
    """
    free = grid.data != CellState.OCCUPIED
    if free.all():
        return np.full(free.shape, np.inf)
    d, nearest = distance_transform_edt(free, return_indices=True)
    best = d.copy()
    index = np.indices(free.shape, dtype=np.float64)
    for axis in (0, 1):
        a = tuple(slice(None, -1) if k == axis else slice(None) for k in (0, 1))
        b = tuple(slice(1, None) if k == axis else slice(None) for k in (0, 1))
        # free neighbours whose nearest obstacles lie strictly on either side of their shared edge
        across = free[a] & free[b] & (nearest[axis][a] < index[axis][a]) & (nearest[axis][b] > index[axis][b])
        mid = [index[0][a], index[1][a]]
        mid[axis] = mid[axis] + 0.5
        dm = np.minimum(np.hypot(mid[0] - nearest[0][a], mid[1] - nearest[1][a]),
                        np.hypot(mid[0] - nearest[0][b], mid[1] - nearest[1][b]))
        dm = np.where(across, dm, 0.0)
        best[a] = np.maximum(best[a], dm)
        best[b] = np.maximum(best[b], dm)
    return best * grid.resolution_m


def _open_cells(grid: OccupancyGrid2D, clearance_m: float, erosion_m: float = 0.0,
                clearance: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: FREE cells with a point farther than ``clearance_m`` from every obstacle.

    An OCCUPIED cell is taken to reach to its edge: a cell is open when ``cell_clearance`` exceeds
    ``clearance_m`` + half a cell. On a map whose obstacles spread ``erosion_m`` into free space across a
    gap (noise at the jambs), ``erosion_m / 2`` of that half cell is given back. On a wall, erosion 0 opens
    the cells whose centres are farther than ``clearance_m`` from the wall's cell centres; across a gap of
    n free cells, erosion 0 opens it when n x cell > 2 x clearance_m.
    """
    res = grid.resolution_m
    if clearance is None:  # ``cell_clearance(grid)``, given when the caller asks for two clearances
        clearance = cell_clearance(grid)
    return (grid.data == CellState.FREE) & (clearance > clearance_m + (res - erosion_m) / 2)


def _snap_radius(clearance_m: float, resolution_m: float) -> int:
    return max(1, int(np.ceil(2 * clearance_m / resolution_m)))


def _open_cell_of(grid: OccupancyGrid2D, open_: np.ndarray, xy_m: np.ndarray, radius: int) -> tuple[int, int] | None:
    """(row, col) of ``xy_m``'s cell, or of the nearest open cell within ``radius`` cells when it is not open;
    None off the grid or with no open cell near."""
    h, w = open_.shape
    r, c = (int(v) for v in grid.index_of(np.asarray(xy_m, float)[:2])[0])
    rc = (r, c)
    if not (0 <= r < h and 0 <= c < w):
        return None
    return rc if open_[rc] else _nearest_open(open_, rc, radius)


class RouteCheck:
    """Which goals ``grid_route`` can reach from a start, without planning each route: the open cells
    (as ``grid_route`` sees them) 4-connected to the start's. ``check(goal_xy_m)`` moves the goal to the
    nearest open cell within twice the clearance, as ``grid_route`` does. One labelling per instance."""

    def __init__(self, grid: OccupancyGrid2D, start_xy_m: np.ndarray, clearance_m: float = 0.35,
                 erosion_m: float = 0.0) -> None:
        self.grid = grid
        self._open = _open_cells(grid, clearance_m, erosion_m)
        self._radius = _snap_radius(clearance_m, grid.resolution_m)
        start = _open_cell_of(grid, self._open, start_xy_m, self._radius)
        labels, _ = label(self._open, structure=_CROSS)
        self._reached = labels == labels[start] if start is not None else np.zeros(self._open.shape, bool)

    def check(self, goal_xy_m: np.ndarray) -> bool:
        g = _open_cell_of(self.grid, self._open, goal_xy_m, self._radius)
        return g is not None and bool(self._reached[g])

    def nearest_reached(self, xy_m: np.ndarray, max_distance_m: float) -> np.ndarray | None:
        """(2,) world x, y of the cell with a route nearest ``xy_m``, within ``max_distance_m``; None if none."""
        g = self.grid
        rc = g.index_of(np.asarray(xy_m, float)[:2])[0]
        near = _nearest_open(self._reached, (int(rc[0]), int(rc[1])), int(np.ceil(max_distance_m / g.resolution_m)))
        if near is None or np.hypot(near[0] - rc[0], near[1] - rc[1]) * g.resolution_m > max_distance_m:
            return None
        return np.array([g.origin_xy_m[0] + (near[1] + 0.5) * g.resolution_m,
                         g.origin_xy_m[1] + (near[0] + 0.5) * g.resolution_m])


@numba.njit(cache=True, nogil=True)
def _least_cost(cost: np.ndarray, goal: tuple[int, int], start: tuple[int, int], max_cost: int) -> np.ndarray:
    """(H, W) int64 least cost from ``goal`` through 4-connected cells, entering a cell costing ``cost[r, c]``
    (int32, 0: closed); -1 where not reached. Dijkstra, final up to the start's cost (then it stops); costs of
    ``max_cost`` or more are not reached. With every cost 1 it is the breadth-first wavefront."""
    h, w = cost.shape
    dist = np.full((h, w), -1, np.int64)
    dist[goal[0], goal[1]] = 0
    heap = [(np.int64(0), np.int64(goal[0] * w + goal[1]))]
    while heap:
        d, k = heapq.heappop(heap)
        r, c = k // w, k % w
        if d > dist[r, c]:
            continue  # a stale entry
        if r == start[0] and c == start[1]:
            break
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < h and 0 <= cc < w and cost[rr, cc] > 0:
                nd = d + cost[rr, cc]
                if nd < max_cost and (dist[rr, cc] < 0 or nd < dist[rr, cc]):
                    dist[rr, cc] = nd
                    heapq.heappush(heap, (nd, np.int64(rr * w + cc)))
    return dist


def warmup() -> None:
    """Compile (or load from numba's cache) the route search before the mission's clock matters."""
    _least_cost(np.ones((2, 2), np.int32), (0, 0), (1, 1), 10)


def grid_route(grid: OccupancyGrid2D, start_xy_m: np.ndarray, goal_xy_m: np.ndarray, clearance_m: float = 0.35,
               spacing_m: float = 0.5, max_steps: int = 4000, erosion_m: float = 0.0,
               preferred_clearance_m: float | None = None, narrow_cost: int = 4) -> np.ndarray | None:
    """(K, 2) world x, y sub-goals from start to goal through FREE cells with more than ``clearance_m`` to
    every obstacle (``_open_cells``; unknown cells are not entered); None when the goal cannot be reached that way.

    With ``preferred_clearance_m``, a cell without that clearance costs ``narrow_cost`` steps: the route keeps
    the preferred clearance wherever the map has room and the least one only where it must (a door), rather
    than hugging every corner on the way because of one narrow place. Start and goal are moved to the nearest
    open cell within twice the (least) clearance (a vehicle hugging a wall, a frontier cell next to unknown
    space). Points are at most ``spacing_m`` apart along the route, each in sight
    of the one before through cells of the clearance the route keeps there (``_in_sight``).
    """
    res = grid.resolution_m
    clearance = cell_clearance(grid)  # one distance transform for both clearances
    open_ = _open_cells(grid, clearance_m, erosion_m, clearance)
    level = open_.astype(np.int8)  # 1: the least clearance, 2: the preferred one
    cost = open_.astype(np.int32)
    if preferred_clearance_m is not None and preferred_clearance_m > clearance_m:
        wide = _open_cells(grid, preferred_clearance_m, erosion_m, clearance)
        level[wide] = 2
        cost[open_ & ~wide] = max(1, int(narrow_cost))
    radius = _snap_radius(clearance_m, res)
    s = _open_cell_of(grid, open_, start_xy_m, radius)
    g = _open_cell_of(grid, open_, goal_xy_m, radius)
    if s is None or g is None:
        return None
    path = _descend(_least_cost(cost, g, s, max_steps * max(1, int(narrow_cost))), cost, s)
    if path is None:
        return None
    cells = np.array(path, dtype=np.float64)
    xy = np.column_stack([grid.origin_xy_m[0] + (cells[:, 1] + 0.5) * res,
                          grid.origin_xy_m[1] + (cells[:, 0] + 0.5) * res])
    return xy[_in_sight(level, cells, max(1, int(round(spacing_m / res))))]


def _descend(dist: np.ndarray, cost: np.ndarray, s: tuple[int, int]) -> list[tuple[int, int]] | None:
    """The cells from ``s`` to the goal (cost 0) down the least-cost field ``dist``; None when ``s`` was not
    reached."""
    if dist[s] < 0:
        return None
    h, w = dist.shape
    path = [s]
    r, c = s
    while dist[r, c] > 0:
        best = None
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < h and 0 <= cc < w and dist[rr, cc] >= 0 and dist[rr, cc] == dist[r, c] - cost[r, c]:
                best = (rr, cc)
                break
        if best is None:  # cannot happen on a consistent field
            return None
        r, c = best
        path.append(best)
    return path


def _in_sight(level: np.ndarray, cells: np.ndarray, step: int) -> list[int]:
    """Indices of sub-goals along the (K, 2) (row, col) path ``cells``: from each, the farthest path cell
    at most ``step`` cells on whose straight segment (sampled every half cell) every cell has at least the
    clearance ``level`` (0 closed, 1 the least, 2 the preferred) of the path cells it replaces. The
    wavefront's path is a staircase; straight lines between every ``step``-th cell of it cut corners (into a
    door's jamb), lines of sight keep the route's clearance all along."""
    path_level = level[cells[:, 0].astype(np.int64), cells[:, 1].astype(np.int64)]
    keep, i, last = [], 0, len(cells) - 1
    while i < last:
        j = np.arange(i + 1, min(i + step, last) + 1)
        d = cells[j] - cells[i]
        n = int(np.ceil(2 * np.abs(d).max())) + 1
        f = np.linspace(0.0, 1.0, n)
        rc = np.rint(cells[i] + f[None, :, None] * d[:, None, :]).astype(np.int64)  # (J, n, 2)
        need = np.minimum.accumulate(path_level[i + 1:j[-1] + 1])  # the least level of the cells i+1 .. j
        need = np.minimum(need, path_level[i])
        ok = (level[rc[..., 0], rc[..., 1]] >= need[:, None]).all(axis=1)
        i = int(j[np.flatnonzero(ok)[-1]]) if ok.any() else i + 1
        keep.append(i)
    return keep or [last]
