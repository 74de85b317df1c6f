"""The 3-D Hough transform for the ground plane (§4.2.2), vectorised with numpy.

Every point votes, for every normal direction of the accumulator, for the rho of eq. 3
(rho = x cos(theta) sin(phi) + y sin(theta) sin(phi) + z cos(phi) = n . p). The peak search slides a
window of ``window_cells`` consecutive cells along every axis (a 4 x 4 x 4 box for the paper's 4 cells),
takes the box with the largest vote sum, and returns the highest single cell inside that box: §4.2.2's
variant of Borrmann et al. (2011), who take the window's centre instead.

Normal grids:

* ``sphere`` (paper): theta 0-360 deg x phi 0-180 deg at 1 deg, theta periodic. 360 x 180 x 40 =
  2,592,000 cells for rho -1..3 m at 0.1 m. Each plane appears twice (n and -n; rho changes sign), and
  near phi = 0 the 360 theta cells are one and the same direction.
* ``cone`` (default): unit normals n = (u, v, sqrt(1 - u^2 - v^2)) on a regular (u, v) grid of
  ``angle_step_deg`` spacing inside ``cone_deg`` of vertical: uniform angular resolution, no pole, each
  plane once. 29 x 29 normals (681 inside 15 deg) x 80 rho cells = 67k cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from skyscout.height.config import HoughConfig
from skyscout.height.plane import Plane


@dataclass(frozen=True, slots=True)
class HoughPeak:
    """The ground plane found by the peak search, with its evidence."""

    plane: Plane
    votes: int  # in the highest cell
    window_votes: int  # in the best window
    cell: tuple[int, int, int]  # (normal axis 0, normal axis 1, rho) index


def _box_reduce(counts: np.ndarray, window: tuple[int, int, int], periodic0: bool, op: str) -> np.ndarray:
    """Sum (or max) over ``window`` consecutive cells along each axis; out[i, j, k] is the box starting there.

    Adding shifted slices beats cumsum here (13.7 vs 36.8 ms for the sum over the paper's 2.6 M cells).
    """
    S = counts
    if periodic0 and window[0] > 1:
        S = np.concatenate([S, S[: window[0] - 1]], axis=0)  # theta wraps at 360 deg
    combine = np.add if op == "sum" else np.maximum
    for ax, w in enumerate(window):
        if w == 1:
            continue
        n = S.shape[ax] - w + 1
        idx = [slice(None)] * 3
        idx[ax] = slice(0, n)
        out = S[tuple(idx)].copy()
        for i in range(1, w):
            idx[ax] = slice(i, i + n)
            combine(out, S[tuple(idx)], out=out)
        S = out
    return S


class HoughAccumulator:
    """Votes of 3-D points for planes n . p = rho; ``add_point`` / ``remove_point`` / ``peak``."""

    def __init__(self, config: HoughConfig) -> None:
        self.config = c = config
        step = math.radians(c.angle_step_deg)
        if c.normals == "sphere":
            theta = np.arange(0.0, 360.0, c.angle_step_deg)
            phi = np.arange(0.0, 180.0, c.angle_step_deg)
            T, P = np.meshgrid(np.radians(theta), np.radians(phi), indexing="ij")
            grid = np.stack([np.cos(T) * np.sin(P), np.sin(T) * np.sin(P), np.cos(P)], axis=-1)  # eq. 3
            valid = np.ones(T.shape, dtype=bool)
            self._periodic0 = True
        else:
            s = math.sin(math.radians(c.cone_deg))
            m = int(math.floor(s / step + 1e-9))
            u = np.arange(-m, m + 1) * step
            U, V = np.meshgrid(u, u, indexing="ij")
            valid = U * U + V * V <= s * s + 1e-12
            W = np.sqrt(np.clip(1.0 - U * U - V * V, 0.0, None))
            grid = np.stack([U, V, W], axis=-1)
            self._periodic0 = False
        self.grid = grid  # (A, B, 3) unit normals
        self.n_rho = int(round((c.rho_max_m - c.rho_min_m) / c.rho_step_m))
        if self.n_rho < 1:
            raise ValueError("rho range must hold at least one cell")
        self.counts: np.ndarray = np.zeros(grid.shape[:2] + (self.n_rho,), dtype=np.int32)
        self._flat = self.counts.reshape(-1)
        cells = np.flatnonzero(valid.reshape(-1))
        self._normals = grid.reshape(-1, 3)[cells]  # (G, 3) normals that vote
        self._base = cells * self.n_rho  # flat index of (normal, rho cell 0)
        self._inv_step = 1.0 / c.rho_step_m
        self.n_points = 0
        na, nb, nk = map(int, self.counts.shape)  # (A, B, rho)
        self.window = (min(c.window_cells, na), min(c.window_cells, nb), min(c.window_cells, nk))

    @property
    def n_cells(self) -> int:
        return int(self.counts.size)

    @property
    def n_normals(self) -> int:
        return int(self._normals.shape[0])

    def _cells(self, p_world: np.ndarray) -> np.ndarray:
        u = self._normals @ np.asarray(p_world, dtype=np.float64)  # eq. 3 for every normal at once
        u -= self.config.rho_min_m
        u *= self._inv_step  # rho in cells
        ok = (u >= 0.0) & (u < self.n_rho)
        return self._base[ok] + u[ok].astype(np.intp)  # one cell per normal: unique, so += is safe

    def add_point(self, p_world: np.ndarray) -> None:
        """One point votes for every normal's rho cell."""
        self._flat[self._cells(p_world)] += 1
        self.n_points += 1

    def remove_point(self, p_world: np.ndarray) -> None:
        """Withdraw an earlier vote (sliding window of points)."""
        self._flat[self._cells(p_world)] -= 1
        self.n_points -= 1

    def add_points(self, points_world: np.ndarray) -> None:
        """(N, 3) points at once: one matrix product and a bincount per chunk of points."""
        P = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        for i in range(0, P.shape[0], 64):
            rho = P[i : i + 64] @ self._normals.T  # eq. 3, (chunk, G)
            k = np.floor((rho - self.config.rho_min_m) * self._inv_step).astype(np.intp)
            ok = (k >= 0) & (k < self.n_rho)
            idx = (self._base[None, :] + k)[ok]
            self._flat += np.bincount(idx, minlength=self._flat.size).astype(np.int32)
        self.n_points += P.shape[0]

    def _plane_of(self, a: int, b: int, k: int) -> Plane:
        rho = self.config.rho_min_m + (k + 0.5) * self.config.rho_step_m  # the cell's centre
        return Plane(self.grid[a, b], rho)

    def peak(self) -> HoughPeak | None:
        """§4.2.2: the window of the largest vote sum, then the highest cell inside it."""
        if self.n_points <= 0:
            return None
        S = _box_reduce(self.counts, self.window, self._periodic0, "sum")
        best = S == S.max()
        if np.count_nonzero(best) > 1:
            # several windows share the largest sum (a window holds at most one vote per normal, so a
            # sharp peak fills many windows equally): take the one holding the highest cell
            M = _box_reduce(self.counts, self.window, self._periodic0, "max")
            flat = int(np.argmax(np.where(best, M, -1)))
        else:
            flat = int(np.argmax(best))
        i, j, k = np.unravel_index(flat, S.shape)
        wa, wb, wk = self.window
        rows = np.arange(i, i + wa) % self.counts.shape[0]
        block = self.counts[rows, j : j + wb, k : k + wk]
        a, b, c = np.unravel_index(int(np.argmax(block)), block.shape)
        cell = (int(rows[a]), int(j + b), int(k + c))
        return HoughPeak(self._plane_of(*cell), int(block[a, b, c]), int(S[i, j, k]), cell)

    def plane(self) -> Plane | None:
        """The peak's plane (None before any vote landed in the accumulator)."""
        peak = self.peak()
        return None if peak is None or peak.votes == 0 else peak.plane
