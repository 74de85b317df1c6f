"""The planner's 2-D grid (slam.grid2d) on depth ray-cast from boxes with the simulator's stereo noise: how
wide a door maps, and that thin and low obstacles stay obstacles, under the default span rule and the
any-hit rule (docs/planning.md "Doorways")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from skyscout.messages import CameraIntrinsics
from skyscout.sim.config import CameraConfig
from skyscout.slam.config import MapConfig
from skyscout.slam.grid2d import ProjectedGrid
from skyscout.slam.mapping import CellState, OccupancyGrid2D, depth_cloud

from boxes import Box, door_wall, render_boxes

# the simulator's camera at half resolution, every 2nd pixel: the same rays as 640 x 480 at stride 4
_F = 120 / math.tan(math.radians(CameraConfig().fovy_deg) / 2)
K_HALF = CameraIntrinsics(320, 240, _F, _F, 159.5, 119.5)
_SIGMA_PER_Z2 = CameraConfig().subpixel / (2 * _F * CameraConfig().baseline_m)  # sim.sensors: z^2 sub / (f b)
FLOOR: Box = ((-6.0, -6.0, -0.1), (6.0, 8.0, 0.0))
ANY_HIT = MapConfig(grid_hit_fraction=0.0)  # every end point in the band is a hit (the rule before the span rule)


def map_boxes(boxes: list[Box], poses: list[tuple[float, float, float]], *configs: MapConfig,
              seed: int = 0) -> list[OccupancyGrid2D]:
    """One grid per config after one node per (x, y, yaw) pose of a level camera at 1 m (the same noisy
    depth, z^2 stereo noise, for every config)."""
    rng = np.random.default_rng(seed)
    grids = [ProjectedGrid(c) for c in configs]
    for x, y, yaw in poses:
        depth, R = render_boxes(boxes, (x, y, 1.0), yaw, K_HALF)
        noisy = depth + depth**2 * _SIGMA_PER_Z2 * rng.standard_normal(depth.shape).astype(np.float32)
        noisy[depth < CameraConfig().min_depth_m] = 0.0
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, (x, y, 1.0)
        cloud = depth_cloud(noisy, K_HALF, 2, 4.0, 0.3, 0.05)
        for grid in grids:
            grid.insert_node(T, cloud)
    out = [g.grid() for g in grids]
    assert all(g is not None for g in out)
    return out  # type: ignore[return-value]


def _row(grid: OccupancyGrid2D, y_m: float, x0_m: float, x1_m: float) -> np.ndarray:
    r = int(np.floor((y_m - grid.origin_xy_m[1]) / grid.resolution_m))
    c0, c1 = (int(np.floor((x - grid.origin_xy_m[0]) / grid.resolution_m)) for x in (x0_m, x1_m))
    return grid.data[r, c0:c1 + 1]


# along a 2 m corridor (y in [-1, 1]) past a 1.0 m door in its north wall, looking ahead, at the door
# diagonally and square on, then up to the door and through it
_CORRIDOR = [(x, 0.0, math.radians(a)) for x in np.linspace(-3, 3, 13) for a in (0, 45, 90, 135)]
_CORRIDOR += [(0.0, y, math.radians(90)) for y in (0.4, 0.7, 1.5, 2.0)]


@pytest.mark.parametrize("centre_x_m, true_cells", [(0.0, 20), (0.025, 19)])  # jambs on / between cell edges
def test_a_1_0_m_door_seen_from_the_corridor_keeps_the_cells_wholly_inside_it_free_under_the_span_rule(
        centre_x_m: float, true_cells: int) -> None:
    scene = door_wall(1.0, centre_x_m) + [((-6.0, -1.2, 0.0), (6.0, -1.0, 2.7)), ((-6.0, 5.0, 0.0), (6.0, 5.2, 2.7)),
                                          FLOOR]
    across = {}
    grids = map_boxes(scene, _CORRIDOR, MapConfig(), ANY_HIT)
    for name, grid in zip(("span", "any"), grids, strict=True):
        row = _row(grid, 1.1, centre_x_m - 0.8, centre_x_m + 0.8)
        across[name] = int((row == CellState.FREE).sum())
        # the jambs stay walls: the first cells beyond the free run are occupied on both sides
        free = np.flatnonzero(row == CellState.FREE)
        assert row[free[0] - 1] == CellState.OCCUPIED and row[free[-1] + 1] == CellState.OCCUPIED
        assert np.all(row[free[0]:free[-1] + 1] == CellState.FREE)  # one run: no hole, no island
    # 19 cells lie wholly inside the opening at both alignments (a 20th only when the jambs are on cell
    # edges): the span rule keeps those free and never maps the door wider than it is; with every band
    # point a hit, noisy jamb points erode at least one more
    assert 19 <= across["span"] <= true_cells
    assert across["any"] <= 18


@pytest.mark.parametrize("distance_m", [1.5, 2.5])
def test_thin_poles_and_a_table_top_seen_head_on_stay_obstacles_under_either_rule(distance_m: float) -> None:
    back = ((-6.0, 7.0, 0.0), (6.0, 7.2, 2.7))
    poses = [(x, 0.0, math.radians(90)) for x in np.linspace(-0.5, 0.5, 6)]
    for width_m, offset_m in ((0.03, 0.0), (0.03, 0.015)):  # a 3 cm pole on a cell edge, and inside a cell
        lo, hi = (offset_m - width_m / 2, distance_m - width_m / 2), (offset_m + width_m / 2, distance_m + width_m / 2)
        for grid in map_boxes([FLOOR, back, ((lo[0], lo[1], 0.0), (hi[0], hi[1], 2.0))], poses, MapConfig(),
                              ANY_HIT):
            near = _row(grid, distance_m, lo[0] - 0.025, hi[0] + 0.025)
            assert (near == CellState.OCCUPIED).any()  # the cell holding the pole (or most of it)
    # a table top at 0.70-0.75 m (below the camera, in the band): its near edge is an obstacle, all along
    table = ((-0.6, distance_m, 0.70), (0.6, distance_m + 0.8, 0.75))
    for grid in map_boxes([FLOOR, back, table], poses, MapConfig(), ANY_HIT):
        edge = _row(grid, distance_m + 0.01, -0.55, 0.55)
        assert np.mean(edge == CellState.OCCUPIED) > 0.9


def test_a_table_flown_around_stays_an_obstacle_under_the_span_rule() -> None:
    # a 1.2 x 0.8 m table top at 0.70-0.75 m on four legs in a 4 x 6 m room, seen from the flight height
    # (1 m) all around: rays grazing over the top cross its cells above its points, so they do not outvote
    # them (a rule counting every ray through a cell lost the top, and the vehicle stopped 9 times at it)
    table = ((1.0, 4.2, 0.70), (2.2, 5.0, 0.75))
    legs = [((x, y, 0.0), (x + 0.05, y + 0.05, 0.70)) for x in (1.0, 2.15) for y in (4.2, 4.95)]
    walls = [((-1.0, -0.2, 0.0), (5.0, 0.0, 2.7)), ((-1.0, 6.1, 0.0), (5.0, 6.3, 2.7)),
             ((-0.2, 0.0, 0.0), (0.0, 6.1, 2.7)), ((4.0, 0.0, 0.0), (4.2, 6.1, 2.7))]
    poses = [(x, y, math.radians(a)) for x, y in ((1.6, 2.0), (3.2, 4.6), (1.6, 5.6), (0.5, 3.5), (2.6, 3.6))
             for a in range(0, 360, 45)]
    span, any_hit = map_boxes([FLOOR, table, *legs, *walls], poses, MapConfig(), ANY_HIT)
    for grid in (span, any_hit):
        top = [np.mean(_row(grid, y, 1.025, 2.175) == CellState.OCCUPIED) for y in np.arange(4.225, 5.0, 0.05)]
        assert np.mean(top) > 0.95
