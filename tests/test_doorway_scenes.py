"""The doorway layouts (built-in scenes): valid, connected, and passable exactly when the door is wide enough
for the route's minimum clearance (docs/planning.md "Doorways"), measured on the ground-truth grid."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from skyscout.metrics.maps import ground_truth_grid
from skyscout.planning.config import RouteConfig
from skyscout.planning.route import RouteCheck, grid_route
from skyscout.sim.groundtruth import occupancy_grid
from skyscout.sim.scene import builtin_scenes, load_scene, scene_to_mjcf
from skyscout.slam.mapping import CellState

# scene -> (door width m, door centres, points behind the doors that exploration must reach)
LAYOUTS = {
    "doors-0.9": (0.9, [(2.5, 2.2), (7.5, 2.2)], [(2.5, 4.2), (7.5, 4.2)]),  # rooms off a corridor
    "doors-1.0": (1.0, [(2.5, 2.2), (7.5, 2.2)], [(2.5, 4.2), (7.5, 4.2)]),
    "doors-1.2": (1.2, [(2.5, 2.2), (7.5, 2.2)], [(2.5, 4.2), (7.5, 4.2)]),
    "doors-1.5": (1.5, [(2.5, 2.2), (7.5, 2.2)], [(2.5, 4.2), (7.5, 4.2)]),
    "door-corridor-end": (1.2, [(6.1, 0.9)], [(8.0, 0.0)]),  # a door at a corridor's end
    "door-room-corner": (1.2, [(4.9, 4.2)], [(7.5, 3.4)]),  # a door in a room's corner
    "doors-in-a-row": (1.2, [(4.1, 2.0), (5.8, 2.0)], [(4.95, 2.0), (7.5, 2.6)]),  # two doors in a row
}


def test_every_doorway_layout_is_a_builtin_scene() -> None:
    assert set(LAYOUTS) <= set(builtin_scenes())


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_a_doorway_layout_compiles_and_its_rooms_connect_to_the_spawn(name: str) -> None:
    scene = load_scene(name)
    xml, assets = scene_to_mjcf(scene, seed=0)
    model = mujoco.MjModel.from_xml_string(xml, assets)
    assert model.ngeom > 10
    gt = occupancy_grid(scene, 1.0)
    for xy in LAYOUTS[name][2]:
        r, c = gt.index_of(np.array(xy))[0]
        assert gt.inside[r, c], f"{name}: {xy} is not connected to the spawn at all"


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_a_doorway_is_passable_exactly_when_it_leaves_the_minimum_clearance(name: str) -> None:
    width, doors, targets = LAYOUTS[name]
    scene = load_scene(name)
    grid = ground_truth_grid(occupancy_grid(scene, 1.0))
    c_min = RouteConfig().min_clearance_m
    start = np.array([scene.spawn.x, scene.spawn.y])
    edt = distance_transform_edt(grid.data != CellState.OCCUPIED) * grid.resolution_m
    for door in doors:  # the clearance in the middle of the door: its half width, +- a cell
        assert float(edt[tuple(grid.index_of(np.array(door))[0])]) == pytest.approx(width / 2, abs=grid.resolution_m)
    # the vehicle's radius alone (the old fallback) would squeeze through every one of them
    assert grid_route(grid, start, np.array(targets[-1]), 0.35) is not None
    # on the true geometry a gap passes with >= 19 free cells (0.95 m): 1.0 m doors and wider, not 0.9 m ones
    # (in flight the mapped door is 0.10-0.15 m narrower still: docs/planning.md "Doorways")
    passable = width >= 2 * c_min + grid.resolution_m
    check = RouteCheck(grid, start, c_min)
    assert all(check.check(np.array(t)) for t in targets) == passable
    assert (grid_route(grid, start, np.array(targets[-1]), c_min) is not None) == passable
