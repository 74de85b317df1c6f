"""Map metrics (dissertation §5, eqs. 17-18): image similarity of 2-D grids and 3-D map completeness.

Eq. 17-18 is the picture-distance similarity of Birk and Carpin (2006) used to compare occupancy grids:

    psi(A, B) = sum over values v of  d(A, B, v) + d(B, A, v)                                   (17)
    d(A, B, v) = (1 / #v(A)) * sum over cells p with A[p] = v of  min { md(p, q) : B[q] = v }   (18)

with md the Manhattan (L1) distance between cell indices, v in {unknown, free, occupied}. Identical maps
give 0; the value grows with how far the cells of each kind have moved. It is computed with one taxicab
distance transform per value (``scipy.ndimage.distance_transform_cdt``), O(H W), no pairwise loop.

Empty classes (our convention, the dissertation does not say): if A has no cell of value v, d(A, B, v) = 0
(an average over nothing); if A has some but B has none, d(A, B, v) = H + W, one more than the largest
Manhattan distance inside an H x W grid (so a missing class always costs more than a displaced one).

Completeness (§5.1, a map is counted complete at >= 95 %): the share of ground-truth surface voxels
(``skyscout.sim.groundtruth.surface_voxels``) that have an occupied map voxel within a Chebyshev
tolerance (default: one voxel). The tolerance is needed because the ground-truth voxel centres lie on
``resolution * Z^3`` while OctoMap's lie on ``resolution * (Z + 1/2)^3``: a perfect map is half a voxel
off on every axis.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_cdt
from scipy.spatial import cKDTree

from skyscout.errors import InputError
from skyscout.sim.groundtruth import GroundTruthGrid
from skyscout.slam.mapping import CellState, OccupancyGrid2D, OccupancyMap3D

__all__ = [
    "Completeness",
    "GridComparison",
    "MapSimilarity",
    "align_grid",
    "compare_with_ground_truth",
    "completeness",
    "ground_truth_grid",
    "map_similarity",
]

log = logging.getLogger(__name__)

_VALUES = (CellState.UNKNOWN, CellState.FREE, CellState.OCCUPIED)


@dataclass(frozen=True)
class MapSimilarity:
    """psi(A, B) of eq. 17, in cells and metres, with its six eq.-18 terms (cells)."""

    cells: float  # psi in cell units (Manhattan distance between cell indices)
    metres: float  # cells * resolution_m (NaN when no resolution is known)
    terms: dict[str, tuple[float, float]]  # value name -> (d(A, B, v), d(B, A, v)), cells
    absent: tuple[str, ...]  # "unknown:B" etc.: value present in one map and absent in the other


def _grid_array(g: OccupancyGrid2D | np.ndarray) -> tuple[np.ndarray, float | None, tuple[float, float] | None]:
    if isinstance(g, OccupancyGrid2D):
        return g.data, g.resolution_m, g.origin_xy_m
    data = np.asarray(g)
    if data.ndim != 2:
        raise InputError(f"a grid must be 2-D, got shape {data.shape}")
    if not np.isin(data, _VALUES).all():
        raise InputError("grid values must be -1 (unknown), 0 (free) or 100 (occupied)")
    return data, None, None


def _mean_min_distance(a_mask: np.ndarray, b_mask: np.ndarray) -> float | None:
    """Eq. 18 for one value: mean over A's cells of the L1 distance to B's nearest cell (None if B empty)."""
    n_a = int(a_mask.sum())
    if n_a == 0:
        return 0.0
    if not b_mask.any():
        return None
    # distance_transform_cdt gives, for every non-zero element, the distance to the nearest zero element
    dist = distance_transform_cdt(~b_mask, metric="taxicab")
    return float(dist[a_mask].sum()) / n_a


def map_similarity(a: OccupancyGrid2D | np.ndarray, b: OccupancyGrid2D | np.ndarray,
                   resolution_m: float | None = None) -> MapSimilarity:
    """Eqs. 17-18: image similarity psi(A, B) of two three-valued grids of the same frame (0 = identical).

    ``a``, ``b``: ``OccupancyGrid2D`` (same shape, resolution and origin, else InputError) or (H, W) arrays
    of -1 / 0 / 100 (then ``resolution_m`` gives the metre value). Symmetric by construction. See the
    module docstring for empty classes.
    """
    da, ra, oa = _grid_array(a)
    db, rb, ob = _grid_array(b)
    if da.shape != db.shape:
        raise InputError(f"grids differ in shape: {da.shape} vs {db.shape} (align them first: align_grid)")
    if ra is not None and rb is not None and not math.isclose(ra, rb, rel_tol=1e-9):
        raise InputError(f"grids differ in resolution: {ra} vs {rb}")
    if oa is not None and ob is not None:
        scale = ra or rb or 1.0
        if max(abs(oa[0] - ob[0]), abs(oa[1] - ob[1])) > 1e-6 * scale:
            raise InputError(f"grids differ in origin: {oa} vs {ob} (align them first: align_grid)")
    res = resolution_m if resolution_m is not None else (ra if ra is not None else rb)
    h, w = da.shape
    penalty = float(h + w)
    total = 0.0
    terms: dict[str, tuple[float, float]] = {}
    absent: list[str] = []
    for v in _VALUES:
        ma, mb = da == v, db == v
        pair = []
        for src, dst, name in ((ma, mb, "B"), (mb, ma, "A")):
            d = _mean_min_distance(src, dst)
            if d is None:
                absent.append(f"{v.name.lower()}:{name}")
                d = penalty
            pair.append(d)
        terms[v.name.lower()] = (pair[0], pair[1])
        total += pair[0] + pair[1]
    if absent:
        log.debug("map_similarity: classes missing %s, penalty %.0f cells each", absent, penalty)
    metres = total * res if res is not None else float("nan")
    return MapSimilarity(total, metres, terms, tuple(absent))


# --------------------------------------------------------------------------------- ground-truth grids


def ground_truth_grid(gt: GroundTruthGrid) -> OccupancyGrid2D:
    """GroundTruthGrid -> three-valued grid: occupied cells OCCUPIED, reachable interior FREE, rest UNKNOWN."""
    data = np.full(gt.occupied.shape, CellState.UNKNOWN, dtype=np.int8)
    data[gt.inside] = CellState.FREE
    data[gt.occupied] = CellState.OCCUPIED
    return OccupancyGrid2D(data, gt.origin_xy_m, gt.resolution_m)


def align_grid(grid: OccupancyGrid2D, like: OccupancyGrid2D | GroundTruthGrid) -> OccupancyGrid2D:
    """Re-index ``grid`` onto the frame (origin, shape) of ``like``: cells outside ``grid`` become UNKNOWN,
    cells outside ``like`` are cut. Both must share the resolution and the lattice (origins a whole
    number of cells apart), else InputError."""
    res = like.resolution_m
    shape = like.occupied.shape if isinstance(like, GroundTruthGrid) else like.data.shape
    if not math.isclose(grid.resolution_m, res, rel_tol=1e-9):
        raise InputError(f"grids differ in resolution: {grid.resolution_m} vs {res}")
    shift = (np.asarray(grid.origin_xy_m) - np.asarray(like.origin_xy_m)) / res
    k = np.rint(shift)
    if np.any(np.abs(shift - k) > 1e-6):
        raise InputError(f"grid origins {grid.origin_xy_m} and {like.origin_xy_m} are not on one lattice")
    dc, dr = int(k[0]), int(k[1])  # grid cell [r, c] is like cell [r + dr, c + dc]
    out = np.full(shape, CellState.UNKNOWN, dtype=np.int8)
    h, w = grid.data.shape
    r0, r1 = max(0, dr), min(shape[0], dr + h)
    c0, c1 = max(0, dc), min(shape[1], dc + w)
    if r1 > r0 and c1 > c0:
        out[r0:r1, c0:c1] = grid.data[r0 - dr:r1 - dr, c0 - dc:c1 - dc]
    return OccupancyGrid2D(out, like.origin_xy_m, res)


@dataclass(frozen=True)
class GridComparison:
    """A projected map grid against the ground-truth slice, in the ground truth's frame."""

    similarity: MapSimilarity  # eqs. 17-18 against ground_truth_grid(gt)
    occupied_recall: float  # share of ground-truth occupied cells the map has OCCUPIED
    free_recall: float  # share of ground-truth interior cells the map has FREE
    false_occupied: float  # share of ground-truth interior cells the map has OCCUPIED
    known_interior: float  # share of ground-truth interior cells the map knows (FREE or OCCUPIED)


def compare_with_ground_truth(grid: OccupancyGrid2D, gt: GroundTruthGrid) -> GridComparison:
    """Compare a projected grid with ``occupancy_grid(scene, z, res)`` cell by cell (same resolution)."""
    aligned = align_grid(grid, gt)
    truth = ground_truth_grid(gt)
    d = aligned.data

    def share(mask: np.ndarray, hit: np.ndarray) -> float:
        n = int(mask.sum())
        return float((mask & hit).sum()) / n if n else float("nan")

    return GridComparison(
        similarity=map_similarity(aligned, truth),
        occupied_recall=share(gt.occupied, d == CellState.OCCUPIED),
        free_recall=share(gt.inside, d == CellState.FREE),
        false_occupied=share(gt.inside, d == CellState.OCCUPIED),
        known_interior=share(gt.inside, d != CellState.UNKNOWN),
    )


# -------------------------------------------------------------------------------------- completeness


@dataclass(frozen=True)
class Completeness:
    """Share of ground-truth surface voxels found occupied in the map (§5.1: complete at >= 95 %)."""

    ratio: float  # n_covered / n_truth, 0..1
    n_truth: int
    n_covered: int
    tolerance_m: float

    @property
    def percent(self) -> float:
        """ratio in %."""
        return 100.0 * self.ratio

    def complete(self, threshold: float = 0.95) -> bool:
        """The dissertation's criterion: at least 95 % of the surface mapped."""
        return self.ratio >= threshold


def completeness(
    occupied: OccupancyMap3D | np.ndarray,
    gt_surface_voxels: np.ndarray,
    resolution_m: float,
    tolerance_m: float | None = None,
) -> Completeness:
    """Completeness of a 3-D map against ground-truth surface voxels (world ENU, metres).

    ``occupied``: the map (its ``occupied_centres()``) or (M, 3) occupied voxel centres.
    ``gt_surface_voxels``: (N, 3) centres from ``surface_voxels(scene, resolution_m)``. A truth voxel
    counts as covered if an occupied centre lies within ``tolerance_m`` (Chebyshev, per axis; default
    one voxel = ``resolution_m``) of it. NaN rows of either input are dropped (logged).
    """
    if not resolution_m > 0:
        raise InputError(f"resolution_m must be > 0, got {resolution_m}")
    tol = resolution_m if tolerance_m is None else float(tolerance_m)
    if not tol >= 0:
        raise InputError(f"tolerance_m must be >= 0, got {tolerance_m}")
    pts = occupied.occupied_centres() if isinstance(occupied, OccupancyMap3D) else np.asarray(occupied, float)
    truth = np.asarray(gt_surface_voxels, dtype=np.float64)
    for name, arr in (("occupied points", pts), ("gt_surface_voxels", truth)):
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise InputError(f"{name} must have shape (N, 3), got {arr.shape}")
    pts, truth = _finite(pts, "occupied points"), _finite(truth, "gt_surface_voxels")
    if len(truth) == 0:
        raise InputError("no ground-truth surface voxels to compare with")
    if len(pts) == 0:
        return Completeness(0.0, len(truth), 0, tol)
    # OctoMap's voxel centres are float32 (7.4749999 for 7.475): a neighbour one voxel away can sit 1e-7 m
    # beyond the tolerance, so the bound has a thousandth of a voxel of slack
    dist, _ = cKDTree(pts).query(truth, k=1, p=np.inf, distance_upper_bound=tol + 1e-3 * resolution_m)
    covered = int(np.isfinite(dist).sum())
    return Completeness(covered / len(truth), len(truth), covered, tol)


def _finite(arr: np.ndarray, name: str) -> np.ndarray:
    ok = np.all(np.isfinite(arr), axis=1)
    if not ok.all():
        log.warning("completeness: dropped %d non-finite rows of %s", int((~ok).sum()), name)
    return arr[ok]
