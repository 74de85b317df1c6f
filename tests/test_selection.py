"""Frontier selection (§4.4): clockwise quadrants, at most once, nearest to the last goal >= 1 m, reachability."""

from __future__ import annotations

import math

import numpy as np
import pytest

from skyscout.errors import InputError
from skyscout.explore import (
    ExploreConfig,
    Frontier,
    FrontierSelector,
    Outcome,
    detect_frontiers,
    quadrant_of,
)
from skyscout.slam.mapping import CellState, OccupancyGrid2D


def frontier(x: float, y: float, size: int = 5) -> Frontier:
    """A hand-made frontier whose centroid, centroid cell and nearest cell are all at (x, y)."""
    cells = np.zeros((size, 2), np.int64)
    cells.setflags(write=False)
    return Frontier(cells=cells, size=size, centroid_xy_m=(x, y), centroid_cell=(0, 0), centroid_cell_xy_m=(x, y),
                    nearest_cell=(0, 0), nearest_xy_m=(x, y))


def test_quadrant_numbering() -> None:
    home = (0.0, 0.0)
    pts = [(1, 0), (0, -1), (-1, 0), (0, 1), (1, 1), (1, -1), (-1, -1), (-1, 1), (1, 0.99), (1, -1.01)]
    assert quadrant_of(pts, home).tolist() == [0, 1, 2, 3, 0, 1, 2, 3, 0, 1]
    # facing north (yaw 90 deg): ahead is +y, right (clockwise) is +x
    assert quadrant_of([(0, 1), (1, 0), (0, -1), (-1, 0)], home, math.pi / 2).tolist() == [0, 1, 2, 3]
    # around a take-off point that is not the origin
    assert quadrant_of([(6, 5), (5, 4)], (5.0, 5.0)).tolist() == [0, 1]


def test_three_criteria_in_order() -> None:
    sel = FrontierSelector((0.0, 0.0), 0.0, ExploreConfig())
    A, A2 = frontier(2.0, 0.0), frontier(2.3, 0.4)  # A2 is within 1 m of A: counts as chosen once A is
    B, N = frontier(3.0, 1.0), frontier(0.5, 0.1)  # N is 0.51 m from the start position
    C = frontier(0.5, -2.0)  # quadrant 1
    D = frontier(-3.0, 0.5)  # quadrant 2
    E = frontier(1.2, 1.3)  # quadrant 3, nearer to C (3.4 m) than D is (4.3 m)
    fs = [E, D, C, N, B, A2, A]
    expected = [(A, 0), (B, 0), (N, 0), (C, 1), (D, 2), (E, 3)]
    for want, q in expected:
        got = sel.select(fs, (0.0, 0.0))
        assert got is not None and got.frontier is want and got.quadrant == q, got and got.reason
        assert got.distance_from_last_goal_m >= 1.0
        assert sel.outcome is Outcome.SELECTED and not sel.complete
    # call 1: A (2.0 m) before A2 (2.33 m) and not N (0.51 m < 1 m); call 2: B is 1.41 m from A, N 1.5 m
    assert sel.history[1].distance_from_last_goal_m == pytest.approx(math.hypot(1.0, 1.0))
    assert sel.select(fs, (0.0, 0.0)) is None
    assert sel.complete and sel.outcome is Outcome.COMPLETE and "7 chosen" in sel.reason
    assert A2 not in [s.frontier for s in sel.history]
    assert sel.select([], (0.0, 0.0)) is None and sel.complete


def test_stays_in_quadrant_until_it_is_empty() -> None:
    sel = FrontierSelector((0.0, 0.0))
    q1a, q1b = frontier(0.2, -2.0), frontier(0.3, -5.0)
    assert sel.select([q1a], (0.0, 0.0)).frontier is q1a  # type: ignore[union-attr]
    assert sel.quadrant == 1  # quadrant 0 was empty: passed over
    q0 = frontier(1.5, 0.0)  # appears in quadrant 0, nearer the last goal than q1b
    got = sel.select([q0, q1a, q1b], (0.2, -2.0))
    assert got is not None and got.frontier is q1b and got.quadrant == 1
    # quadrant 1 is now exhausted: clockwise on through 2 and 3 (empty) back to 0
    got = sel.select([q0, q1a, q1b], (0.3, -5.0))
    assert got is not None and got.frontier is q0 and got.quadrant == 0


def test_unreachable_frontiers_are_skipped_and_marked() -> None:
    sel = FrontierSelector((0.0, 0.0))
    A, B, C = frontier(2.0, 0.0), frontier(4.0, 0.2), frontier(6.0, -0.3)
    asked: list[tuple[float, float]] = []

    def reachable(goal: np.ndarray) -> bool:
        asked.append((float(goal[0]), float(goal[1])))
        return not np.allclose(goal, (2.0, 0.0))

    got = sel.select([A, B, C], (0.0, 0.0), reachable)
    assert got is not None and got.frontier is B
    assert asked == [(2.0, 0.0), (4.0, 0.2)] and sel.unreachable_goals == [(2.0, 0.0)]
    # A is never asked about again; a new frontier close to A's goal is skipped too
    A_again = frontier(2.2, 0.1)
    got = sel.select([A, A_again, B, C], (4.0, 0.2), reachable)
    assert got is not None and got.frontier is C and asked[2:] == [(6.0, -0.3)]
    assert sel.select([A, A_again, B, C], (6.0, -0.3), reachable) is None
    assert sel.complete and "2 unreachable" in sel.reason


def test_a_failed_goal_is_retried_after_the_fresh_ones_up_to_max_attempts() -> None:
    sel = FrontierSelector((0.0, 0.0), config=ExploreConfig(max_attempts=2))
    A, B, C = frontier(2.0, 0.0), frontier(4.0, 0.2), frontier(6.0, -0.3)
    assert sel.select([A, B, C], (0.0, 0.0)).frontier is A  # type: ignore[union-attr]
    sel.mark_failed((2.0, 0.0))  # e.g. timed out: not a visit, not counted as chosen
    assert sel.chosen_centroids == [] and sel.attempts_failed((2.1, 0.0)) == 1
    # the fresh frontiers come first even though A is nearer ...
    assert sel.select([A, B, C], (0.5, 0.0)).frontier is B  # type: ignore[union-attr]
    assert sel.select([A, B, C], (4.0, 0.2)).frontier is C  # type: ignore[union-attr]
    # ... then A once more (its second and last attempt)
    got = sel.select([A, B, C], (6.0, -0.3))
    assert got is not None and got.frontier is A and got.reason.startswith("retry after 1 failed attempt")
    sel.mark_failed((2.0, 0.0))
    assert sel.select([A, B, C], (3.0, 0.0)) is None
    assert sel.complete and "1 failed 2 times" in sel.reason and len(sel.failed_goals) == 2
    # the dissertation's rule (one attempt): a failed goal is never tried again
    once = FrontierSelector((0.0, 0.0), config=ExploreConfig(max_attempts=1))
    assert once.select([A], (0.0, 0.0)).frontier is A  # type: ignore[union-attr]
    once.mark_failed((2.0, 0.0))
    assert once.select([A], (0.0, 0.0)) is None and once.complete
    with pytest.raises(InputError):
        once.mark_failed((math.inf, 0.0))


def line_frontier(x: float, y0: float, y1: float, res: float = 0.05) -> Frontier:
    """A frontier of grid cells (origin 0, cell size ``res``) along x = const from y0 to y1, with its cells."""
    col = math.floor(x / res)
    rows = np.arange(math.floor(y0 / res), math.floor(y1 / res))
    cells = np.stack([rows, np.full(len(rows), col)], axis=1).astype(np.int64)
    cells.setflags(write=False)
    xy = (cells[:, ::-1] + 0.5) * res
    k = int(np.argmin(np.hypot(*(xy - xy.mean(axis=0)).T)))
    c_xy = (float(xy[k, 0]), float(xy[k, 1]))
    return Frontier(cells=cells, size=len(cells), centroid_xy_m=tuple(xy.mean(axis=0).tolist()),
                    centroid_cell=(int(cells[k, 0]), int(cells[k, 1])), centroid_cell_xy_m=c_xy,
                    nearest_cell=(int(cells[0, 0]), int(cells[0, 1])), nearest_xy_m=(float(xy[0, 0]), float(xy[0, 1])),
                    resolution_m=res)


def test_a_frontier_counts_as_chosen_only_while_it_is_made_of_the_same_cells() -> None:
    first = line_frontier(3.0, 2.0, 3.0)
    np.testing.assert_allclose(first.cells_xy_m()[0], (3.025, 2.025))
    same = line_frontier(3.0, 2.0, 3.1)  # still unobserved (grown by two cells): the same frontier
    pushed = line_frontier(3.5, 2.0, 3.0)  # the view pushed it 0.5 m on: a new frontier, centroid 0.5 m away
    for overlap, pushed_is_chosen in ((0.5, False), (0.0, True)):
        sel = FrontierSelector((0.0, 2.5), config=ExploreConfig(chosen_overlap=overlap))
        assert sel.select([first], (0.0, 2.5)).frontier is first  # type: ignore[union-attr]
        assert sel.is_chosen(same) and sel.is_chosen(first)
        assert sel.is_chosen(pushed) is pushed_is_chosen
    # hand-made records without cells fall back to the centroid distance
    sel = FrontierSelector((0.0, 2.5))
    sel.select([first], (0.0, 2.5))
    assert sel.is_chosen(frontier(3.4, 2.5))
    with pytest.raises(InputError):
        frontier(1.0, 1.0).cells_xy_m()


def test_an_unreachable_goal_point_falls_back_to_a_reachable_cell_of_the_same_frontier() -> None:
    door = line_frontier(3.0, 2.0, 3.0)  # centroid cell (3.025, 2.525); reachable only for y < 2.3
    asked: list[tuple[float, float]] = []

    def reachable(goal: np.ndarray) -> bool:
        asked.append((round(float(goal[0]), 3), round(float(goal[1]), 3)))
        return bool(goal[1] < 2.3)

    sel = FrontierSelector((0.0, 2.5))
    got = sel.select([door], (0.0, 2.5), reachable)
    assert got is not None and got.goal_xy_m[1] < 2.3 and sel.unreachable_goals == []
    assert asked[0] == (3.025, 2.525) and len(asked) <= 1 + ExploreConfig().alternative_goals
    ys = [y for _, y in asked]
    assert all(abs(a - b) >= 0.25 - 1e-9 for i, a in enumerate(ys) for b in ys[i + 1:])  # spread out
    # a fallback cell that failed max_attempts times is not offered again (a longer door: the fallback lies
    # 0.75 m from the centroid cell, so its failures do not count against the centroid goal itself)
    long_door = line_frontier(3.0, 2.0, 4.0)
    sel = FrontierSelector((0.0, 3.0))
    got = sel.select([long_door], (0.0, 3.0), reachable)
    assert got is not None and got.goal_xy_m[1] < 2.3
    for _ in range(ExploreConfig().max_attempts):
        sel.mark_failed(got.goal_xy_m)
    sel.last_goal_xy_m = None  # as the mission does when only near frontiers are left (criterion c)
    assert sel.select([long_door], (0.0, 3.0), reachable) is None and sel.complete
    assert sel.unreachable_goals == [long_door.centroid_cell_xy_m]  # no fallback left: refused for good
    # with no alternatives (or none reachable) the frontier is marked unreachable, as before
    for cfg, test in ((ExploreConfig(alternative_goals=0), reachable), (ExploreConfig(), lambda g: False)):
        sel = FrontierSelector((0.0, 2.5), config=cfg)
        assert sel.select([door], (0.0, 2.5), test) is None
        assert sel.complete and sel.unreachable_goals == [door.centroid_cell_xy_m]


def test_a_retry_goes_to_another_cell_of_the_frontier_away_from_the_failed_goal() -> None:
    wall = line_frontier(3.0, 1.0, 4.0)  # 3 m long; centroid cell (3.025, 2.525)
    sel = FrontierSelector((0.0, 2.5))
    first = sel.select([wall], (0.0, 2.5))
    assert first is not None and first.goal_xy_m == wall.centroid_cell_xy_m
    sel.mark_failed(first.goal_xy_m)  # e.g. three reactive stops in front of something there
    sel.last_goal_xy_m = None
    again = sel.select([wall], (0.0, 2.5))
    assert again is not None and "from another cell" in again.reason
    gap = abs(again.goal_xy_m[1] - first.goal_xy_m[1])
    assert ExploreConfig().unreachable_radius_m < gap < 0.6  # the nearest cell clear of the failed one
    # a short frontier has no such cell: the retry goes to the same goal
    short = line_frontier(3.0, 2.3, 2.7)
    sel = FrontierSelector((0.0, 2.5))
    g = sel.select([short], (0.0, 2.5)).goal_xy_m  # type: ignore[union-attr]
    sel.mark_failed(g)
    sel.last_goal_xy_m = None
    retry = sel.select([short], (0.0, 2.5))
    assert retry is not None and retry.goal_xy_m == g and "another cell" not in retry.reason


def test_a_goal_without_a_route_falls_back_to_a_cell_with_one_or_is_passed_over_unmarked() -> None:
    door = line_frontier(3.0, 2.0, 3.0)  # centroid cell (3.025, 2.525)
    other = frontier(-3.0, 2.5)  # behind the vehicle: another quadrant, chosen only when the door is not
    sel = FrontierSelector((0.0, 2.5))
    got = sel.select([door, other], (0.0, 2.5), lambda g: True, lambda g: bool(g[1] < 2.3))
    assert got is not None and got.frontier is door and got.goal_xy_m[1] < 2.3
    # no cell of the door has a route: passed over (not marked unreachable), the other frontier is chosen
    sel = FrontierSelector((0.0, 2.5))
    got = sel.select([door, other], (0.0, 2.5), lambda g: True, lambda g: bool(g[0] < 0))
    assert got is not None and got.frontier is other and sel.unreachable_goals == []
    assert "1 without a route" in sel.reason
    # with a route later (the map opened one), the door is a candidate again
    assert sel.select([door], (-3.0, 2.5), lambda g: True, lambda g: True).frontier is door  # type: ignore[union-attr]
    # unreachable by the occupied-voxel check (§4.5) stays marked for good, route or not
    sel = FrontierSelector((0.0, 2.5))
    assert sel.select([door], (0.0, 2.5), lambda g: False, lambda g: True) is None
    assert sel.unreachable_goals == [door.centroid_cell_xy_m] and sel.complete


def test_only_frontiers_near_the_last_goal_left() -> None:
    sel = FrontierSelector((0.0, 0.0), config=ExploreConfig(chosen_radius_m=0.2))
    A = frontier(2.0, 0.0)
    assert sel.select([A], (0.0, 0.0)) is not None
    near = frontier(2.5, 0.3)  # 0.58 m from the last goal: not chosen (radius 0.2) but not eligible
    assert sel.select([A, near], (2.0, 0.0)) is None
    assert sel.outcome is Outcome.ONLY_NEAR_LAST_GOAL and not sel.complete


def test_goal_point_choice_and_detector_output() -> None:
    data = np.full((5, 8), CellState.UNKNOWN, np.int8)
    data[1:4, 0:6] = CellState.FREE  # free block, unknown above, below and to the right
    data[1:4, 0] = CellState.OCCUPIED
    grid = OccupancyGrid2D(data, (0.0, 0.0), 0.5)
    res = detect_frontiers(grid, (1.25, 1.25), ExploreConfig(min_frontier_size_m=0.0))
    assert len(res.frontiers) == 1
    f = res.frontiers[0]
    centroid_sel = FrontierSelector((0.0, 1.0), config=ExploreConfig(min_goal_distance_m=0.0))
    nearest_sel = FrontierSelector((0.0, 1.0), config=ExploreConfig(min_goal_distance_m=0.0, goal_point="nearest_cell"))
    a = centroid_sel.select(res, (1.25, 1.25))
    b = nearest_sel.select(res, (1.25, 1.25))
    assert a is not None and a.goal_xy_m == f.centroid_cell_xy_m
    assert b is not None and b.goal_xy_m == f.nearest_xy_m
    assert f.nearest_cell in {(1, 2), (3, 2)}  # the frontier cells nearest (1.25, 1.25) m
    assert f.nearest_cell == (1, 2)  # tie: lowest raster index


def test_bad_inputs() -> None:
    with pytest.raises(InputError):
        FrontierSelector((math.nan, 0.0))
    with pytest.raises(InputError):
        FrontierSelector((0.0, 0.0), home_yaw_rad=math.inf)
    sel = FrontierSelector((0.0, 0.0))
    with pytest.raises(InputError):
        sel.select([frontier(2.0, 0.0)], (math.nan, 0.0))
    with pytest.raises(InputError):
        sel.select([frontier(2.0, 0.0)], (1.0,))
    with pytest.raises(InputError):
        sel.select([(2.0, 0.0)], (0.0, 0.0))  # type: ignore[list-item]
    with pytest.raises(InputError):
        sel.mark_unreachable((np.nan, 1.0))
    assert sel.outcome is None and sel.history == []


def test_a_long_frontier_seen_through_a_door_is_reached_by_its_cell_nearest_the_vehicle() -> None:
    """Only the end of a 4 m frontier by the door has a route: the 8 alternatives near the goal (2 m of it)
    do not, the frontier's cell nearest the vehicle does, and it is chosen instead of passing the frontier."""
    far = line_frontier(3.0, 2.0, 6.0)  # nearest cell (3.0, 2.0); centroid cell ~ (3.0, 4.0)
    routed = lambda g: bool(g[1] < 2.2)  # noqa: E731 - only the door end has a route
    sel = FrontierSelector((0.0, 2.0))
    got = sel.select([far], (0.0, 2.0), lambda g: True, routed)
    assert got is not None and got.goal_xy_m == pytest.approx(far.nearest_xy_m)
    # without a route anywhere the frontier is passed over (not marked unreachable: the map may open one)
    sel = FrontierSelector((0.0, 2.0))
    assert sel.select([far], (0.0, 2.0), lambda g: True, lambda g: False) is None and sel.unreachable_goals == []
