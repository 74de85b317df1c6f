"""Global map assembling (§4.1.5): depth clouds, OctoMap ray casting, .bt files, 2-D projection, map_server."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml
from pydantic import ValidationError

from skyscout.errors import InputError
from skyscout.messages import CameraIntrinsics
from skyscout.sim.groundtruth import occupancy_grid, surface_voxels
from skyscout.sim.scene import load_scene
from skyscout.slam.mapping import (
    CellState,
    MapConfig,
    OccupancyGrid2D,
    OccupancyMap3D,
    depth_cloud,
    load_map_server,
    project_grid,
    save_grid_png,
    save_map_server,
    voxel_downsample,
)

K = CameraIntrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=31.5, cy=23.5)
# camera optical axes in ENU world: z forward = +x, x right = -y, y down = -z
R_WORLD_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def pose(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R_WORLD_OPTICAL
    T[:3, 3] = (x, y, z)
    return T


def wall_cloud(x_wall: float = 2.0) -> np.ndarray:
    """World points of a wall x = x_wall, y in [-1, 1), z in [0, 2) (2.5 cm spacing)."""
    ys, zs = np.meshgrid(np.arange(-1.0, 1.0, 0.025), np.arange(0.0, 2.0, 0.025))
    return np.stack([np.full(ys.size, x_wall), ys.ravel(), zs.ravel()], axis=1)


# ------------------------------------------------------------------------------------------ clouds


def test_plane_depth_gives_points_at_that_distance():
    depth = np.full((48, 64), 2.0, dtype=np.float32)
    pts = depth_cloud(depth, K, stride=4, max_range_m=4.0)
    assert pts.shape == (12 * 16, 3)
    np.testing.assert_allclose(pts[:, 2], 2.0)
    # pixel (u, v) = (0, 0) back-projects to x = (0 - cx) z / fx, y = (0 - cy) z / fy
    np.testing.assert_allclose(pts[0], [(0 - 31.5) * 2.0 / 50.0, (0 - 23.5) * 2.0 / 50.0, 2.0])
    # the right half of the image has x > 0 (optical x right), the bottom half y > 0 (y down)
    assert (pts[:, 0] > 0).sum() == (pts[:, 0] < 0).sum()


def test_depth_cloud_drops_invalid_and_far_pixels():
    depth = np.full((48, 64), 2.0, dtype=np.float32)
    depth[0, 0], depth[0, 4], depth[0, 8], depth[0, 12] = np.nan, 0.0, np.inf, 0.1
    pts = depth_cloud(depth, K, stride=4, max_range_m=4.0, min_range_m=0.3)
    assert len(pts) == 12 * 16 - 4 and np.all(np.isfinite(pts))
    far = np.full((48, 64), 5.0, dtype=np.float32)
    assert depth_cloud(far, K, stride=4, max_range_m=4.0).shape == (0, 3)
    # Euclidean range, not z: the image corners of a 3.9 m plane are beyond 4 m
    near = depth_cloud(np.full((48, 64), 3.9, dtype=np.float32), K, stride=1, max_range_m=4.0)
    assert 0 < len(near) < 48 * 64 and np.all(np.linalg.norm(near, axis=1) <= 4.0 + 1e-9)


def test_depth_cloud_bad_input():
    with pytest.raises(InputError):
        depth_cloud(np.ones((10, 10), np.float32), K)
    with pytest.raises(InputError):
        depth_cloud(np.ones((48, 64, 1), np.float32), K)
    with pytest.raises(InputError):
        depth_cloud(np.ones((48, 64), np.float32), K, stride=0)


def test_voxel_downsample_centroids():
    pts = np.array([[0.01, 0.01, 0.01], [0.03, 0.03, 0.03], [0.26, 0.0, 0.0], [np.nan, 0, 0]])
    out = voxel_downsample(pts, 0.05)
    np.testing.assert_allclose(out, [[0.02, 0.02, 0.02], [0.26, 0.0, 0.0]])
    assert voxel_downsample(np.zeros((0, 3)), 0.05).shape == (0, 3)


def test_config_validation():
    with pytest.raises(ValidationError):
        MapConfig(z_min_m=2.0, z_max_m=1.0)
    with pytest.raises(ValidationError):
        MapConfig(unknown_key=1)
    cfg = MapConfig()
    with pytest.raises(ValidationError):
        cfg.resolution_m = 0.1  # frozen
    tree = OccupancyMap3D(cfg).tree
    assert tree.getProbHit() == pytest.approx(0.7) and tree.getProbMiss() == pytest.approx(0.4)
    assert tree.getClampingThresMax() == pytest.approx(0.971, abs=1e-6)


# ------------------------------------------------------------------------------------------ 3-D map


def test_wall_is_occupied_ray_free_behind_unknown():
    m = OccupancyMap3D()
    assert m.insert_cloud(wall_cloud(2.0), np.array([0.0, 0.0, 1.0])) == 6400
    probe = np.array([[2.0, 0.0, 1.0], [2.01, 0.3, 0.5], [1.0, 0.0, 1.0], [0.5, 0.0, 1.0], [1.9, 0.0, 1.0],
                      [2.1, 0.0, 1.0], [3.0, 0.0, 1.0], [-1.0, 0.0, 1.0]])
    expected = [CellState.OCCUPIED, CellState.OCCUPIED, CellState.FREE, CellState.FREE, CellState.FREE,
                CellState.UNKNOWN, CellState.UNKNOWN, CellState.UNKNOWN]
    np.testing.assert_array_equal(m.state(probe), expected)
    n_occ, n_free = m.leaf_counts()
    assert n_occ == 40 * 40  # a 2 m x 2 m wall at 5 cm, one voxel thick
    assert n_free > 0
    occ = m.occupied_centres()
    np.testing.assert_allclose(occ[:, 0], 2.025)  # voxel [2.00, 2.05)


def test_max_range_cuts_rays_and_clears_only():
    m = OccupancyMap3D(MapConfig(max_range_m=1.5))
    m.insert_cloud(wall_cloud(2.0), np.array([0.0, 0.0, 1.0]))
    assert m.leaf_counts()[0] == 0
    np.testing.assert_array_equal(m.state(np.array([[1.0, 0.0, 1.0], [2.0, 0.0, 1.0]])),
                                  [CellState.FREE, CellState.UNKNOWN])


def test_insert_node_and_rebuild_from_corrected_poses():
    depth = np.full((48, 64), 2.0, dtype=np.float32)
    cloud = depth_cloud(depth, K, stride=1, voxel_m=0.025)
    m = OccupancyMap3D()
    m.insert_node(pose(0.0, 0.0, 1.0), cloud)
    assert m.state(np.array([[2.0, 0.0, 1.0]]))[0] == CellState.OCCUPIED
    # the optimiser moved the node 0.5 m forward: the wall must move with it
    m.rebuild([(pose(0.5, 0.0, 1.0), cloud)])
    np.testing.assert_array_equal(m.state(np.array([[2.0, 0.0, 1.0], [2.5, 0.0, 1.0]])),
                                  [CellState.FREE, CellState.OCCUPIED])
    assert m.clouds_inserted == 1
    with pytest.raises(InputError):
        m.insert_node(np.eye(3), cloud)


def _voxel_states(m: OccupancyMap3D) -> tuple[set, set]:
    """(occupied, free) voxel keys at the finest resolution, pruned leaves expanded."""
    from skyscout.slam.mapping import _expand_leaves

    centres, sizes, occupied = m.leaves()

    def keys(sel: np.ndarray) -> set:
        pts = _expand_leaves(centres[sel], sizes[sel], m.resolution_m)
        return set(map(tuple, np.floor(pts / m.resolution_m).astype(int).tolist()))

    return keys(occupied), keys(~occupied)


def _overlapping_views() -> list[tuple[np.ndarray, np.ndarray]]:
    """Six nodes looking at two walls from several places: later rays cross voxels earlier ones hit and the
    other way round, so the voxels' log-odds go up and down (the order of updates matters)."""
    depth = np.full((48, 64), 2.0, dtype=np.float32)
    depth[:, 40:] = 1.2  # a nearer wall on the right half
    cloud = depth_cloud(depth, K, stride=1, voxel_m=0.025)
    return [(pose(x, y, z), cloud) for x, y, z in
            [(0.0, 0.0, 1.0), (0.4, 0.1, 1.0), (0.8, -0.2, 1.1), (1.6, 0.0, 1.0), (1.2, 0.3, 0.9), (0.2, -0.4, 1.0)]]


def test_lazy_batch_insertion_gives_the_leaves_of_one_insertion_per_node():
    nodes = _overlapping_views()
    eager = OccupancyMap3D()
    for T, cloud in nodes:
        eager.insert_node(T, cloud)
    batch = OccupancyMap3D()
    assert batch.insert_nodes(nodes) == eager.points_inserted
    occ, free = _voxel_states(batch)
    assert (occ, free) == _voxel_states(eager)
    # the test sees the order: the views overwrite one another (a wall seen free from behind elsewhere)
    first = OccupancyMap3D()
    first.insert_nodes(nodes[:1])
    assert _voxel_states(first)[0] - occ, "no voxel occupied after the first view was freed later"
    rebuilt = OccupancyMap3D()
    rebuilt.insert_node(pose(3.0, 3.0, 1.0), nodes[0][1])  # gone after the rebuild
    rebuilt.rebuild(nodes)
    assert _voxel_states(rebuilt) == (occ, free)


def test_max_likelihood_keeps_every_voxel_state_and_prunes(tmp_path):
    m = OccupancyMap3D()
    m.insert_nodes(_overlapping_views())
    states, n_leaves = _voxel_states(m), len(m.leaves()[0])
    m.to_max_likelihood()
    assert _voxel_states(m) == states
    assert len(m.leaves()[0]) < n_leaves  # pruned: the leaf cache followed the change
    c = m.config
    values = {round(m.tree.search(p).getOccupancy(), 4) for p in m.occupied_centres()[::50]}
    assert values == {round(c.clamping_max, 4)}
    # save_bt does the same to the tree (OctoMap's writeBinary), and says so through the leaf cache
    again = OccupancyMap3D()
    again.insert_nodes(_overlapping_views())
    before = again.leaves()
    again.save_bt(tmp_path / "map.bt")
    assert again.leaves() is not before and _voxel_states(again) == states
    assert _voxel_states(OccupancyMap3D.load_bt(tmp_path / "map.bt")) == states


def _random_views(seed: int, n: int = 12) -> list[tuple[np.ndarray, np.ndarray]]:
    """Nodes at random positions and headings (yaw, pitch) in a 4 m box, each seeing a noisy, slanted
    depth image: rays in every direction, through each other's voxels, some ending past 1.5 m."""
    rng = np.random.default_rng(seed)
    nodes = []
    for _ in range(n):
        depth = (1.0 + 2.5 * rng.random((48, 64)) ** 2).astype(np.float32)
        depth[:, :32] = np.linspace(0.8, 3.5, 32)[None, :]  # a slanted wall: rays graze voxel borders
        yaw, pitch = rng.uniform(-np.pi, np.pi), rng.uniform(-0.5, 0.5)
        Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        Ry = np.array([[np.cos(pitch), 0.0, np.sin(pitch)], [0.0, 1.0, 0.0], [-np.sin(pitch), 0.0, np.cos(pitch)]])
        T = np.eye(4)
        T[:3, :3] = Rz @ Ry @ R_WORLD_OPTICAL
        T[:3, 3] = rng.uniform([-2.0, -2.0, 0.5], [2.0, 2.0, 1.5])
        nodes.append((T, depth_cloud(depth, K, stride=2, max_range_m=4.0, voxel_m=0.05)))
    return nodes


def _diagonal_rays() -> list[tuple[np.ndarray, np.ndarray]]:
    """Rays along x = y from an origin with x = y: the DDA's next border in x and in y tie at every step,
    so the voxels freed depend on how the tie is broken (OctoMap steps y, then x)."""
    t = np.linspace(0.3, 2.0, 40)
    cloud = np.column_stack([t, t, np.zeros_like(t)])
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.5, 1.0)
    T2 = T.copy()
    T2[:3, 3] = (-0.7, -0.7, 1.2)
    return [(T, cloud), (T2, cloud), (T, -cloud)]


@pytest.mark.parametrize("case, max_range_m", [(0, 4.0), (1, 4.0), (2, 1.5), ("diagonal", 4.0)])
def test_compiled_assembly_gives_octomaps_own_tree(case, max_range_m):
    """The compiled final assembly is OctoMap's map of the same insertions: the same ``.bt`` bytes as
    pyoctomap's insertion + maximum likelihood, and the leaves it hands over are those of a tree walk."""
    nodes = _diagonal_rays() if case == "diagonal" else _random_views(case)
    config = MapConfig(max_range_m=max_range_m)
    reference = OccupancyMap3D(config)
    reference.rebuild(nodes)
    reference.to_max_likelihood()
    fast = OccupancyMap3D(config)
    fast.insert_node(pose(5.0, 5.0, 1.0), nodes[0][1])  # cleared by the rebuild
    assert fast.rebuild_max_likelihood(nodes) == reference.points_inserted
    assert fast.tree.writeBinary() == reference.tree.writeBinary()
    handed = fast.leaves()
    fast._leaves_cache = None  # force the walk
    walked = fast.leaves()
    ia, ib = np.lexsort(handed[0].T), np.lexsort(walked[0].T)
    np.testing.assert_allclose(handed[0][ia], walked[0][ib], atol=1e-5)
    np.testing.assert_array_equal(handed[1][ia], walked[1][ib])
    np.testing.assert_array_equal(handed[2][ia], walked[2][ib])
    assert 0 < handed[2].sum() < len(handed[2])


def test_compiled_assembly_falls_back_to_octomap_and_skips_non_finite_points(caplog):
    nodes = _random_views(3, n=4)
    bad = nodes[1][1].copy()
    bad[::10] = np.nan
    nodes[1] = (nodes[1][0], bad)
    reference = OccupancyMap3D()
    reference.rebuild(nodes)
    reference.to_max_likelihood()
    fast = OccupancyMap3D()
    fast.rebuild_max_likelihood(nodes)
    assert fast.points_skipped == reference.points_skipped == int(np.isnan(bad[:, 0]).sum()) > 0
    assert fast.tree.writeBinary() == reference.tree.writeBinary()
    small = OccupancyMap3D(MapConfig(assembly_max_voxels=1000))  # the box is far bigger: OctoMap inserts
    with caplog.at_level("INFO"):
        small.rebuild_max_likelihood(nodes)
    assert "too big" in caplog.text
    assert small.tree.writeBinary() == reference.tree.writeBinary()
    empty = OccupancyMap3D()
    empty.rebuild_max_likelihood([])
    assert empty.tree.size() == 0 and len(empty.occupied_centres()) == 0
    empty.rebuild_max_likelihood([(pose(0.0, 0.0, 1.0), np.zeros((0, 3))),
                                  (pose(1.0, 0.0, 1.0), np.full((3, 3), np.nan))])
    assert empty.tree.size() == 0 and empty.points_skipped == 3 and empty.points_inserted == 0


def test_bt_round_trip_preserves_occupied_leaves(tmp_path):
    m = OccupancyMap3D()
    m.insert_cloud(wall_cloud(2.0), np.array([0.0, 0.0, 1.0]))
    m.insert_cloud(wall_cloud(1.5)[::3] + [0.0, 0.0, 0.1], np.array([0.0, 0.5, 1.0]))
    path = m.save_bt(tmp_path / "map.bt")
    assert path.read_bytes().startswith(b"# Octomap OcTree binary file")
    assert not list(tmp_path.glob(".*tmp"))
    back = OccupancyMap3D.load_bt(path)
    assert back.resolution_m == pytest.approx(0.05)

    def key_set(a: np.ndarray) -> set[tuple[int, int, int]]:
        return set(map(tuple, np.floor(a / 0.05).astype(int).tolist()))

    assert key_set(back.occupied_centres()) == key_set(m.occupied_centres())
    assert back.leaf_counts()[0] == m.leaf_counts()[0]
    with pytest.raises(InputError):
        OccupancyMap3D.load_bt(tmp_path / "missing.bt")
    (tmp_path / "junk.bt").write_text("not an octomap")
    with pytest.raises(InputError):
        OccupancyMap3D.load_bt(tmp_path / "junk.bt")


def test_bad_clouds_are_counted_or_refused():
    m = OccupancyMap3D()
    pts = wall_cloud(2.0)[:100].copy()
    pts[::10, 1] = np.nan
    assert m.insert_cloud(pts, np.array([0.0, 0.0, 1.0])) == 90
    assert m.points_skipped == 10
    assert m.insert_cloud(np.zeros((0, 3)), np.zeros(3)) == 0
    with pytest.raises(InputError):
        m.insert_cloud(np.zeros((5, 2)), np.zeros(3))
    with pytest.raises(InputError):
        m.insert_cloud(pts, np.array([0.0, np.nan, 1.0]))
    assert m.state(np.array([[np.nan, 0.0, 0.0]]))[0] == CellState.UNKNOWN
    assert OccupancyMap3D().occupied_centres().shape == (0, 3)


# ------------------------------------------------------------------------------------------ 2-D grid


def test_projection_three_valued_and_band():
    m = OccupancyMap3D()
    origin = np.array([0.0, 0.0, 1.0])
    m.insert_cloud(wall_cloud(2.0), origin)
    floor = np.stack(np.meshgrid(np.arange(0.5, 1.5, 0.025), np.arange(-0.3, 0.3, 0.025)), -1).reshape(-1, 2)
    m.insert_cloud(np.column_stack([floor, np.zeros(len(floor))]), origin)
    g = project_grid(m, (0.25, 2.0), bounds_xy_m=(-0.5, -1.5, 3.0, 1.5))
    assert g.origin_xy_m == pytest.approx((-0.5, -1.5)) and g.shape == (60, 70)

    def at(x: float, y: float) -> int:
        r, c = g.index_of(np.array([[x, y]]))[0]
        return int(g.data[r, c])

    assert at(2.02, 0.0) == CellState.OCCUPIED  # the wall
    assert at(1.0, 0.0) == CellState.FREE  # the floor points are below the band: free column, not occupied
    assert at(2.5, 0.0) == CellState.UNKNOWN  # behind the wall
    assert at(-0.4, 0.0) == CellState.UNKNOWN  # behind the camera
    # the floor hits are occupied in a band that includes z = 0
    g0 = project_grid(m, (-0.1, 0.1), bounds_xy_m=(-0.5, -1.5, 3.0, 1.5))
    r, c = g0.index_of(np.array([[1.0, 0.0]]))[0]
    assert g0.data[r, c] == CellState.OCCUPIED
    with pytest.raises(InputError):
        project_grid(m, (1.0, 0.5))
    with pytest.raises(InputError):
        project_grid(OccupancyMap3D(), (0.25, 2.0))


def test_cached_leaves_follow_every_change_and_the_grid_matches_the_box_query():
    """The whole-tree ``leaves()`` is cached (post-flight grid and metrics share one pass): a new cloud, an
    ``insert_occupied`` or a rebuild shows at once; the cache is read-only; the grid projected from it is
    the one of the bounded box query."""
    m = OccupancyMap3D()
    origin = np.array([0.0, 0.0, 1.0])
    m.insert_cloud(wall_cloud(2.0), origin)
    first = m.leaves()
    assert m.leaves() is first and not first[0].flags.writeable
    n_wall = len(m.occupied_centres())
    m.insert_cloud(wall_cloud(3.0) + [0.0, 3.0, 0.0], origin)  # a second wall off to the side
    assert m.leaves() is not first and len(m.occupied_centres()) > n_wall
    m.insert_occupied(np.array([[-1.0, -1.0, 1.0]]))
    assert np.linalg.norm(m.occupied_centres() - [-1.0, -1.0, 1.0], axis=1).min() < 0.05
    g = project_grid(m, (0.25, 2.0))  # from the whole-tree pass
    (x0, y0), (h, w) = g.origin_xy_m, g.shape
    boxed = project_grid(m, (0.25, 2.0), bounds_xy_m=(x0, y0, x0 + w * g.resolution_m, y0 + h * g.resolution_m))
    assert boxed.shape == g.shape and np.array_equal(boxed.data, g.data)  # from the box query
    assert (g.data == CellState.OCCUPIED).sum() > 0 and (g.data == CellState.FREE).sum() > 0
    m.rebuild([])
    assert len(m.occupied_centres()) == 0


def test_projection_cells_match_ground_truth_convention():
    scene = load_scene("room")
    gt = occupancy_grid(scene, 1.0, 0.05)
    m = OccupancyMap3D()
    m.insert_occupied(np.array([[1.23, 0.47, 1.0], [7.0, 6.01, 1.4]]))
    h, w = gt.occupied.shape
    bounds = (gt.origin_xy_m[0], gt.origin_xy_m[1], gt.origin_xy_m[0] + w * 0.05, gt.origin_xy_m[1] + h * 0.05)
    g = project_grid(m, (0.9, 1.5), bounds_xy_m=bounds)
    assert g.shape == gt.occupied.shape and g.origin_xy_m == pytest.approx(gt.origin_xy_m)
    rc = gt.index_of(np.array([[1.23, 0.47], [7.0, 6.01]]))
    np.testing.assert_array_equal(np.argwhere(g.data == CellState.OCCUPIED), rc)
    np.testing.assert_array_equal(g.index_of(np.array([[1.23, 0.47]])), rc[:1])


def test_projection_of_room_surfaces_lies_on_ground_truth_walls():
    scene = load_scene("room")
    gt = occupancy_grid(scene, 1.25, 0.05)  # no horizontal face near 1.2-1.3 m
    m = OccupancyMap3D()
    m.insert_occupied(surface_voxels(scene, 0.05))
    h, w = gt.occupied.shape
    bounds = (gt.origin_xy_m[0], gt.origin_xy_m[1], gt.origin_xy_m[0] + w * 0.05, gt.origin_xy_m[1] + h * 0.05)
    g = project_grid(m, (1.2, 1.3), bounds_xy_m=bounds)
    occ = g.data == CellState.OCCUPIED
    # every projected occupied cell is on, or one cell beside, a ground-truth occupied cell (surface
    # voxels sit on faces, so OctoMap puts them on one side or the other of the face) ...
    dil = cv2.dilate(gt.occupied.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert occ.sum() > 1000 and not (occ & ~dil).any()
    # ... and every ground-truth occupied cell on the boundary of the free interior is found
    border = gt.occupied & cv2.dilate(gt.inside.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    near = cv2.dilate(occ.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert border.sum() > 500 and near[border].all()


def test_grid_rejects_bad_values():
    with pytest.raises(InputError):
        OccupancyGrid2D(np.array([[0, 7]], np.int8), (0.0, 0.0), 0.05)
    with pytest.raises(InputError):
        OccupancyGrid2D(np.zeros(4, np.int8), (0.0, 0.0), 0.05)
    with pytest.raises(InputError):
        OccupancyGrid2D(np.zeros((2, 2), np.int8), (0.0, 0.0), 0.0)


def test_map_server_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    data = rng.choice(np.array([-1, 0, 100], np.int8), size=(37, 53))
    grid = OccupancyGrid2D(data, (-1.25, 3.5), 0.05)
    yml, pgm = save_map_server(grid, tmp_path / "map")
    assert yml.name == "map.yaml" and pgm.name == "map.pgm"
    meta = yaml.safe_load(yml.read_text())
    assert meta["image"] == "map.pgm" and meta["origin"] == [-1.25, 3.5, 0.0] and meta["negate"] == 0
    img = cv2.imread(str(pgm), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint8 and img.shape == (37, 53)
    assert set(np.unique(img)) <= {0, 205, 254}
    # top row of the image is the max-y row of the grid
    np.testing.assert_array_equal(img[0] == 0, data[-1] == 100)
    back = load_map_server(yml)
    np.testing.assert_array_equal(back.data, data)
    assert back.origin_xy_m == pytest.approx(grid.origin_xy_m) and back.resolution_m == pytest.approx(0.05)
    png = save_grid_png(grid, tmp_path / "map.png")
    np.testing.assert_array_equal(cv2.imread(str(png), cv2.IMREAD_UNCHANGED), img)
    assert not list(tmp_path.glob(".*tmp"))
    (tmp_path / "bad.yaml").write_text("image: nothing.pgm\n")
    with pytest.raises(InputError):
        load_map_server(tmp_path / "bad.yaml")
