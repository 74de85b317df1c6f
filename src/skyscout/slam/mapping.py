"""Global map assembling (dissertation §4.1.5): a 3-D OctoMap and its 2-D projection at flight height.

Every SLAM node (key frame) keeps a compact, voxel-downsampled depth cloud in its camera frame
(``depth_cloud``). The global map is the OctoMap (Hornung et al. 2013) of all node clouds placed at the
node poses, with ray casting from the camera so that observed free space is cleared; after the pose
graph is optimised (loop closure, §4.1.4) the map is re-assembled from the corrected poses
(``OccupancyMap3D.rebuild``), as RTAB-Map does. The explorer and planner (§4.4, §4.5) work on a 2-D
three-valued grid projected from the OctoMap over a band of heights around the flight height (the
2.5-D assumption of §4.4): ``project_grid``.

Conventions: world ENU metres, camera optical frame x right / y down / z forward, ``T_world_camera``
maps camera points into the world. OctoMap voxel k spans ``[k, k + 1) * resolution`` on every axis
(voxel boundaries on the resolution lattice, centres at half-integers). The 2-D grid uses the cell
convention of ``skyscout.sim.groundtruth.GroundTruthGrid``: row = y index, column = x index, cell
[r, c] spans x in ``origin_x + [c, c + 1) * resolution`` and y in ``origin_y + [r, r + 1) * resolution``.
File writes go through a temporary file and ``os.replace``.
"""

from __future__ import annotations

import enum
import logging
import math
import os
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyoctomap
import yaml

from skyscout.errors import InputError
from skyscout.geometry import CellLattice
from skyscout.messages import CameraIntrinsics
from skyscout.slam.config import MapConfig

__all__ = [
    "CellState",
    "MapConfig",
    "OccupancyGrid2D",
    "OccupancyMap3D",
    "depth_cloud",
    "load_map_server",
    "project_grid",
    "save_grid_png",
    "save_map_server",
    "transform_points",
    "voxel_downsample",
]

log = logging.getLogger(__name__)

_EPS = 1e-9
_CELL_EPS = 1e-4  # OctoMap returns float32 coordinates: ~1e-7 m off the lattice, far more than 1e-9


class CellState(enum.IntEnum):
    """Three-valued occupancy, the values of ROS ``nav_msgs/OccupancyGrid``."""

    UNKNOWN = -1
    FREE = 0
    OCCUPIED = 100


# --------------------------------------------------------------------------------------------- clouds


def _as_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    """(N, 3) float64 view of ``points`` or InputError (shape only; non-finite rows are kept)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{name} must have shape (N, 3), got {pts.shape}")
    return pts


def _as_transform(T: np.ndarray, name: str = "T_world_camera") -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"{name} must be a finite 4x4 matrix, got shape {T.shape}")
    return T


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """(N, 3) points in frame b -> (N, 3) points in frame a through the 4x4 ``T_a_b``."""
    T = _as_transform(T_a_b, "T_a_b")
    pts = _as_points(points_b)
    return pts @ T[:3, :3].T + T[:3, 3]


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """(N, 3) points -> (M, 3) centroids, one per occupied ``voxel_m`` cube (lattice at the frame origin).

    Rows with a NaN/inf are dropped. Output order: sorted by voxel key. ``voxel_m <= 0`` returns the finite
    rows unchanged.
    """
    pts = _as_points(points)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if voxel_m <= 0 or len(pts) == 0:
        return pts.copy()
    index = np.floor(pts / voxel_m).astype(np.int64)
    low = index.min(axis=0)
    span = index.max(axis=0) - low + 1
    shifted = index - low
    keys = (shifted[:, 0] * span[1] + shifted[:, 1]) * span[2] + shifted[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    out = np.empty((len(counts), 3))
    for axis in range(3):
        out[:, axis] = np.bincount(inverse, weights=pts[:, axis], minlength=len(counts)) / counts
    return out


def depth_cloud(
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    stride: int = 4,
    max_range_m: float = 4.0,
    min_range_m: float = 0.0,
    voxel_m: float = 0.0,
) -> np.ndarray:
    """A node's compact depth cloud (§4.1.5): (H, W) depth in metres -> (N, 3) camera-frame points.

    Pinhole back-projection of every ``stride``-th pixel (rows and columns) at pixel centres' integer
    coordinates: x = (u - cx) z / fx, y = (v - cy) z / fy, z = depth (optical frame: x right, y down,
    z forward). Pixels with depth <= 0, NaN/inf, z < ``min_range_m`` or Euclidean range > ``max_range_m``
    are dropped; ``voxel_m`` > 0 then keeps one centroid per voxel (``voxel_downsample``).
    """
    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise InputError(f"depth_m must be a 2-D (H, W) image, got shape {depth.shape}")
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise InputError(f"depth image {depth.shape} does not match intrinsics "
                         f"{intrinsics.height}x{intrinsics.width}")
    if stride < 1:
        raise InputError(f"stride must be >= 1, got {stride}")
    z = depth[::stride, ::stride].astype(np.float64)
    v = np.arange(0, depth.shape[0], stride, dtype=np.float64)
    u = np.arange(0, depth.shape[1], stride, dtype=np.float64)
    x = (u[None, :] - intrinsics.cx) / intrinsics.fx * z
    y = (v[:, None] - intrinsics.cy) / intrinsics.fy * z
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z > 0) & (z >= min_range_m)
        valid &= x * x + y * y + z * z <= max_range_m * max_range_m
    pts = np.stack([x[valid], y[valid], z[valid]], axis=1)
    return voxel_downsample(pts, voxel_m) if voxel_m > 0 else pts


# ------------------------------------------------------------------------------------------ 3-D map


class OccupancyMap3D:
    """The global 3-D occupancy map (§4.1.5): a ``pyoctomap.OcTree`` fed with node clouds by ray casting."""

    def __init__(self, config: MapConfig | None = None) -> None:
        self.config = config or MapConfig()
        self.tree = self._new_tree(self.config.resolution_m)
        self.clouds_inserted = 0
        self.points_inserted = 0
        self.points_skipped = 0  # non-finite rows dropped by insert_cloud
        self._revision = 0  # bumped by every change of the tree: the key of the cached ``leaves()``
        self._inner_stale = False  # lazy insertions since the last updateInnerOccupancy
        self._leaves_cache: tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None

    def _new_tree(self, resolution_m: float) -> pyoctomap.OcTree:
        c = self.config
        tree = pyoctomap.OcTree(float(resolution_m))
        tree.setProbHit(c.prob_hit)
        tree.setProbMiss(c.prob_miss)
        tree.setClampingThresMin(c.clamping_min)
        tree.setClampingThresMax(c.clamping_max)
        tree.setOccupancyThres(c.occupancy_threshold)
        return tree

    @property
    def resolution_m(self) -> float:
        """Leaf edge length, metres."""
        return float(self.tree.getResolution())

    # --- building -------------------------------------------------------------------------------

    def insert_cloud(self, points_world: np.ndarray, origin_world: np.ndarray, *, lazy: bool = False) -> int:
        """Integrate one cloud: (N, 3) world points seen from the sensor at (3,) ``origin_world``.

        OctoMap's ``insertPointCloud`` casts a ray from the origin to every point: the cells crossed are
        updated as free, the end cell as occupied; rays longer than ``max_range_m`` are cut there and
        clear free space only. Rows with NaN/inf are counted in ``points_skipped`` and dropped; an empty
        cloud is a no-op. ``lazy``: OctoMap's lazy evaluation, the leaves updated but the inner nodes and
        pruning left for ``update_inner`` (what ``insert_nodes`` does). Returns the number of points inserted.
        """
        pts = _as_points(points_world, "points_world")
        origin = np.asarray(origin_world, dtype=np.float64).reshape(-1)
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise InputError(f"origin_world must be 3 finite numbers, got {origin_world!r}")
        finite = np.all(np.isfinite(pts), axis=1)
        n_bad = int(len(pts) - finite.sum())
        if n_bad:
            self.points_skipped += n_bad
            log.warning("insert_cloud: skipped %d non-finite of %d points", n_bad, len(pts))
            pts = pts[finite]
        if len(pts) == 0:
            log.debug("insert_cloud: empty cloud, nothing inserted")
            return 0
        self.tree.insertPointCloud(np.ascontiguousarray(pts), origin, max_range=float(self.config.max_range_m),
                                   lazy_eval=lazy)
        self._inner_stale |= lazy
        self._revision += 1
        self.clouds_inserted += 1
        self.points_inserted += len(pts)
        return len(pts)

    def insert_node(self, T_world_camera: np.ndarray, cloud_camera: np.ndarray, *, lazy: bool = False) -> int:
        """Integrate a node: (N, 3) camera-frame cloud placed by the 4x4 ``T_world_camera``."""
        T = _as_transform(T_world_camera)
        return self.insert_cloud(transform_points(T, cloud_camera), T[:3, 3], lazy=lazy)

    def insert_nodes(self, nodes: Iterable[tuple[np.ndarray, np.ndarray]]) -> int:
        """Integrate (``T_world_camera`` 4x4, (N, 3) camera cloud) pairs in order, then update the inner nodes once.

        The leaves get exactly the values of one ``insert_node`` per node (tested). It is about twice as
        fast: pyoctomap walks the whole tree after every eager insertion. The tree stays unpruned (about
        twice the leaves) until ``to_max_likelihood``. Returns the number of points inserted.
        """
        n = sum(self.insert_node(T, cloud, lazy=True) for T, cloud in nodes)
        self.update_inner()
        return n

    def update_inner(self) -> None:
        """Bring the inner nodes up to date after lazy insertions (OctoMap's ``updateInnerOccupancy``)."""
        if self._inner_stale:
            self.tree.updateInnerOccupancy()
            self._inner_stale = False

    def to_max_likelihood(self) -> None:
        """Set every node to its maximum-likelihood value and prune the tree, in place (what ``.bt`` stores).

        Every voxel keeps its state, occupied, free or unknown (tested). The log-odds are lost, so later
        insertions would weigh against clamped values: this is for the final map. Pruning halves the leaves
        that ``leaves`` walks.
        """
        self.update_inner()
        if self.tree.size() > 0:
            # pyoctomap exposes toMaxLikelihood but not prune(); writeBinary does both in place (OctoMap's
            # OcTree::writeBinary), so its bytes are discarded
            self.tree.writeBinary()
        self._revision += 1

    def insert_occupied(self, points_world: np.ndarray) -> int:
        """Record one hit in the voxel of each (N, 3) world point, without ray casting (no free space).

        For maps built from known geometry (ground truth, tests). Non-finite rows are counted and
        skipped. Returns the number of points recorded.
        """
        pts = _as_points(points_world, "points_world")
        finite = np.all(np.isfinite(pts), axis=1)
        self.points_skipped += int(len(pts) - finite.sum())
        pts = np.ascontiguousarray(pts[finite])
        if len(pts) == 0:
            return 0
        self.tree.updateNodes(pts, True, lazy_eval=True)
        self.tree.updateInnerOccupancy()
        self._revision += 1
        self.points_inserted += len(pts)
        return len(pts)

    def rebuild(self, nodes: Iterable[tuple[np.ndarray, np.ndarray]]) -> int:
        """Clear the map and re-assemble it from (``T_world_camera`` 4x4, (N, 3) camera cloud) pairs.

        Used after pose-graph optimisation (§4.1.4-4.1.5): the node clouds are kept, the poses change.
        Returns the number of points inserted.
        """
        self.tree = self._new_tree(self.config.resolution_m)
        self._revision += 1
        self._inner_stale = False
        self.clouds_inserted = self.points_inserted = self.points_skipped = 0
        return self.insert_nodes(nodes)

    def rebuild_max_likelihood(self, nodes: Iterable[tuple[np.ndarray, np.ndarray]]) -> int:
        """``rebuild`` then ``to_max_likelihood``, in one compiled pass (``skyscout.slam.assembly``).

        The tree is the one OctoMap makes of the same insertions, byte for byte in ``.bt`` (tested), 5-8x
        faster (docs/maps.md). Non-finite rows are counted in ``points_skipped`` and dropped, as in
        ``insert_cloud``. When the map's box would exceed ``assembly_max_voxels`` (8 bytes each), OctoMap
        inserts it. Returns the number of points inserted."""
        from skyscout.slam.assembly import SensorModel, assemble

        nodes = [(_as_transform(T), _as_points(cloud, "cloud_camera")) for T, cloud in nodes]
        t = self.tree  # configured by _new_tree from self.config: OctoMap's own float32 log-odds
        model = SensorModel(t.getProbHitLog(), t.getProbMissLog(), t.getClampingThresMinLog(),
                            t.getClampingThresMaxLog(), t.getOccupancyThresLog())
        placed = [(T, transform_points(T, cloud)) for T, cloud in nodes]
        finite = [np.all(np.isfinite(p), axis=1) for _, p in placed]
        result = assemble(((T[:3, 3], p[f]) for (T, p), f in zip(placed, finite, strict=True)),
                          float(self.config.resolution_m), self.config.max_range_m, model,
                          self.config.assembly_max_voxels)
        if result is None:
            log.info("map assembly: the box is too big for the compiled pass; inserting through OctoMap")
            n = self.rebuild(nodes)
            self.to_max_likelihood()
            return n
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "map.bt"
            path.write_bytes(result.bt)
            tree = self._new_tree(self.config.resolution_m)
            if not tree.readBinary(str(path)):
                raise InputError("map assembly: OctoMap could not read the assembled tree")
        self.tree = tree
        self._revision += 1
        self._inner_stale = False
        self.clouds_inserted = sum(1 for f in finite if f.any())
        self.points_inserted = int(sum(int(f.sum()) for f in finite))
        self.points_skipped = int(sum(int((~f).sum()) for f in finite))
        if self.points_skipped:
            log.warning("map assembly: skipped %d non-finite of %d points", self.points_skipped,
                        self.points_skipped + self.points_inserted)
        leaves = (result.centres, result.sizes, result.occupied)
        for a in leaves:
            a.flags.writeable = False
        self._leaves_cache = (self._revision, leaves)  # the leaves without a walk of the tree
        return self.points_inserted

    # --- files ----------------------------------------------------------------------------------

    def save_bt(self, path: str | Path) -> Path:
        """Write the binary (maximum-likelihood) OctoMap ``.bt`` file (octovis / ROS octomap_server).

        As OctoMap's ``writeBinary`` does, this turns the tree itself to maximum likelihood and prunes it
        (``to_max_likelihood``)."""
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp")
        self.update_inner()
        ok = self.tree.writeBinary(str(tmp))
        self._revision += 1
        if not ok:
            raise InputError(f"cannot write OctoMap file {path}")
        os.replace(tmp, path)
        return path

    @classmethod
    def load_bt(cls, path: str | Path, config: MapConfig | None = None) -> OccupancyMap3D:
        """Read a binary ``.bt`` file; the resolution comes from the file (overriding ``config``)."""
        path = Path(path)
        if not path.is_file():
            raise InputError(f"no OctoMap file {path}")
        out = cls(config)
        if not out.tree.readBinary(str(path)):
            raise InputError(f"{path} is not a binary OctoMap (.bt) file")
        res = out.resolution_m
        if not math.isclose(res, out.config.resolution_m):
            out.config = out.config.model_copy(update={"resolution_m": res})
        return out

    # --- queries --------------------------------------------------------------------------------

    def leaves(self, bbx_min: np.ndarray | None = None, bbx_max: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All known leaves (optionally those meeting a world box): (N, 3) centres, (N,) edge lengths in
        metres, (N,) bool occupied. Pruned leaves are larger than the resolution. The whole-tree result is
        cached until the tree changes (read-only arrays): the post-flight metrics and grid share one pass."""
        if self.tree.size() == 0:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=bool)
        box = None if bbx_min is None or bbx_max is None else (bbx_min, bbx_max)
        whole = box is None
        if whole and self._leaves_cache is not None and self._leaves_cache[0] == self._revision:
            return self._leaves_cache[1]
        out = self._iterate_leaves(box)
        if whole:
            for a in out:
                a.flags.writeable = False
            self._leaves_cache = (self._revision, out)
        return out

    def _iterate_leaves(self, bbx: tuple[np.ndarray, np.ndarray] | None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if bbx is None:
            iterator = self.tree.begin_leafs()
        else:
            iterator = self.tree.begin_leafs_bbx(np.asarray(bbx[0], dtype=np.float64),
                                                 np.asarray(bbx[1], dtype=np.float64))
        centres, sizes, occupied = [], [], []
        occ = self.tree.isNodeOccupied
        for it in iterator:
            centres.append(it.getCoordinate())
            sizes.append(it.getSize())
            occupied.append(occ(it))
        if not centres:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=bool)
        return np.asarray(centres, dtype=np.float64), np.asarray(sizes), np.asarray(occupied, dtype=bool)

    def leaf_counts(self) -> tuple[int, int]:
        """(occupied leaves, free leaves) as stored (a pruned leaf counts once)."""
        _, _, occupied = self.leaves()
        return int(occupied.sum()), int((~occupied).sum())

    def occupied_centres(self) -> np.ndarray:
        """(N, 3) world centres of the occupied voxels at the finest resolution (pruned leaves expanded)."""
        centres, sizes, occupied = self.leaves()
        return _expand_leaves(centres[occupied], sizes[occupied], self.resolution_m)

    def state(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N,) int8 ``CellState`` of the voxel holding each (NaN rows: UNKNOWN)."""
        pts = _as_points(points_world, "points_world")
        out = np.full(len(pts), CellState.UNKNOWN, dtype=np.int8)
        tree = self.tree
        if tree.size() == 0:
            return out
        for i in np.flatnonzero(np.all(np.isfinite(pts), axis=1)):
            node = tree.search(pts[i])
            if node is not None:
                out[i] = CellState.OCCUPIED if tree.isNodeOccupied(node) else CellState.FREE
        return out


def _expand_leaves(centres: np.ndarray, sizes: np.ndarray, resolution_m: float) -> np.ndarray:
    """Leaves (N, 3) centres / (N,) sizes -> (M, 3) centres of their finest-resolution voxels."""
    if len(centres) == 0:
        return np.zeros((0, 3))
    k = np.rint(sizes / resolution_m).astype(np.int64)
    out = [centres[k == 1]]
    for n in np.unique(k[k > 1]):
        offs = (np.arange(n) - (n - 1) / 2.0) * resolution_m
        grid = np.stack(np.meshgrid(offs, offs, offs, indexing="ij"), axis=-1).reshape(-1, 3)
        out.append((centres[k == n][:, None, :] + grid[None, :, :]).reshape(-1, 3))
    return np.concatenate(out)


# ------------------------------------------------------------------------------------------ 2-D grid


@dataclass(frozen=True)
class OccupancyGrid2D(CellLattice):
    """A three-valued 2-D occupancy grid (``CellState`` values -1 / 0 / 100), ROS-like.

    ``data`` (H, W) int8: row = y index, column = x index; cell [r, c] spans world
    x in origin_x + [c, c+1] * resolution_m and y in origin_y + [r, r+1] * resolution_m (the convention
    of ``skyscout.sim.groundtruth.GroundTruthGrid``). ``origin_xy_m``: world (x, y) of the outer corner of
    cell [0, 0] (the lower-left corner, as in map_server's ``origin``).
    """

    data: np.ndarray
    origin_xy_m: tuple[float, float]
    resolution_m: float

    def __post_init__(self) -> None:
        data = np.asarray(self.data)
        if data.ndim != 2:
            raise InputError(f"grid data must be 2-D, got shape {data.shape}")
        if not self.resolution_m > 0:
            raise InputError(f"resolution_m must be > 0, got {self.resolution_m}")
        if not np.isin(data, (CellState.UNKNOWN, CellState.FREE, CellState.OCCUPIED)).all():
            raise InputError("grid data must hold only -1 (unknown), 0 (free), 100 (occupied)")
        object.__setattr__(self, "data", data.astype(np.int8, copy=False))
        object.__setattr__(self, "origin_xy_m", (float(self.origin_xy_m[0]), float(self.origin_xy_m[1])))
        object.__setattr__(self, "resolution_m", float(self.resolution_m))

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) = (rows along y, columns along x)."""
        return self.data.shape  # type: ignore[return-value]

    def _cells_shape(self) -> tuple[int, int]:
        return self.data.shape  # type: ignore[return-value]

    def counts(self) -> dict[str, int]:
        """Number of unknown / free / occupied cells."""
        return {s.name.lower(): int((self.data == s).sum()) for s in CellState}


def _snap_bounds(bounds: tuple[float, float, float, float], res: float) -> tuple[float, float, int, int]:
    """(x_min, y_min, x_max, y_max) -> lattice origin (x0, y0) and (width, height) in cells covering it."""
    x_min, y_min, x_max, y_max = (float(b) for b in bounds)
    if not (np.all(np.isfinite([x_min, y_min, x_max, y_max])) and x_max > x_min and y_max > y_min):
        raise InputError(f"bounds must be finite (x_min, y_min, x_max, y_max) with max > min, got {bounds}")
    x0 = math.floor(x_min / res + _EPS) * res
    y0 = math.floor(y_min / res + _EPS) * res
    width = max(1, math.ceil((x_max - x0) / res - _EPS))
    height = max(1, math.ceil((y_max - y0) / res - _EPS))
    return x0, y0, width, height


def project_grid(
    octomap: OccupancyMap3D,
    band_m: tuple[float, float] | None = None,
    resolution_m: float | None = None,
    bounds_xy_m: tuple[float, float, float, float] | None = None,
) -> OccupancyGrid2D:
    """Project the OctoMap onto a 2-D grid over the height band ``band_m`` = (z_min, z_max) (§4.4, 2.5-D).

    A column (cell) is OCCUPIED if any occupied leaf meeting the band overlaps it, FREE if a free leaf in
    the band overlaps it and no occupied one does, UNKNOWN otherwise. ``resolution_m`` defaults to the
    OctoMap's; ``bounds_xy_m`` = (x_min, y_min, x_max, y_max), metres, defaults to the band leaves'
    extent; it is snapped outward to the resolution lattice (origin a multiple of the resolution, like
    ``GroundTruthGrid``), so grids of the same resolution compare cell by cell.
    """
    cfg = octomap.config
    z_min, z_max = band_m if band_m is not None else (cfg.z_min_m, cfg.z_max_m)
    if not z_max > z_min:
        raise InputError(f"band must have z_max > z_min, got {band_m}")
    res = float(resolution_m) if resolution_m is not None else octomap.resolution_m
    if not res > 0:
        raise InputError(f"resolution_m must be > 0, got {resolution_m}")
    if octomap.tree.size() == 0:
        lo, hi = np.zeros(3), np.zeros(3)
    else:
        lo = np.asarray(octomap.tree.getMetricMin(), dtype=np.float64) - res
        hi = np.asarray(octomap.tree.getMetricMax(), dtype=np.float64) + res
    lo[2], hi[2] = z_min, z_max
    if bounds_xy_m is not None:
        lo[:2] = bounds_xy_m[:2]
        hi[:2] = bounds_xy_m[2:]
    if bounds_xy_m is None:  # the box spans the whole tree in x, y: the cached whole-tree pass, z filtered below
        centres, sizes, occupied = octomap.leaves()
    else:
        centres, sizes, occupied = octomap.leaves(lo, hi)
    # the bbx iterator works on whole keys: keep only leaves really overlapping the band
    half = sizes / 2
    keep = (centres[:, 2] + half > z_min + _CELL_EPS * res) & (centres[:, 2] - half < z_max - _CELL_EPS * res)
    centres, half, occupied = centres[keep], half[keep], occupied[keep]
    if bounds_xy_m is None:
        if len(centres) == 0:
            raise InputError("the map has no leaves in the band and no bounds were given")
        bounds_xy_m = (float((centres[:, 0] - half).min()), float((centres[:, 1] - half).min()),
                       float((centres[:, 0] + half).max()), float((centres[:, 1] + half).max()))
    x0, y0, width, height = _snap_bounds(bounds_xy_m, res)
    free = np.zeros((height, width), dtype=bool)
    occ = np.zeros((height, width), dtype=bool)
    # cell ranges [c0, c1) x [r0, r1) of every leaf footprint, clipped to the grid
    c0 = np.clip(np.floor((centres[:, 0] - half - x0) / res + _CELL_EPS), 0, width).astype(np.int64)
    c1 = np.clip(np.ceil((centres[:, 0] + half - x0) / res - _CELL_EPS), 0, width).astype(np.int64)
    r0 = np.clip(np.floor((centres[:, 1] - half - y0) / res + _CELL_EPS), 0, height).astype(np.int64)
    r1 = np.clip(np.ceil((centres[:, 1] + half - y0) / res - _CELL_EPS), 0, height).astype(np.int64)
    inside = (c1 > c0) & (r1 > r0)
    single = inside & (c1 - c0 == 1) & (r1 - r0 == 1)
    occ[r0[single & occupied], c0[single & occupied]] = True
    free[r0[single & ~occupied], c0[single & ~occupied]] = True
    for i in np.flatnonzero(inside & ~single):  # pruned (large) leaves: few
        (occ if occupied[i] else free)[r0[i]:r1[i], c0[i]:c1[i]] = True
    data = np.full((height, width), CellState.UNKNOWN, dtype=np.int8)
    data[free] = CellState.FREE
    data[occ] = CellState.OCCUPIED
    return OccupancyGrid2D(data, (x0, y0), res)


# ------------------------------------------------------------------------------------------- files

_PGM_FREE, _PGM_OCCUPIED, _PGM_UNKNOWN = 254, 0, 205
_OCCUPIED_THRESH, _FREE_THRESH = 0.65, 0.196  # map_server defaults


def _atomic_write(path: Path, data: bytes) -> None:
    """Whole-file write through a temporary file and ``os.replace`` (as ``skyscout.runs.atomic_write``)."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _grid_image(grid: OccupancyGrid2D) -> np.ndarray:
    """(H, W) uint8 map_server trinary image, top row = max y (rows flipped)."""
    img = np.full(grid.data.shape, _PGM_UNKNOWN, dtype=np.uint8)
    img[grid.data == CellState.FREE] = _PGM_FREE
    img[grid.data == CellState.OCCUPIED] = _PGM_OCCUPIED
    return np.ascontiguousarray(img[::-1])


def _encode(ext: str, img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(ext, img)
    if not ok:
        raise InputError(f"cannot encode a {ext} image")
    return buf.tobytes()


def save_map_server(grid: OccupancyGrid2D, stem: str | Path) -> tuple[Path, Path]:
    """Write ``<stem>.pgm`` + ``<stem>.yaml`` in ROS map_server format; returns (yaml path, pgm path).

    Trinary image: 254 free, 0 occupied, 205 unknown, top row = max y; YAML: image, resolution,
    origin [x, y, yaw] of the lower-left corner, negate 0, occupied_thresh 0.65, free_thresh 0.196.
    """
    stem = Path(stem)
    pgm = stem.with_name(stem.name + ".pgm")
    yml = stem.with_name(stem.name + ".yaml")
    _atomic_write(pgm, _encode(".pgm", _grid_image(grid)))
    meta = {
        "image": pgm.name,
        "mode": "trinary",
        "resolution": grid.resolution_m,
        "origin": [grid.origin_xy_m[0], grid.origin_xy_m[1], 0.0],
        "negate": 0,
        "occupied_thresh": _OCCUPIED_THRESH,
        "free_thresh": _FREE_THRESH,
    }
    _atomic_write(yml, yaml.safe_dump(meta, sort_keys=False).encode())
    return yml, pgm


def load_map_server(yaml_path: str | Path) -> OccupancyGrid2D:
    """Read a map_server ``map.yaml`` (+ its image) back into an ``OccupancyGrid2D``.

    Thresholds as map_server: p = (255 - v) / 255 (or v / 255 with negate); p > occupied_thresh is
    occupied, p < free_thresh free, else unknown. A non-zero origin yaw is refused.
    """
    yaml_path = Path(yaml_path)
    try:
        meta = yaml.safe_load(yaml_path.read_text())
        image_path = yaml_path.parent / meta["image"]
        res = float(meta["resolution"])
        ox, oy, yaw = (float(v) for v in meta["origin"])
        negate = int(meta.get("negate", 0))
        occ_t = float(meta.get("occupied_thresh", _OCCUPIED_THRESH))
        free_t = float(meta.get("free_thresh", _FREE_THRESH))
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"cannot read map_server file {yaml_path}: {exc}") from exc
    if abs(yaw) > 1e-12:
        raise InputError(f"{yaml_path}: rotated map origins (yaw {yaw}) are not supported")
    img = cv2.imread(str(image_path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(f"cannot read map image {image_path}")
    v = img[::-1].astype(np.float64)
    p = v / 255.0 if negate else (255.0 - v) / 255.0
    data = np.full(img.shape, CellState.UNKNOWN, dtype=np.int8)
    data[p < free_t] = CellState.FREE
    data[p > occ_t] = CellState.OCCUPIED
    return OccupancyGrid2D(data, (ox, oy), res)


def save_grid_png(grid: OccupancyGrid2D, path: str | Path) -> Path:
    """Write the grid as a greyscale PNG (same values and orientation as the PGM), atomically."""
    path = Path(path)
    _atomic_write(path, _encode(".png", _grid_image(grid)))
    return path
