"""The exploration mission (§5.2.2) and the pieces the runner adds: per-node 2-D grid, routes, errors."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.ndimage import distance_transform_edt

from skyscout.autopilot.base import AutopilotState, FlightMode
from skyscout.config import MissionConfig, Settings
from skyscout.errors import InputError
from skyscout.explore.frontiers import FrontierResult
from skyscout.geometry import R_BODY_OPTICAL, make_T
from skyscout.messages import PoseEstimate
from skyscout.metrics.maps import align_grid
from skyscout.planning.config import RouteConfig
from skyscout.planning.route import RouteCheck, grid_route
from skyscout.planning.safety import ReactiveStop
from skyscout.planning.vff import VffStatus, VffStep
from skyscout.report.rerun_log import RERUN_AVAILABLE
from skyscout.slam.grid2d import ProjectedGrid
from skyscout.slam.mapping import CellState, OccupancyGrid2D, load_map_server

from conftest import SkyscoutCli

SMALL_ROOM = {  # 5 x 4 m, one crate: a mission that finishes in about a minute of flight
    "name": "small-room",
    "floor": {"size": [7.0, 6.0], "centre": [2.5, 2.0]},
    "walls": [
        {"start": [0.0, 0.0], "end": [5.0, 0.0]}, {"start": [5.0, 0.0], "end": [5.0, 4.0]},
        {"start": [5.0, 4.0], "end": [0.0, 4.0]}, {"start": [0.0, 4.0], "end": [0.0, 0.0]},
    ],
    "boxes": [{"centre": [3.5, 1.0, 0.5], "size": [0.6, 0.6, 1.0]}],
    "spawn": {"x": 1.2, "y": 2.0, "yaw_deg": 0.0},
}




@pytest.mark.slow
def test_groundtruth_mission_explores_a_small_room_and_lands_home(tmp_path: Path, skyscout_cli: SkyscoutCli) -> None:
    scene = tmp_path / "small.yaml"
    scene.write_text(yaml.safe_dump(SMALL_ROOM))
    rrd = tmp_path / "flight.rrd"
    r = skyscout_cli("explore", "--scene", str(scene), "--estimator", "groundtruth", "--max-time", "150", "--json",
                 "--set", f"run.runs_dir={tmp_path}", "--rerun", str(rrd), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads(r.stdout)
    assert not m["crashed"]
    assert m["exploration_time_s"] is not None and m["returned_home"], m
    assert m["completeness"] > 0.8 and m["similarity"] < 10
    run = Path(m["run_dir"])
    on_disk = json.loads((run / "metrics.json").read_text())
    for key in ("scene", "seed", "estimator", "exploration_time_s", "complete", "completeness", "similarity",
                "crashed", "rmse_cm", "rmse_deg", "height_error_cm", "block_ms", "peak_rss_mb", "cpu_percent"):
        assert key in on_disk, key
    html = (run / "report.html").read_text()
    assert "data:image/png;base64" in html
    # the planner's own grid reads back, and where it and the final map both know a cell they mostly agree
    planner, final = load_map_server(run / "planner_grid.yaml"), load_map_server(run / "map.yaml")
    both = align_grid(planner, final).data, final.data
    known = (both[0] != CellState.UNKNOWN) & (both[1] != CellState.UNKNOWN)
    assert known.sum() > 1000 and np.mean(both[0][known] == both[1][known]) > 0.9
    if RERUN_AVAILABLE:  # the recording holds every stream a user scrubs through
        data = rrd.read_bytes()
        for entity in ("world/camera/image/rgb", "world/camera/image/depth", "world/map", "world/path/true",
                       "world/path/estimate", "world/frontiers/goals", "world/frontiers/cells"):
            assert entity.encode() in data, entity
        flown = len((run / "waypoints.csv").read_text().splitlines()) > 1  # VFF steps (none if the spin saw it all)
        assert (b"world/vff/force" in data) == flown
    # the vehicle landed within the home tolerance of the take-off point (true pose)
    last = np.loadtxt(run / "trajectory.csv", delimiter=",", skiprows=1, usecols=(1, 2, 3))[-1]
    assert np.hypot(last[0] - 1.2, last[1] - 2.0) < 0.5 and last[2] < 0.3


@pytest.mark.parametrize("kind", ["missing", "no-takeoff"])
def test_bad_scene_gives_one_line_and_exit_2(tmp_path: Path, kind: str, skyscout_cli: SkyscoutCli) -> None:
    if kind == "missing":
        args, message = ["--scene", str(tmp_path / "nope.yaml")], "nope.yaml"
    else:
        # a pillar 0.15 m from the spawn: no room for the rotors on the climb
        low = dict(SMALL_ROOM, boxes=[{"centre": [1.45, 2.0, 1.0], "size": [0.2, 1.0, 2.0]}])
        (tmp_path / "low.yaml").write_text(yaml.safe_dump(low))
        args, message = ["--scene", str(tmp_path / "low.yaml")], "cannot take off"
    r = skyscout_cli("explore", *args, "--set", f"run.runs_dir={tmp_path}", cwd=tmp_path)
    assert r.returncode == 2, r.stderr[-2000:]
    assert message in r.stderr and "Traceback" not in r.stderr


def _wall_cloud() -> tuple[np.ndarray, np.ndarray]:
    """A camera at (0, 0, 1) looking along +x at a wall x = 2 m, y in [-1, 1], z in [0.2, 1.8]."""
    y, z = np.meshgrid(np.linspace(-1, 1, 81), np.linspace(0.2, 1.8, 33))
    pts_w = np.column_stack([np.full(y.size, 2.0), y.ravel(), z.ravel()])
    T = make_T(R_BODY_OPTICAL, np.array([0.0, 0.0, 1.0]))
    pts_c = (pts_w - T[:3, 3]) @ T[:3, :3]
    return T, pts_c


def _cell_state(grid: OccupancyGrid2D | None) -> Callable[[float, float], int]:
    """state(x, y) -> the grid's CellState there (UNKNOWN outside the grid)."""
    assert grid is not None

    def state(x: float, y: float) -> int:
        r, c = grid.index_of(np.array([x, y]))[0]
        inside = 0 <= r < grid.data.shape[0] and 0 <= c < grid.data.shape[1]
        return int(grid.data[r, c]) if inside else int(CellState.UNKNOWN)

    return state


def test_projected_grid_marks_the_wall_the_free_space_before_it_and_nothing_behind() -> None:
    g = ProjectedGrid()
    T, cloud = _wall_cloud()
    assert g.insert_node(T, cloud) > 0
    state = _cell_state(g.grid())
    assert state(2.02, 0.0) == CellState.OCCUPIED and state(2.02, 0.9) == CellState.OCCUPIED
    assert state(1.0, 0.0) == CellState.FREE and state(1.9, 0.3) == CellState.FREE
    assert state(2.6, 0.0) == CellState.UNKNOWN and state(-0.5, 0.0) == CellState.UNKNOWN
    # the same node again changes nothing of the three-valued picture; a rebuild gives the same grid
    g.insert_node(T, cloud)
    again = ProjectedGrid()
    again.rebuild([(T, cloud), (T, cloud)])
    assert np.array_equal(again.grid().data, g.grid().data)


def test_projected_grid_takes_only_points_within_grid_range() -> None:
    """The wall is 2-2.4 m from the camera: with grid_range_m = 2.2 m its centre is mapped, its far
    ends stay unknown (a place is explored once the vehicle came near enough), NaN rows are dropped."""
    from skyscout.slam.config import MapConfig

    T, cloud = _wall_cloud()
    cloud = np.vstack([cloud, np.full((3, 3), np.nan)])
    g = ProjectedGrid(MapConfig(grid_range_m=2.2))
    used = g.insert_node(T, cloud)
    r = np.linalg.norm(cloud[:-3], axis=1)
    assert used == int((r <= 2.2).sum()) and 0 < used < len(cloud) - 3
    state = _cell_state(g.grid())
    assert state(2.02, 0.0) == CellState.OCCUPIED and state(2.02, 0.95) == CellState.UNKNOWN
    with pytest.raises(InputError):
        g.insert_node(T, cloud[:, :2])


def _corridor_grid() -> OccupancyGrid2D:
    """6 x 4 m free room at 5 cm with a wall across x = 3 m, open only for 1.2 m at y in [2.6, 3.8]."""
    data = np.full((80, 120), CellState.FREE, np.int8)
    data[:, 59:61] = CellState.OCCUPIED
    data[52:76, 59:61] = CellState.FREE
    data[[0, -1], :] = CellState.OCCUPIED
    data[:, [0, -1]] = CellState.OCCUPIED
    return OccupancyGrid2D(data, (0.0, 0.0), 0.05)


def test_route_goes_through_the_gap_with_clearance_and_fails_when_closed() -> None:
    grid = _corridor_grid()
    route = grid_route(grid, np.array([1.0, 1.0]), np.array([5.0, 1.0]), clearance_m=0.35)
    assert route is not None and np.allclose(route[-1], [5.0, 1.0], atol=0.05)
    crossing = route[np.argmin(np.abs(route[:, 0] - 3.0))]
    assert 2.6 + 0.3 < crossing[1] < 3.8 - 0.3  # through the gap, away from its edges
    occ = np.argwhere(grid.data == CellState.OCCUPIED) * 0.05 + 0.025
    d = np.min(np.linalg.norm(route[:, None, ::-1] - occ[None], axis=2), axis=1)
    assert d.min() > 0.3
    closed = OccupancyGrid2D(np.where(np.arange(120)[None, :] // 2 == 30, CellState.OCCUPIED, grid.data)
                             .astype(np.int8), (0.0, 0.0), 0.05)
    assert grid_route(closed, np.array([1.0, 1.0]), np.array([5.0, 1.0]), 0.35) is None


@pytest.mark.parametrize("gap_cells", [20, 24])  # 1.0 m and 1.2 m
def test_every_straight_leg_of_a_route_keeps_its_clearance_through_the_gap(gap_cells: int) -> None:
    # the wavefront's staircase with every 10th cell kept cut the gap's corners (legs down to 0.40 m from a
    # jamb with 0.45 m asked); sub-goals in sight of each other keep it
    data = _corridor_grid().data.copy()
    data[:, 59:61] = CellState.OCCUPIED
    data[64 - gap_cells // 2:64 + gap_cells // 2, 59:61] = CellState.FREE
    grid = OccupancyGrid2D(data, (0.0, 0.0), 0.05)
    clearance_m = distance_transform_edt(data != CellState.OCCUPIED) * grid.resolution_m  # cell centre to centre
    for start, goal in (((1.0, 1.0), (5.0, 1.0)), ((1.0, 3.4), (5.5, 0.6)), ((1.0, 0.6), (5.0, 3.4)),
                        ((2.0, 0.6), (4.0, 0.6))):
        route = grid_route(grid, np.array(start), np.array(goal), 0.45)
        assert route is not None and np.allclose(route[-1], goal, atol=0.05)
        for a, b in zip(route[:-1], route[1:], strict=True):
            assert np.linalg.norm(b - a) <= 0.5 * np.sqrt(2) + 1e-9
            rc = grid.index_of(a + np.linspace(0, 1, 50)[:, None] * (b - a))
            assert clearance_m[rc[:, 0], rc[:, 1]].min() > 0.45


def _door_grid(door_cells: int) -> OccupancyGrid2D:
    """6 x 4 m at 5 cm: a room x < 3 m, a wall across x = 3 m with a door of ``door_cells`` free cells
    centred at y = 2 m, and unknown space beyond it (a frontier seen through the door)."""
    data = np.full((80, 120), CellState.UNKNOWN, np.int8)
    data[:, :60] = CellState.FREE
    data[:, 60:62] = CellState.OCCUPIED
    lo = 40 - door_cells // 2
    data[lo:lo + door_cells, 60:64] = CellState.FREE
    data[[0, -1], :60] = CellState.OCCUPIED
    data[:, 0] = CellState.OCCUPIED
    return OccupancyGrid2D(data, (0.0, 0.0), 0.05)


def test_the_nearest_routable_cell_to_a_frontier_behind_a_narrow_door_is_in_front_of_it() -> None:
    grid = _door_grid(17)  # 0.85 m as mapped: no route through it, as the mission checks
    route = RouteConfig()
    check = RouteCheck(grid, np.array([1.0, 2.0]), route.min_clearance_m, route.grid_erosion_m)
    behind = np.array([3.15, 2.0])
    assert not check.check(behind)
    spot = check.nearest_reached(behind, 2.0)
    assert spot is not None and check.check(spot)
    assert 2.9 < spot[0] < 3.0 and abs(spot[1] - 2.0) < 0.1  # at the door's mouth, on its axis
    assert check.nearest_reached(behind, 0.1) is None  # none that near


@pytest.mark.parametrize("n", [17, 18, 19, 20])
def test_a_straight_gap_of_n_cells_has_half_of_n_plus_one_cells_of_clearance_on_its_middle_line(n: int) -> None:
    from skyscout.planning.route import cell_clearance

    data = np.full((60, 40), CellState.FREE, np.int8)
    data[:, 20:22] = CellState.OCCUPIED
    data[30 - n // 2:30 - n // 2 + n, 20:22] = CellState.FREE  # the gap, cells 30 - n // 2 .. + n - 1
    clearance = cell_clearance(OccupancyGrid2D(data, (0.0, 0.0), 0.05))
    middle = clearance[30 - n // 2:30 - n // 2 + n, 20:22].max()
    assert middle == pytest.approx((n + 1) / 2 * 0.05)  # from a jamb cell's centre, odd and even n alike
    assert np.isinf(cell_clearance(OccupancyGrid2D(np.full((5, 5), CellState.FREE, np.int8), (0.0, 0.0), 0.05))).all()


@pytest.mark.parametrize("n, erosion_m, passes", [(17, 0.05, False), (18, 0.05, True), (18, 0.0, False),
                                                  (19, 0.0, True)])
def test_the_mission_route_check_passes_a_door_exactly_as_wide_as_its_rule(n: int, erosion_m: float,
                                                                          passes: bool) -> None:
    # 0.45 m clearance: a true 1.0 m door maps 19-20 free cells (erosion 0 passes it, 0.9 m = 18 does not);
    # the mission's map erodes a door's jambs by up to one cell, so it passes 18 mapped cells and not 17
    grid = _door_grid(n)
    check = RouteCheck(grid, np.array([1.0, 2.0]), RouteConfig().min_clearance_m, erosion_m)
    assert check.check(np.array([3.15, 2.0])) is passes
    route = grid_route(grid, np.array([1.0, 2.0]), np.array([3.15, 2.0]), RouteConfig().min_clearance_m,
                       erosion_m=erosion_m)
    assert (route is not None) is passes


def _dilation_wavefront(open_: np.ndarray, g: tuple[int, int]) -> np.ndarray:
    """Reference: the wavefront as one 4-neighbour dilation of the reached set per step (the old code)."""
    from scipy.ndimage import binary_dilation

    cross = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], bool)
    dist = np.full(open_.shape, -1, np.int32)
    reached = np.zeros(open_.shape, bool)
    reached[g], dist[g] = True, 0
    for k in range(1, 10000):
        grown = binary_dilation(reached, cross) & open_ & ~reached
        if not grown.any():
            break
        dist[grown] = k
        reached |= grown
    return dist


def test_least_cost_with_unit_costs_gives_the_distances_of_the_dilation_wavefront() -> None:
    from skyscout.planning.route import _least_cost

    rng = np.random.default_rng(1)
    for _ in range(5):
        open_ = rng.random((60, 80)) > 0.3
        g, s = (int(rng.integers(60)), int(rng.integers(80))), (int(rng.integers(60)), int(rng.integers(80)))
        open_[g] = open_[s] = True
        ref = _dilation_wavefront(open_, g)
        got = _least_cost(open_.astype(np.int32), g, s, 100000)
        assert got[s] == ref[s]
        settled = (got >= 0) & (got <= max(got[s], 0))
        np.testing.assert_array_equal(got[settled], ref[settled])  # every settled distance is right ...
        if ref[s] >= 0:  # ... and it gives all of them up to the start's
            assert np.all(got[(ref >= 0) & (ref <= ref[s])] >= 0)
        if not 0 <= ref[s] <= 4:  # a cap of 5: exactly the cells within 4
            np.testing.assert_array_equal(_least_cost(open_.astype(np.int32), g, s, 5) >= 0, (ref >= 0) & (ref <= 4))


def test_least_cost_agrees_with_scipy_dijkstra_on_a_grid_of_costs() -> None:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    from skyscout.planning.route import _least_cost

    rng = np.random.default_rng(2)
    h, w = 30, 40
    cost = rng.choice(np.array([0, 1, 4], np.int32), size=(h, w), p=[0.2, 0.6, 0.2])
    g = (3, 5)
    cost[g] = 1
    got = _least_cost(cost, g, (-1, -1), 10**9)  # no start: the whole field
    # edge u -> v costs cost[v]; from the goal outwards
    idx = np.arange(h * w).reshape(h, w)
    rows, cols, vals = [], [], []
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        u = idx[max(0, -dr):h - max(0, dr), max(0, -dc):w - max(0, dc)]
        v = idx[max(0, dr):h - max(0, -dr) or None, max(0, dc):w - max(0, -dc) or None]
        ok = (cost.ravel()[u.ravel()] > 0) & (cost.ravel()[v.ravel()] > 0)
        rows += list(u.ravel()[ok])
        cols += list(v.ravel()[ok])
        vals += list(cost.ravel()[v.ravel()[ok]])
    ref = dijkstra(coo_matrix((vals, (rows, cols)), shape=(h * w, h * w)).tocsr(), indices=idx[g])
    ref = np.where(np.isfinite(ref), ref, -1).reshape(h, w)
    np.testing.assert_array_equal(got, ref.astype(np.int64))


def _two_rooms() -> OccupancyGrid2D:
    """8 x 4 m at 5 cm: two rooms split by a wall at x = 4 m with a 1.0 m door at y 1.5-2.5 m, a 0.4 m pillar
    in the first room between the start and the door."""
    data = np.full((80, 160), CellState.FREE, np.int8)
    data[[0, -1], :] = CellState.OCCUPIED
    data[:, [0, -1]] = CellState.OCCUPIED
    data[:, 80:82] = CellState.OCCUPIED
    data[30:50, 80:82] = CellState.FREE
    data[36:44, 40:48] = CellState.OCCUPIED  # a pillar at x 2.0-2.4, y 1.8-2.2
    return OccupancyGrid2D(data, (0.0, 0.0), 0.05)


def test_a_route_through_a_door_keeps_the_preferred_clearance_everywhere_but_in_the_door() -> None:
    from skyscout.planning.route import cell_clearance

    grid = _two_rooms()
    clearance = cell_clearance(grid)
    start, goal = np.array([1.0, 2.0]), np.array([7.0, 1.0])

    def clearance_along(route: np.ndarray) -> tuple[float, float]:
        pts = np.vstack([a + np.linspace(0, 1, 20)[:, None] * (b - a)
                         for a, b in zip(route[:-1], route[1:], strict=True)])
        rc = grid.index_of(pts)
        c = clearance[rc[:, 0], rc[:, 1]]
        away = np.abs(pts[:, 0] - 4.05) > 0.7  # outside the door and its mouth
        return float(c.min()), float(c[away].min())

    graded = grid_route(grid, start, goal, 0.45, preferred_clearance_m=0.55)
    least = grid_route(grid, start, goal, 0.45)
    assert graded is not None and least is not None
    in_door, away = clearance_along(graded)
    assert in_door > 0.45 and away > 0.55  # the least clearance only where the door asks for it
    assert clearance_along(least)[1] < 0.55  # a route at the least clearance hugs the pillar
    assert grid_route(grid, start, goal, 0.55) is None  # the door is narrower than the preferred clearance


def test_route_check_agrees_with_grid_route_on_open_closed_and_narrow_gaps() -> None:
    """``RouteCheck`` (one labelling) says yes exactly where ``grid_route`` finds a route."""
    grid = _corridor_grid()
    closed = OccupancyGrid2D(np.where(np.arange(120)[None, :] // 2 == 30, CellState.OCCUPIED, grid.data)
                             .astype(np.int8), (0.0, 0.0), 0.05)
    rng = np.random.default_rng(0)
    goals = np.column_stack([rng.uniform(0.1, 5.9, 60), rng.uniform(0.1, 3.9, 60)])
    start = np.array([1.0, 1.0])
    for g, clearance in ((grid, 0.35), (grid, 0.65), (closed, 0.35)):  # 0.65 m: the 1.2 m gap is too narrow
        check = RouteCheck(g, start, clearance)
        got = [check.check(goal) for goal in goals]
        want = [grid_route(g, start, goal, clearance) is not None for goal in goals]
        assert got == want
        far_side = [w for goal, w in zip(goals, want, strict=True) if goal[0] > 3.8]
        assert any(far_side) is (g is grid and clearance == 0.35)
    assert not RouteCheck(grid, start, 0.35).check(np.array([50.0, 1.0]))  # off the grid


class _FakeStack:
    """A ``MissionStack`` (what the mission asks of the NavStack) with no map: every goal reachable, no
    frontier, no route; a test passes what it needs instead (``plan``, ``is_reachable``, ...)."""

    def __init__(self, *, plan: Callable[[np.ndarray, np.ndarray], VffStep] | None = None,
                 is_reachable: Callable[[np.ndarray, float], bool] | None = None) -> None:
        self.settings = Settings()
        self.grid: OccupancyGrid2D | None = None
        self.stop = ReactiveStop(self.settings.planning.stop)
        self.last_vff: VffStep | None = None
        self.paths: list[np.ndarray | None] = []
        self._plan, self._is_reachable = plan, is_reachable

    def update_map(self) -> OccupancyGrid2D | None:
        return self.grid

    def detect_frontiers(self, position_m: np.ndarray) -> FrontierResult | None:
        return None

    def is_reachable(self, goal_xy_m: np.ndarray, z_m: float) -> bool:
        return True if self._is_reachable is None else self._is_reachable(goal_xy_m, z_m)

    def plan(self, position_m: np.ndarray, goal_m: np.ndarray) -> VffStep:
        assert self._plan is not None, "this test does not plan"
        self.last_vff = self._plan(position_m, goal_m)
        return self.last_vff

    def route(self, start_xy_m: np.ndarray, goal_xy_m: np.ndarray) -> np.ndarray | None:
        return None

    def route_check(self, start_xy_m: np.ndarray) -> RouteCheck | None:
        return None

    def set_motion_path(self, path_world_m: np.ndarray | None) -> None:
        self.paths.append(path_world_m)


def _vff_step(waypoint_m: np.ndarray, yaw_rad: float = 0.0) -> VffStep:
    return VffStep(np.asarray(waypoint_m, float), yaw_rad, VffStatus.MOVING, np.zeros(3), 0.5, math.inf, 1.0,
                   False)


class _FakeAutopilot:
    """An ``Autopilot`` that records commands and never reaches a target (the mission stays where the loss
    happens); ``yaw_rad`` is the heading it reports."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.armed = False
        self.yaw_rad = 0.0

    def arm(self) -> None:
        self.armed = True

    def takeoff(self, altitude_m: float) -> None:
        self.calls.append(("takeoff", altitude_m))

    def goto(self, position_m: np.ndarray, yaw_rad: float) -> None:
        self.calls.append(("goto", tuple(np.round(position_m, 3)), yaw_rad))

    def land(self) -> None:
        self.calls.append(("land",))

    def send_vision_pose(self, pose: PoseEstimate) -> None:
        self.calls.append(("vision", pose.t))

    def at_target(self, radius_m: float | None = None) -> bool:
        return False

    def state(self) -> AutopilotState:
        mode = FlightMode.GUIDED if self.armed else FlightMode.DISARMED
        return AutopilotState(0.0, mode, self.armed, np.zeros(3), np.zeros(3), self.yaw_rad)


def _fly_loss(policy: str, lost_s: float, lost=None, duration_s: float | None = None
              ) -> tuple[object, _FakeAutopilot]:
    """100 Hz mission steps: 2 s tracked, ``lost_s`` of odometry loss, 2 s tracked again (or ``lost(t)``)."""
    from skyscout.mission import Mission

    cfg = MissionConfig(on_odometry_loss=policy, max_lost_s=1.0)
    ap = _FakeAutopilot()
    mission = Mission(_FakeStack(), ap, cfg, np.array([1.0, 2.0, 1.0]), 0.0)
    lost = lost or (lambda t: 2.0 <= t < 2.0 + lost_s)
    for k in range(int(100 * (duration_s or 4.0 + lost_s))):
        t = 0.01 * k
        p = np.array([1.5, 2.5, 1.0]) + [0.01 * t, 0.0, 0.0]  # drifting slowly: the hold point is fixed
        mission.step(t, p, 0.3, lost(t))
        if k == 0:
            ap.calls.clear()
    return mission, ap


def test_odometry_loss_holds_then_continues_or_lands_as_configured() -> None:
    """§4.5: a loss beyond max_lost_s lands at the last position (dissertation) or holds and continues when
    the odometry recovers; both outcomes are counted. A short loss changes nothing."""
    from skyscout.mission import Phase

    m, ap = _fly_loss("continue", 2.0)
    assert m.counters.odometry_losses == 1 and m.counters.recovered == 1 and m.counters.landed_on_loss == 0
    assert m.phase == Phase.TAKEOFF and ("land",) not in ap.calls
    assert ("goto", (1.53, 2.5, 1.0), 0.3) in ap.calls  # held where it was once lost beyond max_lost_s
    assert ap.calls[-1] == ("goto", (1.0, 2.0, 1.0), 0.0)  # then the take-off's target again
    m, ap = _fly_loss("land", 2.0)
    assert m.counters.odometry_losses == 1 and m.counters.landed_on_loss == 1 and m.phase == Phase.LAND
    assert ap.calls[-1] == ("land",)
    m, ap = _fly_loss("continue", 5.0)  # still lost after 3 x max_lost_s: land even when continuing
    assert m.counters.landed_on_loss == 1 and m.phase == Phase.LAND
    m, ap = _fly_loss("land", 0.5)
    assert m.counters.odometry_losses == 0 and m.phase == Phase.TAKEOFF and ("land",) not in ap.calls


def test_a_burst_of_short_losses_is_one_long_loss() -> None:
    """Flaky tracking: losses of 0.2 s every second, each far shorter than max_lost_s. The third within
    flaky_window_s holds the vehicle at a fixed point (or lands it under "land"); the mission goes on after
    flaky_steady_s of tracking, with the phase's command again."""
    from skyscout.mission import Phase

    def flaky(t: float) -> bool:
        return 2.0 <= t < 6.0 and (t - 2.0) % 1.0 < 0.2  # losses start at 2, 3, 4, 5 s

    m, ap = _fly_loss("continue", 0.0, flaky, 9.0)
    c = m.counters
    assert c.flaky_holds == 1 and c.odometry_losses == 1 and c.recovered == 1 and c.landed_on_loss == 0
    holds = [k for k, call in enumerate(ap.calls) if call == ("goto", (1.54, 2.5, 1.0), 0.3)]
    assert holds, ap.calls  # the third loss (t = 4 s) holds at the position of that moment ...
    assert all(call[0] == "goto" and call[1] == (1.54, 2.5, 1.0) for call in ap.calls[holds[0]:-1])  # ... only
    assert ap.calls[-1] == ("goto", (1.0, 2.0, 1.0), 0.0)  # steady again from 5.2 s: the take-off resumes
    assert m.phase == Phase.TAKEOFF
    m, ap = _fly_loss("land", 0.0, flaky, 9.0)
    assert m.counters.flaky_holds == 1 and m.counters.landed_on_loss == 1 and m.phase == Phase.LAND
    assert ap.calls[-1] == ("land",)
    m, ap = _fly_loss("continue", 0.0, lambda t: 2.0 <= t < 9.0 and (t - 2.0) % 3.0 < 0.2, 10.0)
    assert m.counters.odometry_losses == 0  # three losses, but never three within 5 s


def test_a_reactive_stop_counts_only_when_the_waypoint_is_within_45_deg_of_the_camera_axis() -> None:
    """A wall in the camera's corridor matters only if the vehicle is going there: not while it turns in
    place or slides sideways past it (the stop is released instead of holding the vehicle again and again)."""
    from skyscout.mission import Mission

    stack = _FakeStack()
    home = np.array([0.0, 0.0, 1.0])
    mission = Mission(stack, _FakeAutopilot(), MissionConfig(), home, 0.0)
    p = np.array([1.0, 1.0, 1.0])
    assert mission._heading_towards_view(p, 0.0)  # no waypoint yet: be safe, count it
    for bearing_deg, yaw_deg, ahead in [(0, 0, True), (40, 0, True), (-40, 0, True), (50, 0, False),
                                        (90, 0, False), (180, 0, False), (170, 175, True), (0, 180, False)]:
        b = math.radians(bearing_deg)
        stack.last_vff = _vff_step(p + 0.4 * np.array([math.cos(b), math.sin(b), 0.0]))
        assert mission._heading_towards_view(p, math.radians(yaw_deg)) is ahead, (bearing_deg, yaw_deg)
    stack.last_vff = _vff_step(p + np.array([0.01, 0.0, 0.0]))  # holding: 1 cm is no motion
    assert not mission._heading_towards_view(p, 0.0)


def test_after_a_stop_the_vehicle_turns_to_face_its_new_route_before_moving() -> None:
    """Held after a stop with the camera on the obstacle, the next route goes off to the side: the vehicle
    turns in place at the hold point until it faces the route (within turn_first_deg), then the VFF moves it;
    a turn never lasts beyond turn_max_s."""
    from skyscout.mission import Mission

    planned = []

    def plan(p: np.ndarray, goal: np.ndarray) -> VffStep:
        planned.append(goal)
        return _vff_step(p + np.array([0.5, 0.0, 0.0]))

    stack = _FakeStack(plan=plan)
    paths = stack.paths
    ap = _FakeAutopilot()
    ap.armed, ap.yaw_rad = True, math.radians(-90.0)  # facing the obstacle to the south; the route goes east
    cfg = MissionConfig()
    mission = Mission(stack, ap, cfg, np.array([0.0, 0.0, 1.0]), 0.0)
    p = np.array([1.0, 1.0, 1.0])
    mission._goal = np.array([4.0, 1.0, 1.0])
    mission._turn_at, mission._turn_until = p.copy(), 10.0 + cfg.turn_max_s  # as the end of a hold sets
    for k, deg in enumerate([-90.0, -45.0, -25.0, -15.0]):
        ap.yaw_rad = math.radians(deg)
        mission._drive(10.0 + 0.1 * k, p + [0.01 * k, 0.0, 0.0])  # drifting a little while it turns
    turns = [c for c in ap.calls if c[0] == "goto"]
    assert turns[:3] == [("goto", (1.0, 1.0, 1.0), 0.0)] * 3  # at the hold point, yaw towards the goal (east)
    assert len(planned) == 1 and turns[3] == ("goto", (1.53, 1.0, 1.0), 0.0)  # within 20 deg: the VFF drives
    # the reactive stop's corridor: no path while turning in place, then the path from the vehicle east
    assert paths[:3] == [None] * 3
    np.testing.assert_allclose(paths[3][[0, -1]], [[1.03, 1.0, 1.0], [3.03, 1.0, 1.0]], atol=1e-9)
    assert mission._turn_at is None
    ap.calls.clear()
    ap.yaw_rad = math.radians(180.0)  # a turn the autopilot never completes ends after turn_max_s
    mission._turn_at, mission._turn_until = p.copy(), 20.0 + cfg.turn_max_s
    mission._drive(20.0, p)
    mission._drive(20.0 + cfg.turn_max_s, p)
    assert [c[1] for c in ap.calls] == [(1.0, 1.0, 1.0), (1.5, 1.0, 1.0)]


def test_a_goal_found_in_an_obstacle_on_the_way_is_dropped_for_good() -> None:
    """§4.5 on the map seen on the way: a goal that passed the occupied-voxel check when chosen (a table top
    at flight height, seen edge-on) fails it at a later replan once voxels appear there; it is marked
    unreachable (never chosen again) and another goal is selected. A goal that stays clear is kept."""
    from skyscout.mission import Mission, Phase

    occupied = {"goal": False}
    asked: list[tuple] = []

    def is_reachable(xy, z):
        asked.append((round(float(xy[0]), 3), round(float(xy[1]), 3), z))
        return not occupied["goal"]

    stack = _FakeStack(is_reachable=is_reachable)
    events: list[tuple] = []
    mission = Mission(stack, _FakeAutopilot(), MissionConfig(), np.array([0.0, 0.0, 1.0]), 0.0,
                      on_event=lambda t, kind, **kw: events.append((kind, kw)))
    mission.phase = Phase.EXPLORE
    mission._plan_route = lambda p: True  # type: ignore[method-assign]
    mission._drive = lambda t, p: None  # type: ignore[method-assign]
    mission._goal, mission._goal_t = np.array([5.125, 3.775, 1.0]), 0.0
    p = np.array([6.2, 4.8, 1.0])
    mission._explore(1.0, p, 0.0)  # a replan with the goal still clear: kept
    assert mission._goal is not None and asked == [(5.125, 3.775, 1.0)]
    occupied["goal"] = True
    mission._explore(1.5, p, 0.0)  # not yet time to replan: not asked
    assert mission._goal is not None and len(asked) == 1
    mission._explore(2.0, p, 0.0)  # next replan: the table top is in the map now
    assert mission._goal is None and mission.counters.unreachable_on_way == 1
    assert mission.selector.unreachable_goals == [(5.125, 3.775)]
    assert ("goal_unreachable", {"goal_xy": [5.125, 3.775]}) in events
    assert mission.counters.given_up == 0  # not a deferred failure: unreachable for good


def test_the_end_of_a_route_to_a_moved_goal_counts_as_reaching_it() -> None:
    """The route planner moves a goal it cannot reach with the vehicle's clearance (a frontier over a table
    top at flight height) to the nearest open cell, up to twice the clearance away; the route never leads
    beyond it. Arriving there is reaching the goal: the vehicle does not hover there until a timeout. Short
    of the route's end, or with the route ending at the goal itself, only the goal's own radius counts."""
    from skyscout.mission import Mission

    cfg = MissionConfig()
    mission = Mission(_FakeStack(), _FakeAutopilot(), cfg, np.array([0.0, 0.0, 1.0]), 0.0)
    mission._goal = np.array([5.125, 3.775, 1.0])
    mission._route = np.array([[6.0, 4.6], [5.4, 4.5], [4.775, 4.375]])  # ends 0.695 m from the goal
    assert mission._reached(np.array([4.8, 4.4, 1.0]))  # at the route's end
    assert not mission._reached(np.array([5.4, 4.5, 1.0]))  # on the way (0.77 m from the goal, 0.64 from the end)
    mission._route = np.array([[6.0, 4.6], [5.125, 3.775]])  # a route to the goal itself
    assert not mission._reached(np.array([4.8, 4.4, 1.0]))
    assert mission._reached(np.array([5.125 + 0.9 * cfg.goal_reached_m, 3.775, 1.0]))
    mission._route = None
    assert mission._reached(np.array([5.3, 3.8, 1.0])) and not mission._reached(np.array([5.8, 3.8, 1.0]))
    mission._goal = None
    assert not mission._reached(np.array([5.125, 3.775, 1.0]))


def test_frontiers_left_at_the_end_say_which_were_abandoned_and_which_are_unreachable() -> None:
    """Three frontiers remain when exploration ends: one whose goal failed max_attempts times (three reactive
    stops each) is abandoned with its reasons, one with no route is unreachable, one in an obstacle is
    unreachable by the §4.5 check; the mission's verdict is then "not complete" only because of the first."""
    from types import SimpleNamespace

    from skyscout.mission import Mission

    from test_selection import line_frontier

    abandoned, no_route, blocked = line_frontier(3.0, 1.0, 2.0), line_frontier(8.0, 1.0, 2.0), line_frontier(
        5.0, 4.0, 5.0)
    stack = _FakeStack(is_reachable=lambda g, z: not (g[0] > 4.5 and g[1] > 3.5))
    mission = Mission(stack, _FakeAutopilot(), MissionConfig(), np.array([0.0, 0.0, 1.0]), 0.0)
    goal = np.array([*mission.selector.goal_of(abandoned), 1.0])
    for k in range(mission.selector.config.max_attempts):
        mission._goal = goal.copy()
        mission._give_up(10.0 * k, "reactive stops")
    has_route = lambda g: bool(g[0] < 6.0)  # noqa: E731 - nothing beyond x = 6 has a route
    left = mission._frontiers_left(SimpleNamespace(frontiers=[abandoned, no_route, blocked]), has_route)
    by_x = {round(f["goal_xy"][0]): f for f in left}
    assert by_x[3]["status"] == "abandoned" and by_x[3]["why"].startswith("failed 3 times: reactive stops")
    assert by_x[8]["status"] == "unreachable" and "no route with 0.45 m clearance" in by_x[8]["why"]
    assert by_x[5]["status"] == "unreachable" and "occupied voxels" in by_x[5]["why"]
    mission.counters.explore_done_s, mission.counters.frontiers_left = 100.0, left
    assert not mission.counters.exploration_complete
    mission.counters.frontiers_left = [by_x[8], by_x[5]]  # only unreachable ones left: complete
    assert mission.counters.exploration_complete
