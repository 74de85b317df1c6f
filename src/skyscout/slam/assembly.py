"""The final map's assembly (§4.1.5) in one compiled pass: OctoMap's ray casting on a dense box, then its
maximum-likelihood tree written in OctoMap's binary (``.bt``) format.

After the flight the OctoMap is re-assembled from every node's cloud at its optimised pose. Through
pyoctomap that costs ~45 ms per node (room: 200 nodes, 9 s): OctoMap walks its tree for every voxel a
ray crosses, and pyoctomap re-walks the whole tree after each cloud. Here the same updates go into a dense
log-odds box, with OctoMap's own arithmetic, so the result is the same map, not an approximation:

- ``computeUpdate``: per cloud, the voxels crossed by the rays are free, the end voxels occupied, and a
  voxel both free and occupied in one cloud counts as occupied; rays past ``max_range`` are cut there and
  clear free space only. The rays are OctoMap's ``computeRayKeys`` (Amanatides-Woo 3-D DDA) in the same
  float32 / float64 mix, so ties break the same way.
- ``updateNode``: log-odds += hit or miss (float32), clamped to the clamping thresholds.
- ``toMaxLikelihood`` + ``prune`` + ``writeBinary``: a node is a leaf when all its voxels are known and in
  one state; each inner node writes 2 bits per child in pre-order.

The bytes equal pyoctomap's ``writeBinary`` of the same insertions (tests/test_mapping.py). The box holds
8 bytes per voxel; a map whose box is bigger than the caller's limit is left to OctoMap itself.
Keys are OctoMap's: ``floor(coordinate / resolution) + 32768`` on each axis, 16 levels.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numba
import numpy as np

_TREE_DEPTH = 16
_TREE_MAX_VAL = 32768  # OctoMap's key of coordinate 0
_DBL_MAX = 1.7976931348623157e308
_HEADER = ("# Octomap OcTree binary file\n# (feel free to add / change comments, but leave the first line as "
           "it is!)\n#\nid OcTree\nsize {size}\nres {res:g}\ndata\n")
_FREE, _OCCUPIED, _INNER = 1, 2, 3  # also the 2-bit child codes of the .bt format (10, 01, 11 as bitsets)


@dataclass(frozen=True)
class SensorModel:
    """OctoMap's sensor model in its own float32 log-odds (as ``OcTree.getProbHitLog()`` etc. return them)."""

    hit_log: float
    miss_log: float
    clamp_min_log: float
    clamp_max_log: float
    occupied_log: float


@dataclass(frozen=True)
class MaxLikelihoodMap:
    """The assembled map: ``bt`` the whole ``.bt`` file; its leaves as ``OccupancyMap3D.leaves`` gives them,
    (N, 3) world centres, (N,) edge lengths in metres, (N,) bool occupied; ``n_nodes`` the tree's size."""

    bt: bytes
    centres: np.ndarray
    sizes: np.ndarray
    occupied: np.ndarray
    n_nodes: int


def _key(coord: np.ndarray, factor: float) -> np.ndarray:
    """OctoMap's ``coordToKey`` of float32 coordinates (as float64 products), int64, unchecked."""
    return np.floor(factor * coord.astype(np.float64)).astype(np.int64) + _TREE_MAX_VAL


def assemble(scans: Iterable[tuple[np.ndarray, np.ndarray]], resolution_m: float, max_range_m: float,
             model: SensorModel, max_voxels: int) -> MaxLikelihoodMap | None:
    """((3,) world sensor origin, (N, 3) finite world points) scans in insertion order -> the
    maximum-likelihood map, as OctoMap's ``insertPointCloud`` of each scan in turn makes it.

    Returns None when the dense box would hold more than ``max_voxels`` voxels, or a key falls outside
    OctoMap's range: the caller then inserts through OctoMap.
    """
    clouds, origins = [], []
    for origin, points in scans:
        clouds.append(np.asarray(points, dtype=np.float64).astype(np.float32))  # pyoctomap passes float32
        origins.append(np.asarray(origin, dtype=np.float64).astype(np.float32))
    factor = 1.0 / resolution_m
    if not clouds:
        return _empty(resolution_m)
    pts = np.concatenate(clouds)
    org = np.stack(origins)
    starts = np.concatenate([[0], np.cumsum([len(c) for c in clouds])]).astype(np.int64)
    keys = np.concatenate([_key(pts, factor), _key(org, factor)])
    if keys.min() < 0 or keys.max() >= 2 * _TREE_MAX_VAL:
        return None
    lo = keys.min(axis=0) - 2  # the DDA may round one voxel past an end; the kernel checks
    dims = (keys.max(axis=0) + 3 - lo + 3) // 4 * 4  # whole bricks
    if int(np.prod(dims)) > max_voxels:
        return None
    n_box = int(np.prod(dims))
    mark = np.full(n_box, -1, dtype=np.int32)
    log_odds = np.zeros(n_box, dtype=np.float32)
    ok = _integrate(pts, starts, org, lo, dims, float(resolution_m), factor, float(max_range_m),
                    np.float32(model.hit_log), np.float32(model.miss_log), np.float32(model.clamp_min_log),
                    np.float32(model.clamp_max_log), mark, log_odds)
    if not ok:
        return None
    known = np.flatnonzero(mark >= 0)
    if len(known) == 0:  # nothing seen: empty (or all non-finite) clouds
        return _empty(resolution_m)
    state = np.where(log_odds[known] >= np.float32(model.occupied_log), _OCCUPIED, _FREE).astype(np.uint8)
    bx, by, bz = np.unravel_index(known >> 6, tuple(int(d) // 4 for d in dims))
    within = known & 63
    kx = lo[0] + 4 * bx + (within >> 4)
    ky = lo[1] + 4 * by + ((within >> 2) & 3)
    kz = lo[2] + 4 * bz + (within & 3)
    return _max_likelihood_tree(kx, ky, kz, state, resolution_m)


def _empty(resolution_m: float) -> MaxLikelihoodMap:
    return MaxLikelihoodMap(_HEADER.format(size=0, res=resolution_m).encode(), np.zeros((0, 3)), np.zeros(0),
                            np.zeros(0, dtype=bool), 0)


# ------------------------------------------------------------------------------------- ray casting
# Per voxel of the box: ``log_odds`` float32 and ``mark`` int32, 2 scan + 1 when scan ``scan`` hit the voxel,
# 2 scan when it freed it, -1 never touched. The occupied ends of a scan are updated first, then
# each ray voxel once unless the scan hit it: OctoMap updates the free set before the occupied one, but they
# are disjoint, so the order does not matter. The box is stored in 4 x 4 x 4 bricks (512 bytes): the voxels
# near one scan's rays share cache lines, which made the pass 4x faster than a row-major box.


@numba.njit(cache=True)
def _integrate(pts: np.ndarray, starts: np.ndarray, origins: np.ndarray, lo: np.ndarray, dims: np.ndarray,
               res: float, factor: float, max_range: float, hit: np.float32, miss: np.float32,
               cmin: np.float32, cmax: np.float32, mark: np.ndarray, log_odds: np.ndarray) -> bool:
    """``insertPointCloud`` of every scan in order into the dense box; False if a voxel fell outside it.

    The ray is OctoMap's ``computeRayKeys(origin, end)``: a miss for the voxels from the origin's up to, not
    including, the end's, with the same arithmetic (float32 vectors, float64 tMax / tDelta). One function
    with scalar box bounds: split into calls, the pass ran 4x slower."""
    mr = np.float32(max_range)
    top = 2 * _TREE_MAX_VAL
    lx, ly, lz = lo[0], lo[1], lo[2]
    nx, ny, nz = dims[0], dims[1], dims[2]
    bny, bnz = ny >> 2, nz >> 2
    half = np.float64(np.float32(res * 0.5))  # (float)(step * resolution * 0.5), step = +-1
    for scan in range(len(starts) - 1):
        ox, oy, oz = origins[scan, 0], origins[scan, 1], origins[scan, 2]
        hit_mark, free_mark = 2 * scan + 1, 2 * scan
        for i in range(starts[scan], starts[scan + 1]):  # the occupied ends first: they win over free
            px, py, pz = pts[i, 0], pts[i, 1], pts[i, 2]
            dx, dy, dz = px - ox, py - oy, pz - oz
            if max_range >= 0.0 and math.sqrt(np.float64(dx * dx + dy * dy + dz * dz)) > max_range:
                continue
            kx = np.int64(math.floor(factor * np.float64(px))) + _TREE_MAX_VAL
            ky = np.int64(math.floor(factor * np.float64(py))) + _TREE_MAX_VAL
            kz = np.int64(math.floor(factor * np.float64(pz))) + _TREE_MAX_VAL
            if not (0 <= kx < top and 0 <= ky < top and 0 <= kz < top):
                continue
            x, y, z = kx - lx, ky - ly, kz - lz
            if x < 0 or y < 0 or z < 0 or x >= nx or y >= ny or z >= nz:
                return False
            idx = ((((x >> 2) * bny + (y >> 2)) * bnz + (z >> 2)) << 6) | ((x & 3) << 4) | ((y & 3) << 2) | (z & 3)
            if mark[idx] != hit_mark:
                mark[idx] = hit_mark
                value = log_odds[idx] + hit
                log_odds[idx] = cmax if value > cmax else (cmin if value < cmin else value)  # noqa: FURB136
        kox = np.int64(math.floor(factor * np.float64(ox))) + _TREE_MAX_VAL
        koy = np.int64(math.floor(factor * np.float64(oy))) + _TREE_MAX_VAL
        koz = np.int64(math.floor(factor * np.float64(oz))) + _TREE_MAX_VAL
        if not (0 <= kox < top and 0 <= koy < top and 0 <= koz < top):
            continue  # OctoMap: out of its range, no ray
        for i in range(starts[scan], starts[scan + 1]):
            px, py, pz = pts[i, 0], pts[i, 1], pts[i, 2]
            dx, dy, dz = px - ox, py - oy, pz - oz
            dist = math.sqrt(np.float64(dx * dx + dy * dy + dz * dz))
            if max_range < 0.0 or dist <= max_range:
                ex, ey, ez = px, py, pz
            else:  # cut at max range, free space only (Vector3::normalized divides by the float length)
                f = np.float32(dist)
                ex, ey, ez = ox + (dx / f) * mr, oy + (dy / f) * mr, oz + (dz / f) * mr
            kex = np.int64(math.floor(factor * np.float64(ex))) + _TREE_MAX_VAL
            key = np.int64(math.floor(factor * np.float64(ey))) + _TREE_MAX_VAL
            kez = np.int64(math.floor(factor * np.float64(ez))) + _TREE_MAX_VAL
            if not (0 <= kex < top and 0 <= key < top and 0 <= kez < top):
                continue
            if kox == kex and koy == key and koz == kez:
                continue  # the same cell: no free voxel at all
            dx, dy, dz = ex - ox, ey - oy, ez - oz  # float32
            length = np.float32(math.sqrt(np.float64(dx * dx + dy * dy + dz * dz)))
            dx, dy, dz = dx / length, dy / length, dz / length
            sx = 1 if dx > 0.0 else (-1 if dx < 0.0 else 0)
            sy = 1 if dy > 0.0 else (-1 if dy < 0.0 else 0)
            sz = 1 if dz > 0.0 else (-1 if dz < 0.0 else 0)
            tx = ty = tz = _DBL_MAX
            tdx = tdy = tdz = _DBL_MAX
            if sx != 0:
                tx = ((np.float64(kox - _TREE_MAX_VAL) + 0.5) * res + sx * half - np.float64(ox)) / np.float64(dx)
                tdx = res / abs(np.float64(dx))
            if sy != 0:
                ty = ((np.float64(koy - _TREE_MAX_VAL) + 0.5) * res + sy * half - np.float64(oy)) / np.float64(dy)
                tdy = res / abs(np.float64(dy))
            if sz != 0:
                tz = ((np.float64(koz - _TREE_MAX_VAL) + 0.5) * res + sz * half - np.float64(oz)) / np.float64(dz)
                tdz = res / abs(np.float64(dz))
            flen = np.float64(length)
            kx, ky, kz = kox, koy, koz
            while True:  # the origin's voxel first, then one step per voxel border crossed
                x, y, z = kx - lx, ky - ly, kz - lz
                if x < 0 or y < 0 or z < 0 or x >= nx or y >= ny or z >= nz:
                    return False
                idx = ((((x >> 2) * bny + (y >> 2)) * bnz + (z >> 2)) << 6) | ((x & 3) << 4) | ((y & 3) << 2) | (z & 3)
                if mark[idx] < free_mark:  # not hit by this scan, not freed by it yet
                    mark[idx] = free_mark
                    value = log_odds[idx] + miss
                    log_odds[idx] = cmin if value < cmin else value  # noqa: FURB136 (a miss never passes cmax)
                if tx < ty:
                    if tx < tz:
                        kx += sx
                        tx += tdx
                    else:
                        kz += sz
                        tz += tdz
                elif ty < tz:
                    ky += sy
                    ty += tdy
                else:
                    kz += sz
                    tz += tdz
                if kx == kex and ky == key and kz == kez:
                    break
                if min(tx, ty, tz) > flen:
                    break  # rounding stepped past the end voxel: OctoMap stops here
    return True


# ------------------------------------------------------------------------ the maximum-likelihood tree


def _spread(v: np.ndarray) -> np.ndarray:
    """16-bit integers -> their bits spread to every third position (Morton interleaving), uint64."""
    x = v.astype(np.uint64) & np.uint64(0xFFFF)
    x = (x | (x << np.uint64(16))) & np.uint64(0x0000FF0000FF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x00F00F00F00F)
    x = (x | (x << np.uint64(4))) & np.uint64(0x0C30C30C30C3)
    x = (x | (x << np.uint64(2))) & np.uint64(0x249249249249)
    return x


def _max_likelihood_tree(kx: np.ndarray, ky: np.ndarray, kz: np.ndarray, state: np.ndarray,
                         resolution_m: float) -> MaxLikelihoodMap:
    """Known voxels (keys, FREE/OCCUPIED) -> the pruned maximum-likelihood tree as ``.bt`` bytes and leaves.

    Bottom up, level by level: 8 children that are all leaves of one state collapse into their parent
    (OctoMap's ``prune`` after ``toMaxLikelihood``); any other parent is an inner node that writes its
    children's 2-bit codes. OctoMap's child index is x | y << 1 | z << 2, so Morton order (z, y, x bits)
    sorts the children; the pre-order of the write is the sort by (Morton code of the node's first voxel,
    depth)."""
    code = _spread(kx) | (_spread(ky) << np.uint64(1)) | (_spread(kz) << np.uint64(2))
    order = np.argsort(code, kind="stable")
    code, kind = code[order], state[order].astype(np.int64)
    inner_codes, inner_depths, inner_words = [], [], []
    leaf_codes, leaf_depths, leaf_kinds = [], [], []
    n_nodes = 1  # the root
    for depth in range(_TREE_DEPTH, 0, -1):  # children at ``depth``, parents at depth - 1
        parent = code >> np.uint64(3)
        child = (code & np.uint64(7)).astype(np.int64)
        first = np.flatnonzero(np.r_[True, parent[1:] != parent[:-1]])
        count = np.diff(np.r_[first, len(parent)])
        k_min = np.minimum.reduceat(kind, first)
        k_max = np.maximum.reduceat(kind, first)
        collapse = (count == 8) & (k_min == k_max) & (k_min != _INNER)
        word = np.add.reduceat(kind << (2 * child), first)
        # the children of inner parents are the tree's nodes at this depth
        member_inner = np.repeat(~collapse, count)
        n_nodes += int(member_inner.sum())
        is_leaf = member_inner & (kind != _INNER)
        leaf_codes.append(code[is_leaf])
        leaf_depths.append(np.full(int(is_leaf.sum()), depth))
        leaf_kinds.append(kind[is_leaf])
        inner_codes.append(parent[first][~collapse])
        inner_depths.append(np.full(int((~collapse).sum()), depth - 1))
        inner_words.append(word[~collapse])
        code = parent[first]
        kind = np.where(collapse, k_min, _INNER)
    codes = np.concatenate(inner_codes)
    depths = np.concatenate(inner_depths)
    words = np.concatenate(inner_words)
    aligned = codes << (np.uint64(3) * (np.uint64(_TREE_DEPTH) - depths.astype(np.uint64)))
    pre_order = np.lexsort((depths, aligned))
    data = words[pre_order].astype("<u2").tobytes()  # children 1-4 first, then 5-8
    bt = _HEADER.format(size=n_nodes, res=resolution_m).encode() + data
    centres, sizes, occupied = _leaf_geometry(np.concatenate(leaf_codes), np.concatenate(leaf_depths),
                                              np.concatenate(leaf_kinds), resolution_m)
    return MaxLikelihoodMap(bt, centres, sizes, occupied, n_nodes)


def _compact(x: np.ndarray) -> np.ndarray:
    """Inverse of ``_spread``: every third bit -> a 16-bit integer."""
    x = x & np.uint64(0x249249249249)
    x = (x | (x >> np.uint64(2))) & np.uint64(0x0C30C30C30C3)
    x = (x | (x >> np.uint64(4))) & np.uint64(0x00F00F00F00F)
    x = (x | (x >> np.uint64(8))) & np.uint64(0x0000FF0000FF)
    x = (x | (x >> np.uint64(16))) & np.uint64(0xFFFF)
    return x.astype(np.int64)


def _leaf_geometry(codes: np.ndarray, depths: np.ndarray, kinds: np.ndarray, resolution_m: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leaves (Morton code at their depth, depth, kind) -> centres, edge lengths, occupied (OctoMap's
    ``keyToCoord(key, depth)`` and ``getNodeSize(depth)``)."""
    shift = (_TREE_DEPTH - depths).astype(np.int64)
    keys = np.stack([_compact(codes >> np.uint64(a)) for a in range(3)], axis=1) << shift[:, None]
    sizes = resolution_m * (2.0 ** shift)
    centres = (keys - _TREE_MAX_VAL) * resolution_m + sizes[:, None] / 2.0
    return centres, sizes, kinds == _OCCUPIED
