"""The 2-D exploration grid built straight from node depth clouds (§4.1.5 / §4.4, the 2.5-D assumption).

Projecting the whole OctoMap costs a Python loop over its leaves (seconds on a room-sized map), too slow
to replan every second. This grid is updated per node instead, in the OctoMap's cell lattice: every point
of a node cloud casts a 2-D ray from the camera; the cells it crosses are observed free, and its end cell
is occupied when the point lies in the flight-height band (free when below it: the floor) unless, in the
same node, more rays cross the cell at the heights of its points (``MapConfig.grid_hit_fraction``). Log-odds with
the OctoMap's hit/miss probabilities and clamping. After a loop closure it is rebuilt from the corrected
node poses. The final map of a run is still projected from the OctoMap (``mapping.project_grid``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numba
import numpy as np

from skyscout.errors import InputError
from skyscout.slam.config import MapConfig
from skyscout.slam.mapping import CellState, OccupancyGrid2D, transform_points


def _logodds(p: float) -> float:
    return math.log(p / (1.0 - p))


@numba.njit(cache=True, nogil=True)
def _span_evidence(ox: float, oy: float, oz: float, px: np.ndarray, py: np.ndarray, pz: np.ndarray, res: float,
                   c0: int, r0: int, w: int, z_min: float, hits: np.ndarray, span_passes: np.ndarray,
                   passes: np.ndarray) -> None:
    """Per cell, one node's band end points (``hits``), the rays crossing it within the height span of
    those end points (``span_passes``) and all rays crossing it or ending there below the band (``passes``).

    Rays (ox, oy, oz) -> (px[i], py[i], pz[i]) are sampled every half cell in x, y; a crossed cell counts a
    ray once, at the height where it enters, its end cell excluded. The arrays are (cells,) int32 over the
    window of ``w`` columns from global cell (c0, r0), added to.
    """
    half = 0.5 * res
    n = hits.size
    z_lo = np.full(n, np.inf)
    z_hi = np.full(n, -np.inf)
    ends = np.empty(px.size, np.int64)
    for i in range(px.size):  # the end points first: each cell's height span of hits
        end = (int(math.floor(py[i] / res)) - r0) * w + (int(math.floor(px[i] / res)) - c0)
        ends[i] = end
        if pz[i] >= z_min:
            hits[end] += 1
            z_lo[end] = min(z_lo[end], pz[i])
            z_hi[end] = max(z_hi[end], pz[i])
        else:
            passes[end] += 1  # the floor: free evidence
    for i in range(px.size):
        dx, dy, dz = px[i] - ox, py[i] - oy, pz[i] - oz
        inv = 1.0 / max(math.sqrt(dx * dx + dy * dy), 1e-9)
        end = ends[i]
        last = -1
        k = 0
        while True:
            frac = k * half * inv
            k += 1
            if frac >= 1.0:
                break
            f = (int(math.floor((oy + frac * dy) / res)) - r0) * w + (int(math.floor((ox + frac * dx) / res)) - c0)
            if f == last or f == end:
                continue
            last = f
            passes[f] += 1
            z = oz + frac * dz
            if z_lo[f] <= z <= z_hi[f]:
                span_passes[f] += 1


class ProjectedGrid:
    """A growing 2-D log-odds grid over the band ``z_min_m..z_max_m``; ``grid()`` -> ``OccupancyGrid2D``."""

    def __init__(self, config: MapConfig | None = None, chunk_m: float = 8.0) -> None:
        self.config = c = config or MapConfig()
        self.res = c.resolution_m
        self._chunk = max(1, int(round(chunk_m / self.res)))
        self._hit, self._miss = _logodds(c.prob_hit), _logodds(c.prob_miss)
        self._lo, self._hi = _logodds(c.clamping_min), _logodds(c.clamping_max)
        self._thr = _logodds(c.occupancy_threshold)
        self._L = np.zeros((0, 0), np.float32)
        self._origin = np.zeros(2, np.int64)  # cell index (col, row) of L[0, 0] on the global lattice
        self._known = np.zeros((0, 0), bool)
        self.nodes = 0

    def clear(self) -> None:
        self._L = np.zeros((0, 0), np.float32)
        self._known = np.zeros((0, 0), bool)
        self.nodes = 0

    def _ensure(self, cmin: np.ndarray, cmax: np.ndarray) -> None:
        """Grow the arrays (in chunks) to hold global cells cmin..cmax (col, row) inclusive."""
        if self._L.size == 0:
            lo = cmin - self._chunk
            shape = (int(cmax[1] - cmin[1]) + 2 * self._chunk + 1, int(cmax[0] - cmin[0]) + 2 * self._chunk + 1)
            self._origin = lo
            self._L = np.zeros(shape, np.float32)
            self._known = np.zeros(shape, bool)
            return
        h, w = self._L.shape
        lo = np.minimum(self._origin, cmin - self._chunk * (cmin < self._origin))
        hi_now = self._origin + np.array([w - 1, h - 1])
        hi = np.maximum(hi_now, cmax + self._chunk * (cmax > hi_now))
        if np.array_equal(lo, self._origin) and np.array_equal(hi, hi_now):
            return
        shape = (int(hi[1] - lo[1]) + 1, int(hi[0] - lo[0]) + 1)
        L = np.zeros(shape, np.float32)
        K = np.zeros(shape, bool)
        dc, dr = self._origin - lo
        L[dr:dr + h, dc:dc + w] = self._L
        K[dr:dr + h, dc:dc + w] = self._known
        self._L, self._known, self._origin = L, K, lo

    def insert_node(self, T_world_camera: np.ndarray, cloud_camera: np.ndarray) -> int:
        """Integrate one node cloud ((N, 3) camera frame) at ``T_world_camera``; returns the points used."""
        c = self.config
        T = np.asarray(T_world_camera, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError("T_world_camera must be a finite (4, 4) matrix")
        cloud = np.asarray(cloud_camera, dtype=np.float64)
        if cloud.ndim != 2 or cloud.shape[1] != 3:
            raise InputError(f"cloud_camera must have shape (N, 3), got {cloud.shape}")
        cloud = cloud[np.einsum("ij,ij->i", cloud, cloud) <= c.grid_range_m**2]  # NaN rows fail this too
        pts = transform_points(T, cloud)
        pts = pts[np.all(np.isfinite(pts), axis=1) & (pts[:, 2] <= c.z_max_m)]  # above the band: not seen here
        if len(pts) == 0:
            return 0
        o = T[:2, 3]
        res = self.res
        end = np.floor(pts[:, :2] / res).astype(np.int64)  # global (col, row) of each end point
        start = np.floor(o / res).astype(np.int64)
        lo, hi = np.minimum(end.min(axis=0), start), np.maximum(end.max(axis=0), start)  # the node's cells
        self._ensure(lo, hi)
        # per cell: the node's end points in the band, the rays crossing it at those points' heights, and
        # all rays crossing it (a compiled loop), over the window of cells the node touches
        bw = int(hi[0] - lo[0]) + 1
        hits = np.zeros((int(hi[1] - lo[1]) + 1) * bw, np.int32)
        span_passes, passes = np.zeros_like(hits), np.zeros_like(hits)
        _span_evidence(float(o[0]), float(o[1]), float(T[2, 3]), np.ascontiguousarray(pts[:, 0]),
                       np.ascontiguousarray(pts[:, 1]), np.ascontiguousarray(pts[:, 2]), res, int(lo[0]), int(lo[1]),
                       bw, c.z_min_m, hits, span_passes, passes)
        seen = np.flatnonzero((hits > 0) | (passes > 0))
        # an obstacle where the end points are at least grid_hit_fraction of the rays crossing the cell at
        # their own heights: jamb points that noise spills into a doorway's edge cell are outvoted by the rays
        # through the doorway at those heights; a surface stops the rays behind it, and rays grazing over a
        # table top cross its cells above its points
        hit = (hits[seen] > 0) & (hits[seen] >= c.grid_hit_fraction * span_passes[seen])
        h, w = self._L.shape
        flat = (seen // bw + lo[1] - self._origin[1]) * w + (seen % bw + lo[0] - self._origin[0])
        flat_hit, flat_free = flat[hit], flat[~hit]
        # a free cell counts one miss per ray through it, up to grid_misses_per_node: one clear look
        # through a doorway undoes what noisy far views put into its edge cells
        misses = np.clip(passes[seen[~hit]], 1, c.grid_misses_per_node)
        L, K = self._L.reshape(-1), self._known.reshape(-1)
        L[flat_free] = np.maximum(L[flat_free] + self._miss * misses, self._lo)
        L[flat_hit] = np.minimum(L[flat_hit] + self._hit, self._hi)
        K[flat] = True
        self.nodes += 1
        return len(pts)

    def rebuild(self, nodes: Iterable[tuple[np.ndarray, np.ndarray]]) -> None:
        """Start again from (T_world_camera, cloud) pairs, e.g. the corrected poses after a loop closure."""
        self.clear()
        for T, cloud in nodes:
            self.insert_node(T, cloud)

    def grid(self, margin_cells: int = 2) -> OccupancyGrid2D | None:
        """The three-valued grid cropped to the observed cells (+ margin); None before any node."""
        if not self._known.any():
            return None
        rows = np.flatnonzero(self._known.any(axis=1))
        cols = np.flatnonzero(self._known.any(axis=0))
        r0, r1 = max(rows[0] - margin_cells, 0), min(rows[-1] + margin_cells + 1, self._L.shape[0])
        c0, c1 = max(cols[0] - margin_cells, 0), min(cols[-1] + margin_cells + 1, self._L.shape[1])
        L, K = self._L[r0:r1, c0:c1], self._known[r0:r1, c0:c1]
        data = np.full(L.shape, CellState.UNKNOWN, np.int8)
        data[K & (L < self._thr)] = CellState.FREE
        data[K & (L >= self._thr)] = CellState.OCCUPIED
        origin = ((self._origin[0] + c0) * self.res, (self._origin[1] + r0) * self.res)
        return OccupancyGrid2D(data, origin, self.res)

    def occupied_xy(self) -> np.ndarray:
        """(M, 2) world x, y of the occupied cell centres (obstacles for the planner)."""
        r, c = np.nonzero(self._known & (self._L >= self._thr))
        return np.column_stack([(self._origin[0] + c + 0.5) * self.res, (self._origin[1] + r + 0.5) * self.res])
