"""The 2-D exploration grid built straight from node depth clouds (§4.1.5 / §4.4, the 2.5-D assumption).

Projecting the whole OctoMap costs a Python loop over its leaves (seconds on a room-sized map), too slow
to replan every second. This grid is updated per node instead, in the OctoMap's cell lattice: every point
of a node cloud casts a 2-D ray from the camera; the cells it crosses are observed free, and its end cell
is occupied when the point lies in the flight-height band (free when below it: the floor). Log-odds with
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
def _trace_free(ox: float, oy: float, px: np.ndarray, py: np.ndarray, res: float, c0: int, r0: int, w: int,
                mark: np.ndarray, stamp: int, out: np.ndarray) -> int:
    """Cells crossed by the 2-D rays (ox, oy) -> (px[i], py[i]), sampled every half cell, the end excluded.

    Writes the distinct flat indices (row * w + col, local) into ``out`` and returns their count; ``mark``
    (flat int32) holds ``stamp`` for cells already written this call, so no cell is listed twice.
    """
    half = 0.5 * res
    n = 0
    for i in range(px.size):
        dx, dy = px[i] - ox, py[i] - oy
        length = math.sqrt(dx * dx + dy * dy)
        inv = 1.0 / max(length, 1e-9)
        k = 0
        while True:
            frac = k * half * inv
            if frac >= 1.0:
                break
            col = int(math.floor((ox + frac * dx) / res)) - c0
            row = int(math.floor((oy + frac * dy) / res)) - r0
            f = row * w + col
            if mark[f] != stamp:
                mark[f] = stamp
                out[n] = f
                n += 1
            k += 1
    return n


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
        self._mark = np.zeros(0, np.int32)  # _trace_free's per-call stamps, one per cell
        self._stamp = 0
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
        self._ensure(np.minimum(end.min(axis=0), start), np.maximum(end.max(axis=0), start))
        # free: samples every half cell along each 2-D ray, the end cell excluded (a compiled loop: the
        # vectorised form allocates N x (longest ray / half a cell) samples, ~100 ms per node)
        h, w = self._L.shape
        if self._mark.size != h * w:
            self._mark = np.zeros(h * w, np.int32)
            self._stamp = 0
        self._stamp += 1
        out = np.empty(h * w, np.int64)
        n = _trace_free(float(o[0]), float(o[1]), np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]),
                        res, int(self._origin[0]), int(self._origin[1]), w, self._mark, self._stamp, out)
        flat_free = np.sort(out[:n])
        in_band = pts[:, 2] >= c.z_min_m
        flat_end = (end[:, 1] - self._origin[1]) * w + (end[:, 0] - self._origin[0])
        flat_hit = np.unique(flat_end[in_band])
        flat_floor = np.unique(flat_end[~in_band])
        flat_free = np.setdiff1d(np.union1d(flat_free, flat_floor), flat_hit, assume_unique=True)
        L, K = self._L.reshape(-1), self._known.reshape(-1)
        L[flat_free] = np.maximum(L[flat_free] + self._miss, self._lo)
        L[flat_hit] = np.minimum(L[flat_hit] + self._hit, self._hi)
        K[flat_free] = True
        K[flat_hit] = True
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
