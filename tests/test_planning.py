"""Local planning and safety (§4.5): reachability, the VFF of eqs. 12-15 with its escape, the reactive stop."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from skyscout.errors import InputError
from skyscout.messages import CameraIntrinsics, RgbdFrame
from skyscout.planning import (
    ObstacleIndex,
    PlanningConfig,
    ReachabilityChecker,
    ReachabilityConfig,
    ReactiveStop,
    ReactiveStopConfig,
    VffConfig,
    VffPlanner,
    VffStatus,
    vff_forces,
)

from boxes import door_wall, render_boxes

RES = 0.05


def box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> np.ndarray:
    """Voxel centres (5 cm lattice) filling the box [lo, hi)."""
    axes = [np.arange(a + RES / 2, b, RES) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def fly(obstacles: np.ndarray, start, goal, config: VffConfig | None = None, max_steps: int = 600,
        follow: float = 1.0):
    """Step the waypoint: path (K, 3), planner, last step. ``follow`` = 1 is a perfect position controller;
    below 1 the vehicle covers only that share of the way to each waypoint per call (closed-loop lag)."""
    index = ObstacleIndex(obstacles)
    planner = VffPlanner(config, index)
    p = np.asarray(start, dtype=float)
    path = [p]
    for _ in range(max_steps):
        out = planner.step(p, goal)
        p = p + follow * (out.waypoint_m - p)
        path.append(p)
        if out.status in (VffStatus.REACHED, VffStatus.STUCK):
            break
    return np.array(path), planner, out


START, GOAL = (0.0, 0.0, 1.0), (5.0, 0.0, 1.0)
WALL = box((2.5, -1.5, 0.0), (2.6, 1.5, 2.0))  # 3 m wide, 2 m high, square across the straight line
U_TRAP = np.concatenate([box((2.5, -1.0, 0.0), (2.6, 1.0, 2.0)),  # base across the line, open towards start
                         box((1.0, -1.1, 0.0), (2.6, -1.0, 2.0)),
                         box((1.0, 1.0, 0.0), (2.6, 1.1, 2.0))])
PILLAR = box((2.3, -0.2, 0.0), (2.7, 0.2, 2.0))  # exactly in line: symmetric


# --------------------------------------------------------------------------------------- forces


def test_single_obstacle_pushes_away_and_weakens_with_distance():
    cfg = VffConfig()
    index = ObstacleIndex(np.array([[0.0, 0.0, 1.0]]))
    goal = (0.0, 10.0, 1.0)  # attraction along +y, the obstacle on -x of the vehicle
    mags = []
    for dx in (0.4, 0.5, 0.7, 0.9):
        f = vff_forces((dx, 0.0, 1.0), goal, index, cfg)
        np.testing.assert_allclose(f.direction, [1.0, 0.0, 0.0], atol=1e-12)  # away from the voxel
        assert f.repulsive[0] > 0 and abs(f.repulsive[1]) < 1e-12
        e = np.array(goal) - np.array((dx, 0.0, 1.0))
        np.testing.assert_allclose(f.attractive, cfg.attractive_gain * e / np.linalg.norm(e))  # eq. 12
        np.testing.assert_allclose(f.resultant, f.attractive + f.repulsive)  # eq. 15
        mags.append(float(np.linalg.norm(f.repulsive)))
    assert all(a > b for a, b in itertools.pairwise(mags))
    # eq. 14: rho = 1 at the safety radius, so |F_r| = k_r there; no force beyond R
    f = vff_forces((cfg.safety_radius_m, 0.0, 1.0), goal, index, cfg)
    assert math.isclose(np.linalg.norm(f.repulsive), cfg.repulsive_gain, rel_tol=1e-9)
    f = vff_forces((cfg.influence_radius_m + 0.01, 0.0, 1.0), goal, index, cfg)
    assert f.n_obstacles == 0 and not np.any(f.repulsive) and math.isinf(f.nearest_m)


def test_repulsion_is_normalised_independent_of_voxel_count():
    """A whole wall and its single nearest voxel push equally hard (eq. 14 direction x nearest strength)."""
    cfg = VffConfig()
    p, goal = (2.0, 0.0, 1.0), (0.0, 0.0, 1.0)
    wall = ObstacleIndex(box((2.5, -1.0, 0.0), (2.6, 1.0, 2.0)))
    nearest = wall.points_m[np.argmin(np.linalg.norm(wall.points_m - np.array(p), axis=1))]
    one = vff_forces(p, goal, ObstacleIndex(nearest[None]), cfg)
    many = vff_forces(p, goal, wall, cfg)
    assert many.n_obstacles > 500 and one.n_obstacles == 1
    assert math.isclose(one.rho, many.rho, rel_tol=1e-9)
    assert many.direction[0] < -0.5 and abs(many.direction[1]) < 1e-9 and abs(many.direction[2]) < 1e-9
    assert np.linalg.norm(many.direction) <= 1.0 + 1e-12


def test_vertical_weight_zero_keeps_repulsion_horizontal():
    index = ObstacleIndex(np.array([[0.0, 0.0, 0.5]]))
    f = vff_forces((0.3, 0.0, 1.0), (5.0, 0.0, 1.0), index, VffConfig(vertical_weight=0.0))
    assert f.repulsive[2] == 0.0 and f.repulsive[0] > 0


# --------------------------------------------------------------------------------------- flights


def test_reaches_goal_in_free_space_in_straight_steps():
    cfg = VffConfig()
    path, planner, out = fly(np.zeros((0, 3)), START, GOAL, cfg)
    assert out.status is VffStatus.REACHED
    assert len(path) - 1 <= math.ceil(5.0 / cfg.step_m) + 1
    np.testing.assert_allclose(path[:, 1:], [[0.0, 1.0]] * len(path), atol=1e-12)  # straight line
    assert planner.stats.stalls == 0 and planner.stats.goals_reached == 1
    assert math.isclose(out.yaw_rad, 0.0, abs_tol=1e-12)


def test_the_step_is_longer_in_open_space_and_step_m_near_obstacles():
    cfg = VffConfig(step_m=0.5, open_step_m=0.8)
    planner = VffPlanner(cfg, ObstacleIndex(WALL))  # the wall's face at x = 2.5
    far = planner.step(np.array([0.0, 0.0, 1.0]), np.array([5.0, 0.0, 1.0]))
    assert far.nearest_m == math.inf and far.step_m == pytest.approx(0.8)
    near = planner.step(np.array([1.8, 0.0, 1.0]), np.array([5.0, 0.0, 1.0]))  # 0.7 m from the wall
    assert near.nearest_m < cfg.influence_radius_m and near.step_m <= 0.5 + 1e-9
    short = planner.step(np.array([0.0, 3.0, 1.0]), np.array([0.3, 3.0, 1.0]))  # never beyond the goal
    assert short.step_m == pytest.approx(0.3)


def test_slow_steady_flight_is_not_a_stall_but_a_trap_still_is():
    # the vehicle covers 10 % of each step per call (a lagging position loop, as in the mission): the
    # progress over the window is measured against the path actually flown, so this is no stall
    path, planner, out = fly(np.zeros((0, 3)), START, GOAL, VffConfig(), max_steps=5000, follow=0.1)
    assert out.status is VffStatus.REACHED and planner.stats.stalls == 0
    # ... while the symmetric trap at the same lag is still detected and escaped
    path, planner, out = fly(U_TRAP, START, GOAL, VffConfig(), max_steps=20000, follow=0.1)
    assert planner.stats.stalls >= 1 and planner.stats.escapes >= 1 and out.status is VffStatus.REACHED
    assert ObstacleIndex(U_TRAP).nearest_m(path).min() >= VffConfig().waypoint_clearance_m


@pytest.mark.parametrize("name, obstacles", [("wall", WALL), ("u_trap", U_TRAP), ("pillar", PILLAR)])
def test_gets_around_obstacles_without_collision(name, obstacles):
    cfg = VffConfig()
    path, _planner, out = fly(obstacles, START, GOAL, cfg)
    assert out.status is VffStatus.REACHED, name
    clearance = ObstacleIndex(obstacles).nearest_m(path)
    assert clearance.min() >= cfg.waypoint_clearance_m, name
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() <= cfg.open_step_m + 1e-9
    assert steps[clearance[:-1] < cfg.influence_radius_m].max() <= cfg.step_m + 1e-9  # near it: step_m
    assert len(path) < 150


@pytest.mark.parametrize("name, obstacles", [("u_trap", U_TRAP), ("pillar", PILLAR)])
def test_symmetric_trap_is_detected_and_escaped(name, obstacles):
    path, planner, out = fly(obstacles, START, GOAL)
    s = planner.stats
    assert s.stalls >= 1 and s.escapes >= 1 and s.escape_failures == 0, (name, s)
    assert s.escape_steps > 0 and out.status is VffStatus.REACHED
    # without an escape the stalls are still counted; the U trap holds the vehicle for good (the pillar
    # only until rounding noise tips it off the symmetric equilibrium)
    path, planner, out = fly(obstacles, START, GOAL, VffConfig(escape="none"), max_steps=200)
    assert planner.stats.stalls >= 1
    if name == "u_trap":
        assert out.status is not VffStatus.REACHED and np.linalg.norm(path[-1] - np.array(GOAL)) > 2.0


def test_turning_side_is_configurable():
    left, _, _ = fly(PILLAR, START, GOAL, VffConfig(escape_side="left"))
    right, _, _ = fly(PILLAR, START, GOAL, VffConfig(escape_side="right"))
    assert left[:, 1].max() > 0.5 and left[:, 1].min() > -0.05
    assert right[:, 1].min() < -0.5 and right[:, 1].max() < 0.05


def test_corridor_is_flown_through_the_middle_without_stall():
    corridor = np.concatenate([box((0.5, -0.8, 0.0), (8.0, -0.7, 2.0)), box((0.5, 0.7, 0.0), (8.0, 0.8, 2.0))])
    path, planner, out = fly(corridor, (0.0, 0.05, 1.0), (8.5, 0.0, 1.0), VffConfig(step_m=0.2))
    assert out.status is VffStatus.REACHED and planner.stats.stalls == 0
    assert np.abs(path[:, 1]).max() <= 0.05 + 1e-9
    # the default 0.5 m step: jumped to at once it zig-zags (+-20 cm, growing along the corridor: the
    # discrete repulsion overshoots); a vehicle that covers half the way per call, as a real position loop
    # does at 10 Hz, stays in the middle
    path, planner, out = fly(corridor, (0.0, 0.05, 1.0), (8.5, 0.0, 1.0), max_steps=2000, follow=0.5)
    assert out.status is VffStatus.REACHED and planner.stats.stalls == 0
    assert np.abs(path[:, 1]).max() <= 0.05 + 1e-9


def test_enclosed_goal_gives_up_as_stuck():
    """A goal inside a closed box: the escape runs out of steps, STUCK holds position until a new goal."""
    shell = np.concatenate([box((3.5, -1.0, 0.0), (3.6, 1.0, 2.0)), box((6.4, -1.0, 0.0), (6.5, 1.0, 2.0)),
                            box((3.5, -1.1, 0.0), (6.5, -1.0, 2.0)), box((3.5, 1.0, 0.0), (6.5, 1.1, 2.0))])
    cfg = VffConfig(max_escape_steps=120)
    path, planner, out = fly(shell, START, GOAL, cfg)
    assert out.status is VffStatus.STUCK and planner.stats.escape_failures == 1
    assert ObstacleIndex(shell).nearest_m(path).min() >= cfg.waypoint_clearance_m
    again = planner.step(out.waypoint_m)
    assert again.status is VffStatus.STUCK and np.array_equal(again.waypoint_m, out.waypoint_m)
    fresh = planner.step(out.waypoint_m, (0.0, 0.0, 1.0))  # a new goal releases it
    assert fresh.status is VffStatus.MOVING


def test_hard_limit_never_steps_closer_than_the_waypoint_clearance():
    cfg = VffConfig(repulsive_gain=0.01, escape="none")  # repulsion too weak to stop the vehicle
    path, planner, _ = fly(WALL, START, GOAL, cfg, max_steps=60)
    assert ObstacleIndex(WALL).nearest_m(path).min() >= cfg.waypoint_clearance_m
    assert planner.stats.hard_limit_hits > 0


def test_goal_yaw_mode_faces_the_goal():
    planner = VffPlanner(VffConfig(yaw="goal"), ObstacleIndex(WALL))
    out = planner.step((2.0, 0.3, 1.0), (2.0, 5.0, 1.0))
    assert math.isclose(out.yaw_rad, math.pi / 2, abs_tol=1e-12)


# ----------------------------------------------------------------------------------- bad inputs


def test_bad_inputs_are_input_errors():
    index = ObstacleIndex(WALL)
    planner = VffPlanner(obstacles=index)
    with pytest.raises(InputError):
        planner.step((0.0, 0.0, 1.0))  # no goal yet
    with pytest.raises(InputError):
        planner.step((0.0, 0.0, 1.0), (np.nan, 0.0, 1.0))
    with pytest.raises(InputError):
        planner.step((0.0, 0.0), (1.0, 0.0, 1.0))
    with pytest.raises(InputError):
        vff_forces((0.0, 0.0, 1.0), (1.0, 0.0, np.inf), index)
    with pytest.raises(InputError):
        ObstacleIndex(np.zeros((5, 2)))
    with pytest.raises(InputError):
        ObstacleIndex(np.array([[0.0, np.nan, 0.0]]))
    checker = ReachabilityChecker(obstacles=index)
    with pytest.raises(InputError):
        checker.is_reachable([1.0, 2.0])
    with pytest.raises(InputError):
        checker.counts(np.zeros((3, 4)))
    with pytest.raises(ValueError):
        VffConfig(safety_radius_m=0.2)  # below the vehicle radius


def test_empty_obstacle_set_is_free_space():
    empty = ObstacleIndex(np.zeros((0, 3)))
    assert len(ObstacleIndex([])) == 0
    f = vff_forces((0.0, 0.0, 1.0), (1.0, 0.0, 1.0), empty)
    assert f.n_obstacles == 0 and not np.any(f.repulsive)
    checker = ReachabilityChecker()
    r = checker.check((1.0, 2.0, 1.0))
    assert r.reachable and r.occupied_count == 0 and math.isinf(r.nearest_m)


# -------------------------------------------------------------------------------- reachability


def test_reachability_inside_wall_cluster_vs_open():
    cluster = box((2.0, 2.0, 0.0), (3.0, 3.0, 2.0))
    checker = ReachabilityChecker(ReachabilityConfig(radius_m=0.35, max_occupied=2))
    checker.update(ObstacleIndex(cluster))
    inside = checker.check((2.5, 2.5, 1.0))
    assert not inside.reachable and inside.occupied_count > 100 and inside.nearest_m < RES
    assert not checker.is_reachable((1.9, 2.5, 1.0))  # against the face: the vehicle does not fit
    open_ = checker.check((0.0, 0.0, 1.0))
    assert open_.reachable and open_.occupied_count == 0
    assert checker.is_reachable((1.5, 2.5, 1.0))  # 0.5 m from the face
    counts = checker.counts(np.array([[2.5, 2.5, 1.0], [0.0, 0.0, 1.0]]))
    assert counts[0] == inside.occupied_count and counts[1] == 0
    # the threshold: a couple of stray voxels are tolerated, one more is not
    stray = ReachabilityChecker(ReachabilityConfig(max_occupied=2), ObstacleIndex(np.array(
        [[0.1, 0.0, 1.0], [0.0, 0.1, 1.0], [0.0, -0.1, 1.0]])))
    assert stray.check((0.0, 0.0, 1.0)).occupied_count == 3 and not stray.is_reachable((0.0, 0.0, 1.0))
    assert stray.is_reachable((0.0, 0.0, 2.0))


def test_obstacle_index_from_map_and_z_band():
    pytest.importorskip("pyoctomap")
    from skyscout.slam.mapping import OccupancyMap3D

    octomap = OccupancyMap3D()
    floor = box((0.0, 0.0, 0.0), (1.0, 1.0, 0.05))
    wall = box((1.0, 0.0, 0.0), (1.05, 1.0, 2.0))
    octomap.insert_occupied(np.concatenate([floor, wall]))
    index = ObstacleIndex.from_map(octomap)
    assert len(index) == len(np.unique(np.floor(np.concatenate([floor, wall]) / RES).astype(int), axis=0))
    banded = ObstacleIndex.from_map(octomap, z_band_m=(0.25, 2.0))
    assert len(banded) > 0 and banded.points_m[:, 2].min() >= 0.25
    assert int(index.count_within(np.array([[0.5, 0.5, 0.0]]), 0.1)[0]) > 0
    assert int(banded.count_within(np.array([[0.5, 0.5, 0.0]]), 0.1)[0]) == 0


# ------------------------------------------------------------------------------- reactive stop

K = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)


def frame(depth: np.ndarray, t: float = 0.0) -> RgbdFrame:
    return RgbdFrame(t, np.zeros((480, 640, 3), np.uint8), depth, K)


def wall_depth(z: float) -> np.ndarray:
    return np.full((480, 640), z, np.float32)


def test_reactive_stop_wall_near_and_far():
    stop = ReactiveStop(ReactiveStopConfig(stop_distance_m=0.6))
    near = stop.update(frame(wall_depth(0.4)))
    assert near.stop and near.triggered and math.isclose(near.closest_m, 0.4, rel_tol=1e-6)
    assert near.n_points > 100
    far = ReactiveStop().update(frame(wall_depth(3.0)))
    assert not far.stop and far.n_points == 0 and math.isclose(far.closest_m, 3.0, rel_tol=1e-6)
    blank = ReactiveStop().update(frame(np.zeros((480, 640), np.float32)))  # all invalid
    assert not blank.stop and math.isinf(blank.closest_m)


def test_reactive_stop_ignores_obstacles_outside_the_corridor():
    # at 525 px focal length the image is 0.61 z wide each side: beyond ~0.74 m it sees past the corridor
    cfg = ReactiveStopConfig(half_width_m=0.45, half_height_m=0.25, stop_distance_m=1.5)
    depth = wall_depth(5.0)
    # a post 1.2 m ahead whose inner edge is 0.6 m to the right: x = (u - cx) z / fx > 0.45
    depth[:, int(np.ceil(K.cx + 0.6 * K.fx / 1.2)):] = 1.2
    out = ReactiveStop(cfg).update(frame(depth))
    assert not out.stop and out.n_points == 0 and math.isinf(out.closest_m)  # 5 m background > max_range_m
    # the same post moved in to 0.3 m off-centre is inside the corridor
    depth[:, int(np.ceil(K.cx + 0.3 * K.fx / 1.2)):] = 1.2
    inside = ReactiveStop(cfg).update(frame(depth))
    assert inside.stop and math.isclose(inside.closest_m, 1.2, rel_tol=1e-6)
    # a beam 1.2 m ahead, 0.35 m above the centre line (y < -half_height) does not count either
    depth = wall_depth(5.0)
    depth[: int(K.cy - 0.35 * K.fy / 1.2), :] = 1.2
    assert not ReactiveStop(cfg).update(frame(depth)).stop


def test_reactive_stop_min_points_rejects_speckle():
    depth = wall_depth(3.0)
    depth[240, 320] = 0.3  # one bad pixel on the sampled grid (stride 4)
    out = ReactiveStop(ReactiveStopConfig(pixel_stride=4, min_points=5)).update(frame(depth))
    assert out.n_points == 1 and not out.stop and math.isclose(out.closest_m, 0.3, rel_tol=1e-6)


def test_reactive_stop_latches_until_new_target():
    stop = ReactiveStop()
    assert stop.update(frame(wall_depth(0.4), 0.0)).stop
    clear = stop.update(frame(wall_depth(3.0), 0.1))
    assert clear.stop and not clear.triggered and stop.latched  # latched: the obstacle left the view
    stop.new_target()
    assert not stop.latched
    assert not stop.update(frame(wall_depth(3.0), 0.2)).stop
    assert stop.update(frame(wall_depth(0.4), 0.3)).stop
    assert stop.triggers == 2


def test_reactive_stop_bad_shapes():
    with pytest.raises(InputError):
        ReactiveStop().check_depth(np.zeros((240, 320), np.float32), K)
    with pytest.raises(InputError):
        ReactiveStop().check_depth(np.zeros((480, 640, 1), np.float32), K)
    with pytest.raises(ValueError):
        ReactiveStopConfig(stop_distance_m=5.0, max_range_m=4.0)


def test_planning_config_nests_the_blocks():
    cfg = PlanningConfig.model_validate({"vff": {"step_m": 0.3}, "stop": {"stop_distance_m": 0.8}})
    assert cfg.vff.step_m == 0.3 and cfg.stop.stop_distance_m == 0.8 and cfg.reachability.max_occupied == 2
    with pytest.raises(ValueError):
        PlanningConfig.model_validate({"vff": {"no_such_key": 1}})


# ------------------------------------------------------------------------------- the path corridor (doorways)


def _path_in_camera(path_xy: list, z: float, cam_xyz: tuple, R: np.ndarray) -> np.ndarray:
    p = np.array([[x, y, z] for x, y in path_xy])
    return (p - np.asarray(cam_xyz)) @ R  # R^T (p - c) row-wise


def test_the_path_corridor_does_not_stop_at_the_doorway_the_route_turns_into() -> None:
    # mid-turn into a 1.0 m door from a corridor along x: the camera looks 70 deg left of +x, and its
    # corridor holds the right jamb's corner 0.32 m off its axis, 0.59 m ahead
    cam = (0.0, 0.55, 1.0)
    depth, R = render_boxes(door_wall(1.0), cam, math.radians(70.0), K)
    route = [(0.0, 0.55), (0.0, 1.1), (0.0, 2.0)]  # through the middle: 0.5 m from both jambs
    camera = ReactiveStop(ReactiveStopConfig(corridor="camera")).update(frame(depth))
    assert camera.stop  # the dissertation's corridor stops in front of a passable door
    far = ReactiveStopConfig(stop_distance_m=1.0)  # looking 1 m along the path
    path = ReactiveStop(far).update(frame(depth), _path_in_camera(route, 1.0, cam, R))
    assert not path.stop and path.n_points == 0
    # a path that runs into the jamb instead does stop
    into_jamb = [(0.0, 0.55), (0.5, 1.5)]
    assert ReactiveStop(far).update(frame(depth), _path_in_camera(into_jamb, 1.0, cam, R)).stop


def test_the_path_corridor_still_stops_in_front_of_a_real_obstacle_on_the_path() -> None:
    cam = (0.0, 0.0, 1.0)
    crate = ((0.5, -0.2, 0.0), (0.9, 0.2, 1.2))  # 0.5 m ahead on a straight path
    depth, R = render_boxes([crate], cam, 0.0, K)
    cfg = ReactiveStopConfig(stop_distance_m=1.0)
    ahead = ReactiveStop(cfg).update(frame(depth), _path_in_camera([(0, 0), (2, 0)], 1.0, cam, R))
    assert ahead.stop and ahead.closest_m == pytest.approx(0.5, abs=0.02)
    # the path sidesteps it 0.5 m and more away: no stop
    past = ReactiveStop(cfg).update(frame(depth), _path_in_camera([(0, 0), (0.0, 0.8), (2, 0.8)], 1.0, cam, R))
    assert not past.stop
    # a crate 0.5-0.9 m to the left, outside the camera's corridor: the path bending into it stops
    depth, R = render_boxes([((1.0, 0.5, 0.0), (1.4, 0.9, 1.2))], cam, 0.0, K)
    side = [(0, 0), (0.6, 0.7), (2.0, 0.7)]
    cfg = ReactiveStopConfig(stop_distance_m=1.5)
    assert not ReactiveStop(ReactiveStopConfig(corridor="camera", stop_distance_m=1.5)).update(frame(depth)).stop
    bent = ReactiveStop(cfg).update(frame(depth), _path_in_camera(side, 1.0, cam, R))
    assert bent.stop and bent.closest_m == pytest.approx(np.hypot(0.6, 0.7) + 0.4, abs=0.03)


def test_a_bad_path_is_an_input_error() -> None:
    depth = wall_depth(2.0)
    for bad in (np.zeros((1, 3)), np.zeros((3, 2)), np.array([[0, 0, 0], [np.nan, 0, 1.0]]), np.zeros((2, 3))):
        with pytest.raises(InputError):
            ReactiveStop().update(frame(depth), bad)
    # without a path the camera corridor decides
    assert ReactiveStop().update(frame(wall_depth(0.4)), None).stop


def test_a_step_towards_a_wall_ends_outside_the_stop_corridor_not_at_the_vehicle_radius():
    # in doors-1.2 a table top on one side pushed the resultant towards the wall on the other: the 0.5 m
    # step ended 0.37 m from the wall, inside the reactive stop's 0.40 m path corridor, and the stop fired
    from skyscout.planning.config import PlanningConfig

    wall = box((-1.0, 0.6, 0.0), (6.0, 0.7, 2.0))  # its face at y = 0.6
    p = np.array([0.0, 0.0, 1.0])
    direction = np.array([np.sqrt(1 - 0.46**2), 0.46, 0.0])  # 0.5 m along it ends 0.37 m from the face
    corridor = PlanningConfig().stop.half_width_path_m
    for clearance_m in (0.35, 0.40):
        planner = VffPlanner(VffConfig(waypoint_clearance_m=clearance_m), ObstacleIndex(wall))
        waypoint, step = planner._advance(p, direction, 0.5)
        there = float(ObstacleIndex(wall).nearest_m(waypoint[None])[0])
        assert there >= clearance_m
        assert (there >= corridor) is (clearance_m >= corridor)  # at the vehicle radius it ends inside


def test_a_vff_allowed_into_the_stop_corridor_is_refused_by_the_config() -> None:
    from pydantic import ValidationError

    from skyscout.planning.config import PlanningConfig

    with pytest.raises(ValidationError, match="waypoint_clearance_m"):
        PlanningConfig(vff=VffConfig(waypoint_clearance_m=0.36))
