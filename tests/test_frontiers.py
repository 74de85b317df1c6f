"""Wavefront Frontier Detector (§4.4): hand-made grids with hand-written frontiers, marks and counters."""

from __future__ import annotations

import numpy as np
import pydantic
import pytest

from skyscout.errors import InputError
from skyscout.explore import ExploreConfig, detect_frontiers, frontier_mask
from skyscout.explore import frontiers as fr
from skyscout.slam.mapping import CellState, OccupancyGrid2D

METHODS = ("wfd", "vectorised")
CFG = ExploreConfig(min_frontier_size_m=0.0, start_search_radius_m=0.0)
_SYMBOL = {"?": CellState.UNKNOWN, ".": CellState.FREE, "#": CellState.OCCUPIED}


def grid_from(text: str, res: float = 1.0) -> OccupancyGrid2D:
    """Rows as written top to bottom are rows 0, 1, ... (y grows downwards on the page); one cell per symbol."""
    lines = [line.split() for line in text.strip().splitlines()]
    data = np.array([[_SYMBOL[s] for s in line] for line in lines], dtype=np.int8)
    return OccupancyGrid2D(data, (0.0, 0.0), res)


def centre(rc: tuple[int, int], res: float = 1.0) -> tuple[float, float]:
    """World (x, y) of cell (row, col) for an origin at (0, 0)."""
    return ((rc[1] + 0.5) * res, (rc[0] + 0.5) * res)


def cell_sets(result: fr.FrontierResult) -> list[list[tuple[int, int]]]:
    return [[(int(r), int(c)) for r, c in f.cells] for f in result.frontiers]


ROOM = """
? ? ? ? ? ? ? ? ?
? # # . # # # # ?
? # . . . . . # ?
? # . . . . . . ?
? # . . . . . # ?
? # # # # # # # ?
? ? ? ? . ? ? ? ?
"""  # two openings (top, right); (6, 4) is free and next to unknown but cut off by the wall

CORRIDOR = """
# # # # # # # # # #
# . . # # # # . . #
# . . . . . . . . ?
# . . # ? ? # . . #
# # # # # # # # # #
"""  # the right room is reachable only through the corridor, whose cells are all frontier cells

DIAGONAL = """
# # # # #
# . . # ?
# . # . ?
# # # # #
"""  # (2, 3) touches the robot's free space only diagonally, across a one-cell diagonal wall


@pytest.mark.parametrize("method", METHODS)
def test_room_with_two_openings(method: str) -> None:
    g = grid_from(ROOM)
    res = detect_frontiers(g, centre((3, 3)), CFG, method=method)
    assert cell_sets(res) == [[(1, 3)], [(3, 7)]]  # not (6, 4): not connected to the robot
    assert res.reachable_cells == 1 + 5 + 6 + 5
    assert res.robot_cell == res.start_cell == (3, 3) and not res.start_snapped
    f = res.frontiers[1]
    assert f.size == 1 and f.centroid_xy_m == (7.5, 3.5) and f.nearest_cell == (3, 7)


@pytest.mark.parametrize("method", METHODS)
def test_frontier_behind_a_frontier_corridor(method: str) -> None:
    g = grid_from(CORRIDOR)
    res = detect_frontiers(g, centre((2, 1)), CFG, method=method)
    assert cell_sets(res) == [[(1, 8), (2, 8), (3, 8)], [(2, 3), (2, 4), (2, 5), (2, 6)]]
    corridor = res.frontiers[1]
    assert corridor.size == 4
    assert corridor.centroid_xy_m == pytest.approx((5.0, 2.5))
    assert corridor.centroid_cell == (2, 4)  # (2, 4) and (2, 5) tie at 0.5 m: lowest raster index
    assert corridor.centroid_cell_xy_m == (4.5, 2.5)
    assert corridor.nearest_cell == (2, 3) and corridor.nearest_xy_m == (3.5, 2.5)
    assert res.reachable_cells == 6 + 4 + 6


@pytest.mark.parametrize("method", METHODS)
def test_connectivity_four_does_not_cross_diagonal_walls(method: str) -> None:
    g = grid_from(DIAGONAL)
    four = detect_frontiers(g, centre((1, 1)), CFG, method=method)
    assert cell_sets(four) == [] and four.reachable_cells == 3
    eight = detect_frontiers(g, centre((1, 1)), CFG.model_copy(update={"connectivity": 8}), method=method)
    assert cell_sets(eight) == [[(2, 3)]] and eight.reachable_cells == 4


@pytest.mark.parametrize("method", METHODS)
def test_min_size_drops_small_frontiers(method: str) -> None:
    g = grid_from(CORRIDOR, res=0.5)
    cfg = CFG.model_copy(update={"min_frontier_size_m": 1.6})  # 4 cells of 0.5 m: keeps the corridor only
    res = detect_frontiers(g, centre((2, 1), 0.5), cfg, method=method)
    assert cell_sets(res) == [[(2, 3), (2, 4), (2, 5), (2, 6)]] and res.dropped == 1


def test_wfd_marks_and_counters_on_hand_grid() -> None:
    g = grid_from(CORRIDOR)
    res = detect_frontiers(g, centre((2, 1)), CFG, method="wfd")
    marks, outer, inner = res.marks, res.map_dequeues, res.frontier_dequeues
    assert marks is not None and outer is not None and inner is not None
    free = g.data == CellState.FREE
    # the outer BFS dequeued every free cell exactly once and nothing else
    assert np.array_equal(outer, free.astype(np.uint8))
    assert np.all((marks & fr.MAP_CLOSE).astype(bool) == free)
    # inner BFS: each cell at most once; every frontier cell was closed by it
    assert inner.max() == 1
    frontier_cells = np.zeros_like(free)
    for f in res.frontiers:
        frontier_cells[f.cells[:, 0], f.cells[:, 1]] = True
    assert np.all(marks[frontier_cells] & fr.FRONTIER_CLOSE)
    assert np.all(inner[frontier_cells] == 1)
    # the inner BFS also tests the 4-neighbours of frontier cells once each (unknown (3, 4), free (2, 7)
    # beyond the corridor), but not cells the outer BFS had closed already (Map-Close-List: (2, 2))
    assert inner[3, 4] == 1 and inner[2, 7] == 1 and outer[2, 7] == 1
    assert inner[2, 2] == 0 and inner[0, 0] == 0


def random_grid(rng: np.random.Generator, shape: tuple[int, int] = (90, 110)) -> OccupancyGrid2D:
    """A blobby map: free discs carved out of unknown, scattered walls, speckle holes."""
    h, w = shape
    data = np.full(shape, CellState.UNKNOWN, np.int8)
    yy, xx = np.mgrid[0:h, 0:w]
    for _ in range(12):
        cy, cx, rad = rng.integers(0, h), rng.integers(0, w), rng.integers(5, 25)
        data[(yy - cy) ** 2 + (xx - cx) ** 2 <= rad * rad] = CellState.FREE
    data[rng.random(shape) < 0.08] = CellState.OCCUPIED
    data[rng.random(shape) < 0.03] = CellState.UNKNOWN
    data[h // 2 - 3:h // 2 + 3, w // 2 - 3:w // 2 + 3] = CellState.FREE
    return OccupancyGrid2D(data, (-2.0, 1.0), 0.05)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("connectivity", (4, 8))
def test_methods_agree_and_no_cell_scanned_twice(seed: int, connectivity: int) -> None:
    g = random_grid(np.random.default_rng(seed))
    robot = (-2.0 + 55 * 0.05 + 0.01, 1.0 + 45 * 0.05 + 0.01)
    cfg = ExploreConfig(connectivity=connectivity, min_frontier_size_m=0.1)
    a = detect_frontiers(g, robot, cfg, method="wfd")
    b = detect_frontiers(g, robot, cfg, method="vectorised")
    assert len(a.frontiers) == len(b.frontiers) > 3
    assert a.reachable_cells == b.reachable_cells and a.dropped == b.dropped
    for p, q in zip(a.frontiers, b.frontiers, strict=True):
        assert np.array_equal(p.cells, q.cells)
        assert (p.size, p.centroid_xy_m, p.centroid_cell, p.nearest_cell, p.nearest_xy_m) == (
            q.size, q.centroid_xy_m, q.centroid_cell, q.nearest_cell, q.nearest_xy_m)
    assert a.map_dequeues is not None and a.frontier_dequeues is not None
    assert a.map_dequeues.max() == 1 and a.frontier_dequeues.max() == 1
    assert int(a.map_dequeues.sum()) == a.reachable_cells
    # every reported cell is a frontier cell by definition
    mask = frontier_mask(g.data)
    for f in a.frontiers:
        assert mask[f.cells[:, 0], f.cells[:, 1]].all()


def test_numba_and_pure_python_kernels_agree() -> None:
    g = random_grid(np.random.default_rng(7), (40, 50))
    data = np.ascontiguousarray(g.data)
    assert data[20, 25] == CellState.FREE
    out_jit = fr._run_wfd(fr._wfd_kernel(), data, 20, 25, 4)
    out_py = fr._run_wfd(fr._wfd_python, data, 20, 25, 4)
    assert len(out_jit[0]) > 20
    for x, y in zip(out_jit, out_py, strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y))


def test_frontier_mask_definition() -> None:
    g = grid_from(ROOM)
    expected = np.zeros(g.shape, bool)
    for rc in [(1, 3), (3, 7), (6, 4)]:
        expected[rc] = True
    assert np.array_equal(frontier_mask(g.data), expected)
    # outside the grid is not unknown: a free grid has no frontier
    assert not frontier_mask(np.zeros((3, 3), np.int8)).any()


@pytest.mark.parametrize("method", METHODS)
def test_robot_on_non_free_cell(method: str) -> None:
    g = grid_from(ROOM)
    on_wall = centre((1, 2))  # an occupied cell; the nearest free cells are (1, 3) and (2, 2) at 1 m
    with pytest.raises(InputError, match="OCCUPIED cell"):
        detect_frontiers(g, on_wall, CFG, method=method)
    snapped = detect_frontiers(g, on_wall, CFG.model_copy(update={"start_search_radius_m": 1.0}), method=method)
    assert snapped.start_snapped and snapped.robot_cell == (1, 2)
    assert snapped.start_cell == (1, 3)  # tie between (1, 3) and (2, 2): lowest raster index
    assert cell_sets(snapped) == [[(1, 3)], [(3, 7)]]
    with pytest.raises(InputError, match="UNKNOWN cell"):
        detect_frontiers(g, centre((0, 0)), CFG.model_copy(update={"start_search_radius_m": 0.5}), method=method)
    with pytest.raises(InputError, match="outside the grid"):
        detect_frontiers(g, (-0.5, 3.0), CFG, method=method)


def test_bad_inputs() -> None:
    g = grid_from(ROOM)
    ok = centre((3, 3))
    with pytest.raises(InputError):
        detect_frontiers(g.data, ok, CFG)  # type: ignore[arg-type]
    for bad in [(np.nan, 1.0), (1.0,), (1.0, 2.0, 3.0, 4.0), "xy", None]:
        with pytest.raises(InputError):
            detect_frontiers(g, bad, CFG)
    with pytest.raises(InputError):
        detect_frontiers(g, ok, CFG, method="dijkstra")
    bad_values = grid_from(ROOM)
    bad_values.data[0, 0] = 50
    with pytest.raises(InputError, match="only -1"):
        detect_frontiers(bad_values, ok, CFG)
    bad_dtype = grid_from(ROOM)
    object.__setattr__(bad_dtype, "data", bad_dtype.data.astype(np.float64))
    with pytest.raises(InputError, match="int8"):
        detect_frontiers(bad_dtype, ok, CFG)
    bad_shape = grid_from(ROOM)
    object.__setattr__(bad_shape, "data", bad_shape.data.ravel())
    with pytest.raises(InputError, match="2-D"):
        detect_frontiers(bad_shape, ok, CFG)
    with pytest.raises(pydantic.ValidationError):
        ExploreConfig(connectivity=6)  # type: ignore[arg-type]
    with pytest.raises(pydantic.ValidationError):
        ExploreConfig(min_frontier_size_m=-1.0)


def test_detector_block_keeps_last_result() -> None:
    det = fr.FrontierDetector(CFG)
    res = det.update(grid_from(ROOM), centre((3, 3)))
    assert det.last is res and len(res.frontiers) == 2
    assert fr.wfd_backend() in ("numba", "python")


def test_the_detector_block_says_no_free_cell_as_a_value_and_keeps_its_last_result() -> None:
    det = fr.FrontierDetector(CFG)
    g = grid_from(ROOM)
    res = det.update(g, centre((3, 3)))
    outside = det.update(g, (-5.0, -5.0))
    assert isinstance(outside, fr.NoFreeCell) and "outside the grid" in outside.reason
    assert det.last is res  # a look from nowhere does not forget the last detection
    with pytest.raises(InputError):  # malformed input is still an error, not an expected outcome
        det.update(g, (np.nan, 1.0))
