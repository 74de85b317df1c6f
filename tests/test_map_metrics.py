"""Map metrics: image similarity (eqs. 17-18), completeness, comparison with the ground-truth grid."""

from __future__ import annotations

import numpy as np
import pytest

from skyscout.errors import InputError
from skyscout.metrics.maps import (
    align_grid,
    compare_with_ground_truth,
    completeness,
    ground_truth_grid,
    map_similarity,
)
from skyscout.sim.groundtruth import (
    observable_surface_voxels,
    occupancy_grid,
    surface_voxels,
)
from skyscout.sim.scene import load_scene
from skyscout.slam.mapping import CellState, OccupancyGrid2D, OccupancyMap3D

U, F, O = -1, 0, 100  # noqa: E741 - one letter each, so the grid literals below read as pictures


def grid(rows: list[list[int]], res: float = 0.05, origin: tuple[float, float] = (0.0, 0.0)) -> OccupancyGrid2D:
    return OccupancyGrid2D(np.array(rows, np.int8), origin, res)


def brute_force_similarity(a: np.ndarray, b: np.ndarray) -> float:
    """Eqs. 17-18 by the quadratic definition (only for tiny grids; same empty-class convention)."""
    penalty = a.shape[0] + a.shape[1]
    total = 0.0
    for v in (U, F, O):
        for src, dst in ((a, b), (b, a)):
            p, q = np.argwhere(src == v), np.argwhere(dst == v)
            if len(p) == 0:
                continue
            if len(q) == 0:
                total += penalty
                continue
            total += np.abs(p[:, None, :] - q[None, :, :]).sum(-1).min(1).mean()
    return total


# ----------------------------------------------------------------------------------------- similarity


def test_identical_maps_score_zero():
    rng = np.random.default_rng(1)
    a = OccupancyGrid2D(rng.choice(np.array([U, F, O], np.int8), size=(40, 30)), (1.0, 2.0), 0.05)
    s = map_similarity(a, a)
    assert s.cells == 0.0 and s.metres == 0.0 and s.absent == ()


def test_hand_made_pair():
    a = grid([[F, F, F], [F, O, F], [F, F, F]])
    b = grid([[F, F, F], [F, F, F], [F, F, O]])
    # unknown: absent from both -> 0.
    # free: A's 8 free cells -> B: only A(2,2) is not free in B, nearest B-free (1,2) at L1 1 -> 1/8;
    #       B's 8 free cells -> A: only B(1,1) is not free in A, nearest A-free at 1 -> 1/8.
    # occupied: A(1,1) -> B(2,2): |1| + |1| = 2; B(2,2) -> A(1,1): 2.
    # psi = 1/8 + 1/8 + 2 + 2 = 4.25 cells = 4.25 * 0.05 m = 0.2125 m.
    s = map_similarity(a, b)
    assert s.cells == pytest.approx(4.25)
    assert s.metres == pytest.approx(0.2125)
    assert s.terms["free"] == pytest.approx((0.125, 0.125)) and s.terms["occupied"] == pytest.approx((2.0, 2.0))
    assert s.terms["unknown"] == (0.0, 0.0) and s.absent == ()
    assert map_similarity(b, a).cells == pytest.approx(s.cells)


def test_class_missing_from_one_map_costs_the_grid_size():
    a = grid([[F, F, F], [F, F, F]])
    b = grid([[F, F, F], [F, F, O]])
    # occupied: none in A -> d(A,B) = 0; B has one and A none -> H + W = 2 + 3 = 5.
    # free: A's 6 free cells -> B: A(1,2) is occupied in B, nearest free at 1 -> 1/6; B -> A: 0.
    s = map_similarity(a, b)
    assert s.cells == pytest.approx(5 + 1 / 6)
    assert s.absent == ("occupied:A",)
    assert map_similarity(b, a).cells == pytest.approx(s.cells)


def test_distance_transform_matches_the_definition():
    rng = np.random.default_rng(7)
    for _ in range(20):
        shape = tuple(rng.integers(1, 9, size=2))
        a = rng.choice(np.array([U, F, O], np.int8), size=shape, p=[0.3, 0.5, 0.2])
        b = rng.choice(np.array([U, F, O], np.int8), size=shape, p=[0.2, 0.4, 0.4])
        got = map_similarity(a, b)
        assert got.cells == pytest.approx(brute_force_similarity(a, b))
        assert np.isnan(got.metres)
        assert map_similarity(a, b, resolution_m=0.1).metres == pytest.approx(0.1 * got.cells)


def test_similarity_refuses_mismatched_grids():
    a = grid([[F, O], [F, F]])
    with pytest.raises(InputError):
        map_similarity(a, grid([[F, O, F], [F, F, F]]))
    with pytest.raises(InputError):
        map_similarity(a, grid([[F, O], [F, F]], res=0.1))
    with pytest.raises(InputError):
        map_similarity(a, grid([[F, O], [F, F]], origin=(0.05, 0.0)))
    with pytest.raises(InputError):
        map_similarity(np.array([[0, 3]]), np.array([[0, 0]]))


# ------------------------------------------------------------------------------- ground-truth grids


def test_ground_truth_grid_against_itself_and_align():
    scene = load_scene("room")
    gt = occupancy_grid(scene, 1.25, 0.05)
    truth = ground_truth_grid(gt)
    assert truth.counts()["occupied"] == gt.occupied.sum() and truth.counts()["free"] == gt.inside.sum()
    c = compare_with_ground_truth(truth, gt)
    assert c.similarity.cells == 0.0
    assert c.occupied_recall == 1.0 and c.free_recall == 1.0 and c.false_occupied == 0.0
    # a crop 10 cells in from the lower-left corner is re-indexed, the rest padded unknown
    crop = OccupancyGrid2D(truth.data[10:60, 20:90], (gt.origin_xy_m[0] + 1.0, gt.origin_xy_m[1] + 0.5), 0.05)
    back = align_grid(crop, gt)
    assert back.shape == truth.shape
    np.testing.assert_array_equal(back.data[10:60, 20:90], truth.data[10:60, 20:90])
    assert (back.data[:10] == CellState.UNKNOWN).all() and (back.data[:, 90:] == CellState.UNKNOWN).all()
    partial = compare_with_ground_truth(crop, gt)
    assert 0 < partial.known_interior < 1 and partial.similarity.cells > 0
    with pytest.raises(InputError):
        align_grid(OccupancyGrid2D(crop.data, (0.01, 0.0), 0.05), gt)
    with pytest.raises(InputError):
        align_grid(OccupancyGrid2D(crop.data, (0.0, 0.0), 0.1), gt)


# ------------------------------------------------------------------------------------- completeness


def test_completeness_of_ground_truth_map_and_missing_wall():
    scene = load_scene("room")
    truth = surface_voxels(scene, 0.05)
    m = OccupancyMap3D()
    m.insert_occupied(truth)
    full = completeness(m, truth, 0.05)
    assert full.ratio == 1.0 and full.n_truth == len(truth) and full.complete()
    # also with a tolerance just over the half-voxel lattice offset
    assert completeness(m, truth, 0.05, tolerance_m=0.026).ratio == 1.0
    # drop the north wall (y > 7.5, the interior ends at 7.5): completeness falls below 95 %
    kept = truth[truth[:, 1] < 7.45]
    part = completeness(kept, truth, 0.05)
    lost = (truth[:, 1] >= 7.5 + 0.05).sum() / len(truth)
    assert part.ratio < 1.0 - lost + 1e-9 and not part.complete()
    assert completeness(np.zeros((0, 3)), truth, 0.05).ratio == 0.0


def test_completeness_counts_a_map_one_voxel_off_despite_float32_centres():
    """OctoMap's centres are float32 (7.4749999): a wall mapped one voxel off is within the one-voxel
    tolerance on either side; two voxels off is not."""
    truth = observable_surface_voxels(load_scene("room"), 0.5, 1.5, 0.05)
    for dy, expected in ((-0.05, 1.0), (0.05, 1.0), (-0.10, 0.05)):  # 5 %: the side walls' own ends
        m = OccupancyMap3D()
        m.insert_occupied(truth[truth[:, 1] > 7.4] + [0.0, dy, 0.0])  # the north wall only, shifted in y
        north = truth[truth[:, 1] > 7.4]
        assert m.occupied_centres().dtype == np.float64 and len(north) > 1000
        r = completeness(m, north, 0.05)
        assert r.ratio == pytest.approx(expected, abs=0.02), (dy, r)


def test_completeness_bad_input():
    truth = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    pts = np.array([[0.02, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    r = completeness(pts, truth, 0.05)
    assert r.n_covered == 1 and r.ratio == 0.5 and r.percent == 50.0
    with pytest.raises(InputError):
        completeness(np.zeros((3, 2)), truth, 0.05)
    with pytest.raises(InputError):
        completeness(pts, np.zeros((0, 3)), 0.05)
    with pytest.raises(InputError):
        completeness(pts, truth, 0.0)
