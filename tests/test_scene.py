"""Scenes: YAML validation, MJCF compilation, textures (corner counts), ground-truth maps."""

from __future__ import annotations

import dataclasses
import math
import os
import re
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402

from skyscout.errors import SceneError  # noqa: E402
from skyscout.sim import textures  # noqa: E402
from skyscout.sim.groundtruth import (  # noqa: E402
    Box3,
    distance_to_boxes,
    object_boxes,
    occupancy_grid,
    surface_voxels,
)
from skyscout.sim.scene import builtin_scenes, load_scene, parse_scene, scene_to_mjcf  # noqa: E402

MIN_CORNERS = 300
OBJECT_KINDS = ("box", "table", "chair", "sofa", "shelf")


@pytest.fixture(scope="module")
def compiled() -> dict:
    """Lazily compiled built-in scenes: name -> (scene, xml, assets, model)."""
    cache: dict = {}

    def get(name: str):
        if name not in cache:
            scene = load_scene(name)
            xml, assets = scene_to_mjcf(scene, seed=0)
            cache[name] = (scene, xml, assets, mujoco.MjModel.from_xml_string(xml, assets))
        return cache[name]

    return get


def _scene(**overrides) -> dict:
    """A minimal valid scene mapping: a 4 m x 4 m floor from (0, 0), no walls, spawn at (3, 3)."""
    data = {"name": "test", "floor": {"size": [4.0, 4.0], "centre": [2.0, 2.0]}, "spawn": {"x": 3.0, "y": 3.0}}
    data.update(overrides)
    return data


def _flat(boxes: list[Box3]) -> list[Box3]:
    """The boxes extruded over all heights (2-D footprints)."""
    return [dataclasses.replace(b, centre=(b.centre[0], b.centre[1], 0.0),
                                half_size=(b.half_size[0], b.half_size[1], 1e3))
            for b in boxes]


def _outline(boxes: list[Box3], step: float = 0.01) -> np.ndarray:
    """(N, 3) points on the footprint outlines of ``boxes`` at z = 0."""
    pts = []
    for b in boxes:
        hx, hy = b.half_size[:2]
        corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy], [hx, hy]])
        for a, c in zip(corners[:-1], corners[1:], strict=True):
            t = np.linspace(0, 1, max(2, int(np.linalg.norm(c - a) / step)))[:, None]
            local = a + t * (c - a)
            cs, sn = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
            world = local @ np.array([[cs, sn], [-sn, cs]]) + np.asarray(b.centre[:2])
            pts.append(np.c_[world, np.zeros(len(world))])
    return np.concatenate(pts)


def _footprint_gap(a: list[Box3], b: list[Box3]) -> float:
    return float(min(distance_to_boxes(_outline(a), _flat(b)).min(), distance_to_boxes(_outline(b), _flat(a)).min()))


def _dense(path: np.ndarray, step: float = 0.01) -> np.ndarray:
    """(N, 2) points along a polyline at about ``step`` spacing."""
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(2, int(np.linalg.norm(b - a) / step))
        out.append(a + np.linspace(0, 1, n)[1:, None] * (b - a))
    return np.concatenate(out)


def _objects(scene) -> dict[str, list[Box3]]:
    """Non-wall objects: surface name -> its boxes."""
    groups: dict[str, list[Box3]] = {}
    for b in object_boxes(scene):
        if b.kind != "wall":
            groups.setdefault(b.surface, []).append(b)
    return groups


# ---------------------------------------------------------------------------------------------
# Loading and compiling
# ---------------------------------------------------------------------------------------------


def test_builtin_scene_names() -> None:
    assert builtin_scenes() == ["door-corridor-end", "door-room-corner", "doors-0.9", "doors-1.0", "doors-1.2",
                                "doors-1.5", "doors-in-a-row", "height-course", "lshape", "room"]


@pytest.mark.parametrize("name", ["room", "lshape", "height-course"])
def test_builtin_scene_compiles(compiled, name: str) -> None:
    scene, xml, assets, model = compiled(name)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    names = [model.geom(i).name for i in range(model.ngeom)]
    assert names[0] == "floor" and names.count("floor") == 1
    assert len(set(names)) == len(names) == len(object_boxes(scene)) + 1
    assert all(re.fullmatch(r"(wall|box|table|chair|sofa|shelf)\d+_[a-z]+\d*", n) for n in names[1:])
    assert set(model.geom_group.tolist()) == {0}
    floor = model.geom("floor")
    assert floor.type[0] == mujoco.mjtGeom.mjGEOM_PLANE and floor.pos[2] == 0.0
    assert model.vis.quality.shadowsize == 0 and model.vis.quality.offsamples == 0
    assert (model.vis.global_.offwidth, model.vis.global_.offheight) == (640, 480)
    assert model.vis.map.znear * model.stat.extent == pytest.approx(0.01, rel=1e-4)
    assert model.vis.map.zfar * model.stat.extent == pytest.approx(60.0, rel=1e-4)
    assert model.nlight >= 2 and not model.light_castshadow.any()
    assert model.ntex == len(assets) and "meshdir" not in xml and "texturedir" not in xml
    assert all(model.mat_texuniform)


@pytest.mark.parametrize("name", ["room", "lshape"])
def test_mjcf_geoms_equal_ground_truth_boxes(compiled, name: str) -> None:
    scene, _, _, model = compiled(name)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    for box in object_boxes(scene):
        gid = model.geom(box.name).id
        geom_corners = data.geom_xpos[gid] + (signs * model.geom_size[gid]) @ data.geom_xmat[gid].reshape(3, 3).T
        c, s = math.cos(box.yaw_rad), math.sin(box.yaw_rad)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        box_corners = np.asarray(box.centre) + (signs * np.asarray(box.half_size)) @ rot.T
        np.testing.assert_allclose(np.sort(np.round(geom_corners, 5), axis=0),
                                   np.sort(np.round(box_corners, 5), axis=0), atol=2e-5)


def test_vehicle_fragments_are_inserted() -> None:
    scene = parse_scene(_scene())
    body = '<body name="quad" pos="3 3 0.3"><freejoint/><geom type="box" size="0.2 0.2 0.05" mass="1.5"/>' \
           '<site name="imu"/></body>'
    act = '<motor name="m0" site="imu" gear="0 0 1 0 0 0" ctrlrange="0 20"/>'
    sensor = '<accelerometer name="acc" site="imu"/>'
    xml, assets = scene_to_mjcf(scene, 0, f"{body}<actuator>{act}</actuator><sensor>{sensor}</sensor>")
    model = mujoco.MjModel.from_xml_string(xml, assets)
    xml2, _ = scene_to_mjcf(scene, 0, vehicle_body=body, vehicle_actuators=act, vehicle_sensors=sensor)
    model2 = mujoco.MjModel.from_xml_string(xml2, assets)
    for m in (model, model2):
        assert m.body("quad").id > 0 and m.nu == 1 and m.nsensor == 1
    with pytest.raises(SceneError, match="vehicle_body"):
        scene_to_mjcf(scene, 0, vehicle_body="<body")


# ---------------------------------------------------------------------------------------------
# Textures
# ---------------------------------------------------------------------------------------------


def _view_poses(scene, count: int, rng: np.random.Generator) -> list[tuple[np.ndarray, float, float]]:
    """Random camera poses inside the reachable interior, >= 0.8 m from every box."""
    boxes = object_boxes(scene)
    grid = occupancy_grid(scene, 1.0, 0.1)
    x0, y0, x1, y1 = scene.floor_bounds()
    poses = []
    while len(poses) < count:
        p = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(0.5, 2.0)])
        r, c = grid.index_of(p[:2])[0]
        if not (0 <= r < grid.inside.shape[0] and 0 <= c < grid.inside.shape[1] and grid.inside[r, c]):
            continue
        if distance_to_boxes(p[None], boxes)[0] < 0.8:
            continue
        poses.append((p, rng.uniform(-180.0, 180.0), rng.uniform(-20.0, 0.0)))
    return poses


def _corner_counts(model: mujoco.MjModel, poses) -> list[int]:
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    counts = []
    with mujoco.Renderer(model, 480, 640) as renderer:
        for position, yaw_deg, elevation_deg in poses:
            yaw, el = math.radians(yaw_deg), math.radians(elevation_deg)
            forward = np.array([math.cos(el) * math.cos(yaw), math.cos(el) * math.sin(yaw), math.sin(el)])
            cam.lookat[:] = position + forward  # free camera sits at lookat - distance * forward
            cam.distance, cam.azimuth, cam.elevation = 1.0, yaw_deg, elevation_deg
            renderer.update_scene(data, cam)
            gray = cv2.cvtColor(renderer.render(), cv2.COLOR_RGB2GRAY)
            corners = cv2.goodFeaturesToTrack(gray, maxCorners=1000, qualityLevel=0.01, minDistance=7)
            counts.append(0 if corners is None else len(corners))
    return counts


@pytest.mark.parametrize("name", ["room", "lshape"])
def test_every_view_has_enough_corners(compiled, name: str) -> None:
    scene, _, _, model = compiled(name)
    poses = _view_poses(scene, 24, np.random.default_rng(7))
    counts = _corner_counts(model, poses)
    worst = int(np.argmin(counts))
    assert min(counts) >= MIN_CORNERS, f"{name}: {counts[worst]} corners at pose {poses[worst]}"


def test_textures_are_seeded_and_distinct(compiled) -> None:
    scene, xml, assets, _ = compiled("room")
    xml_again, assets_again = scene_to_mjcf(scene, seed=0)
    assert xml_again == xml and assets_again == assets
    _, other = scene_to_mjcf(scene, seed=1)
    assert other.keys() == assets.keys()
    assert all(other[k] != assets[k] for k in assets)
    assert len(set(assets.values())) == len(assets)  # every surface has its own texture
    with pytest.raises(SceneError, match="seed"):
        scene_to_mjcf(scene, seed=-1)


def test_texture_is_seamless_and_decodes() -> None:
    img = textures.make_texture((3, 1), "plaster")
    assert img.shape == (textures.TEXTURE_SIZE_PX, textures.TEXTURE_SIZE_PX, 3) and img.dtype == np.uint8
    f = img.astype(float)
    interior_rows = np.abs(np.diff(f, axis=0)).mean()
    interior_cols = np.abs(np.diff(f, axis=1)).mean()
    assert np.abs(f[0] - f[-1]).mean() < 2.0 * interior_rows  # the wrap is like any other row step
    assert np.abs(f[:, 0] - f[:, -1]).mean() < 2.0 * interior_cols
    noise = textures.periodic_noise(np.random.default_rng(0), 64, 1, 8)
    shifted = textures.periodic_noise(np.random.default_rng(0), 64, 1, 8)
    assert np.array_equal(noise, shifted) and abs(noise.mean()) < 1e-9
    decoded = cv2.imdecode(np.frombuffer(textures.encode_png(img), np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    assert np.array_equal(decoded, img)
    assert not np.array_equal(textures.make_texture((3, 2), "plaster"), img)


# ---------------------------------------------------------------------------------------------
# Built-in scene contents
# ---------------------------------------------------------------------------------------------


def test_room_contents() -> None:
    scene = load_scene("room")
    objects = _objects(scene)
    assert len(objects) >= 8
    heights = sorted(t.height for t in scene.tables)
    assert 0.8 in heights and 1.0 in heights
    assert scene.chairs and scene.sofas and scene.shelves and scene.boxes
    doors = [b for b in scene.boxes if b.material == "door"]
    assert len(doors) == 1 and sorted(doors[0].size)[1:] == [0.9, 2.0]
    assert any(op.width == 0.9 and op.top == 2.0 for w in scene.walls for op in w.openings)
    boxes = object_boxes(scene)
    spawn = np.array([[scene.spawn.x, scene.spawn.y, 0.0]])
    assert distance_to_boxes(spawn, _flat(boxes))[0] >= 1.0
    grid = occupancy_grid(scene, 1.0, 0.05)
    area = grid.inside.sum() * grid.resolution_m**2
    assert 75.0 < area < 12.0 * 7.5  # the closed room minus furniture


@pytest.mark.parametrize("name", ["room", "lshape"])
def test_corridors_between_objects(name: str) -> None:
    scene = load_scene(name)
    walls = [b for b in object_boxes(scene) if b.kind == "wall"]
    objects = {k: v for k, v in _objects(scene).items() if v[0].material != "door"}
    keys = sorted(objects)
    for i, a in enumerate(keys):
        for b in keys[i + 1:]:
            assert _footprint_gap(objects[a], objects[b]) >= 1.2, (a, b)
        wall_gap = _footprint_gap(objects[a], walls)
        assert wall_gap <= 0.01 or wall_gap >= 1.2, (a, wall_gap)


@pytest.mark.parametrize("name", ["room", "lshape"])
def test_survey_paths_are_clear(name: str) -> None:
    scene = load_scene(name)
    path = scene.path("survey")
    assert np.array_equal(path[0], [scene.spawn.x, scene.spawn.y])
    pts = _dense(path)
    clearance = distance_to_boxes(np.c_[pts, np.zeros(len(pts))], _flat(object_boxes(scene)))
    assert clearance.min() >= 0.5


def test_lshape_dimensions() -> None:
    scene = load_scene("lshape")
    grid = occupancy_grid(scene, 2.0, 0.05)
    xs, ys = grid.cell_centres()
    cols, rows = np.nonzero(grid.inside.any(axis=0))[0], np.nonzero(grid.inside.any(axis=1))[0]
    assert xs[cols[-1]] - xs[cols[0]] + 0.05 == pytest.approx(17.5, abs=0.06)
    assert ys[rows[-1]] - ys[rows[0]] + 0.05 == pytest.approx(10.0, abs=0.06)
    narrow = grid.inside[:, np.argmin(np.abs(xs - 2.0))].sum() * 0.05
    wide = grid.inside[:, np.argmin(np.abs(xs - 16.0))].sum() * 0.05
    assert narrow == pytest.approx(6.0, abs=0.06) and wide == pytest.approx(10.0, abs=0.06)
    assert len(_objects(scene)) >= 6


def test_height_course_zigzag_passes_over_tables() -> None:
    scene = load_scene("height-course")
    path = scene.path("zigzag")
    assert np.array_equal(path[0], [0.0, 0.0]) and (scene.spawn.x, scene.spawn.y, scene.spawn.yaw_deg) == (0, 0, 0)
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert length == pytest.approx(30.0, rel=0.01)
    assert len(np.unique(np.sign(np.diff(path[:, 1])))) == 2  # legs alternate in y
    pts = _dense(path, 0.005)
    tops = [b for b in object_boxes(scene) if b.part == "top"]
    heights = sorted(round(b.centre[2] + b.half_size[2], 3) for b in tops)
    assert heights == [0.8, 1.0]
    for top in tops:
        over = sum(top.contains_xy(x, y) for x, y in pts) * 0.005
        assert over >= 1.0, (top.name, over)
    x0, y0, x1, y1 = scene.floor_bounds()
    assert (x1 - x0, y1 - y0) == (40.0, 20.0)


def test_load_scene_from_path_equals_builtin(tmp_path: Path) -> None:
    room = load_scene("room")
    file = tmp_path / "copy.yaml"
    file.write_text(yaml.safe_dump(room.model_dump(mode="json")))
    assert load_scene(file) == room
    assert load_scene(str(file)) == room


# ---------------------------------------------------------------------------------------------
# Ground truth
# ---------------------------------------------------------------------------------------------


def test_occupancy_grid_of_one_box() -> None:
    scene = parse_scene(_scene(boxes=[{"centre": [1.0, 1.0, 0.5], "size": [0.4, 0.2, 1.0]}]))
    grid = occupancy_grid(scene, 0.5, 0.1)
    assert grid.origin_xy_m == pytest.approx((0.0, 0.0)) and grid.occupied.shape == (40, 40)
    expected = np.zeros((40, 40), dtype=bool)
    expected[9:11, 8:12] = True  # rows: y centres 0.95, 1.05; cols: x centres 0.85 .. 1.15
    assert np.array_equal(grid.occupied, expected)
    assert np.array_equal(grid.inside, ~expected)
    assert not occupancy_grid(scene, 1.2, 0.1).occupied.any()  # above the box
    assert not occupancy_grid(scene, -0.2, 0.1).occupied.any()  # the floor is not an obstacle


def test_occupancy_grid_of_a_yawed_box() -> None:
    box = {"centre": [2.0, 2.0, 0.5], "size": [1.2, 0.3, 1.0], "yaw_deg": 30.0}
    grid = occupancy_grid(parse_scene(_scene(boxes=[box], spawn={"x": 0.5, "y": 0.5})), 0.5, 0.02)
    xs, ys = grid.cell_centres()
    gx, gy = np.meshgrid(xs, ys)
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    u, v = c * (gx - 2) + s * (gy - 2), -s * (gx - 2) + c * (gy - 2)
    expected = (np.abs(u) <= 0.6) & (np.abs(v) <= 0.15)
    assert np.array_equal(grid.occupied, expected)
    assert grid.occupied.sum() * 0.02**2 == pytest.approx(1.2 * 0.3, rel=0.05)
    assert grid.occupied[tuple(grid.index_of([2.0 + 0.55 * c, 2.0 + 0.55 * s])[0])]  # near the end of the long axis
    assert not grid.occupied[tuple(grid.index_of([2.5, 2.0])[0])]  # inside the axis-aligned box, outside the yawed one


def test_inside_mask_is_the_walled_interior() -> None:
    walls = [{"start": [-0.1, -0.1], "end": [4.1, -0.1]}, {"start": [4.1, -0.1], "end": [4.1, 4.1]},
             {"start": [4.1, 4.1], "end": [-0.1, 4.1]}, {"start": [-0.1, 4.1], "end": [-0.1, -0.1]}]
    floor = {"size": [6.0, 6.0], "centre": [2.0, 2.0]}
    scene = parse_scene(_scene(floor=floor, walls=walls, boxes=[{"centre": [1.0, 1.0, 0.5], "size": [1.0, 1.0, 1.0]}]))
    grid = occupancy_grid(scene, 1.0, 0.05)
    assert grid.inside.sum() * 0.05**2 == pytest.approx(16.0 - 1.0)
    assert not (grid.inside & grid.occupied).any()
    assert not grid.inside[tuple(grid.index_of([4.5, 2.0])[0])]  # outside the walls: free but not reachable
    assert not grid.occupied[tuple(grid.index_of([4.5, 2.0])[0])]
    assert grid.occupied[tuple(grid.index_of([4.1, 2.0])[0])]
    above = occupancy_grid(scene, 3.0, 0.05)  # over the walls everything connects
    assert above.inside.all()


@pytest.mark.parametrize("yaw_deg", [0.0, 25.0])
def test_surface_voxels_of_one_box(yaw_deg: float) -> None:
    res = 0.05
    box = {"centre": [2.0, 2.0, 0.6], "size": [0.8, 0.5, 0.4], "yaw_deg": yaw_deg}
    scene = parse_scene(_scene(boxes=[box]))
    vox = surface_voxels(scene, res)
    assert vox.ndim == 2 and vox.shape[1] == 3 and len(np.unique(vox, axis=0)) == len(vox)
    (b,) = object_boxes(scene)
    c, s = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    half = np.asarray(b.half_size)
    local = (vox - np.asarray(b.centre)) @ rot
    outside = np.linalg.norm(np.maximum(np.abs(local) - half, 0), axis=1)
    inside = np.min(half - np.abs(local), axis=1)
    surface_distance = np.where(outside > 0, outside, np.maximum(inside, 0))
    assert surface_distance.max() <= math.sqrt(3) / 2 * res + 1e-9
    # every face is covered: each point of each face has a voxel within half a voxel diagonal
    for axis in range(3):
        for sign in (-1, 1):
            u, v = (k for k in range(3) if k != axis)
            gu, gv = np.meshgrid(np.linspace(-half[u], half[u], 9), np.linspace(-half[v], half[v], 9))
            face = np.zeros((gu.size, 3))
            face[:, u], face[:, v], face[:, axis] = gu.ravel(), gv.ravel(), sign * half[axis]
            world = face @ rot.T + np.asarray(b.centre)
            nearest = np.min(np.linalg.norm(world[:, None, :] - vox[None, :, :], axis=2), axis=1)
            assert nearest.max() <= math.sqrt(3) / 2 * res + 1e-9, (axis, sign)
    with_floor = surface_voxels(scene, res, include_floor=True)
    floor_layer = with_floor[np.isclose(with_floor[:, 2], 0.0)]
    assert len(floor_layer) == pytest.approx((4.0 / res + 1) ** 2, rel=0.01)


def test_surface_voxels_of_builtin_room_is_vectorised_and_sane() -> None:
    scene = load_scene("room")
    vox = surface_voxels(scene, 0.05)
    assert len(vox) > 10_000
    assert vox[:, 2].min() >= 0.0 and vox[:, 2].max() <= 2.7 + 1e-9
    assert distance_to_boxes(vox, object_boxes(scene)).max() <= math.sqrt(3) / 2 * 0.05 + 1e-9


# ---------------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------------


def test_unknown_scene_name_lists_builtins() -> None:
    with pytest.raises(SceneError, match=r"unknown scene 'office'.*height-course, lshape, room"):
        load_scene("office")


def test_missing_file() -> None:
    with pytest.raises(SceneError, match="not found"):
        load_scene("/nonexistent/dir/scene.yaml")


def test_yaml_that_is_a_list(tmp_path: Path) -> None:
    file = tmp_path / "list.yaml"
    file.write_text("- 1\n- 2\n")
    with pytest.raises(SceneError, match=r"scene list\.yaml: the top level must be a mapping"):
        load_scene(file)


def test_invalid_yaml(tmp_path: Path) -> None:
    file = tmp_path / "broken.yaml"
    file.write_text("name: [unclosed\n")
    with pytest.raises(SceneError, match="invalid YAML"):
        load_scene(file)


def test_negative_wall_thickness_names_the_field(tmp_path: Path) -> None:
    data = _scene(walls=[{"start": [0, 0], "end": [4, 0]}, {"start": [0, 4], "end": [4, 4], "thickness": -0.1}])
    file = tmp_path / "bad.yaml"
    file.write_text(yaml.safe_dump(data))
    with pytest.raises(SceneError, match=r"^scene bad\.yaml: walls\[1\]\.thickness must be > 0$"):
        load_scene(file)


@pytest.mark.parametrize(
    ("overrides", "pattern"),
    [
        ({"colour": "red"}, r"colour is not a known key"),
        ({"boxes": [{"centre": [1, 1, 0.5], "size": [1, 1, 1], "color": "red"}]},
         r"boxes\[0\]\.color is not a known key"),
        ({"boxes": [{"centre": [1, 1, 0.5], "size": [1, 0, 1]}]}, r"boxes\[0\]\.size\[1\] must be > 0"),
        ({"boxes": [{"centre": [1, float("nan"), 0.5], "size": [1, 1, 1]}]},
         r"boxes\[0\]\.centre\[1\] must be a finite"),
        ({"tables": [{"centre": [1, 1], "top_size": [1, 1], "height": float("nan")}]},
         r"tables\[0\]\.height must be a finite"),
        ({"floor": {"size": [4, -4]}}, r"floor\.size\[1\] must be > 0"),
        ({"wall_height_m": 0}, r"wall_height_m must be > 0"),
        ({"boxes": [{"centre": [3, 3, 0.5], "size": [1, 1, 1]}]}, r"spawn \(3\.0, 3\.0\) is inside boxes\[0\]"),
        ({"chairs": [{"centre": [3.1, 2.9]}]}, r"spawn .* is inside chairs\[0\]"),
        ({"spawn": {"x": 9.0, "y": 1.0}}, r"spawn .* outside the floor"),
        ({"walls": [{"start": [0, 0], "end": [2, 0], "openings": [{"offset": 1.5, "width": 0.9, "top": 2}]}]},
         r"walls\[0\]: openings\[0\] .* exceeds the wall length"),
        ({"walls": [{"start": [0, 0], "end": [0, 0]}]}, r"walls\[0\]: start and end must differ"),
        ({"walls": [{"start": [0, 0], "end": [2, 0], "material": "gold"}]},
         r"walls\[0\]\.material: unknown material 'gold'"),
        ({"paths": {"p": [[0, 0]]}}, r"paths\.p"),
        ({"name": "x", "spawn": None}, r"spawn"),
    ],
)
def test_bad_scene_names_the_field(overrides: dict, pattern: str) -> None:
    with pytest.raises(SceneError, match=pattern):
        parse_scene(_scene(**overrides), "t.yaml")


def test_missing_required_field() -> None:
    data = _scene()
    del data["floor"]
    with pytest.raises(SceneError, match=r"scene t\.yaml: floor is required"):
        parse_scene(data, "t.yaml")


def test_wall_opening_splits_the_wall() -> None:
    wall = {"start": [0, 0], "end": [4, 0], "thickness": 0.2, "height": 2.5,
            "openings": [{"offset": 1.0, "width": 1.0, "bottom": 0.5, "top": 2.0}]}
    scene = parse_scene(_scene(walls=[wall], spawn={"x": 2.0, "y": 2.0}))
    parts = {b.part: b for b in object_boxes(scene)}
    assert sorted(parts) == ["seg0", "seg1", "seg2", "seg3"]  # left, below, above, right
    left, below, above, right = (parts[f"seg{k}"] for k in range(4))
    assert left.centre[0] - left.half_size[0] == pytest.approx(-0.1)
    assert left.centre[0] + left.half_size[0] == pytest.approx(1.0)
    assert below.centre[2] + below.half_size[2] == pytest.approx(0.5)
    assert above.centre[2] - above.half_size[2] == pytest.approx(2.0)
    assert above.centre[2] + above.half_size[2] == pytest.approx(2.5)
    assert right.centre[0] + right.half_size[0] == pytest.approx(4.1)
    grid = occupancy_grid(scene, 1.0, 0.05)
    assert not grid.occupied[tuple(grid.index_of([1.5, 0.0])[0])]  # through the opening
    assert grid.occupied[tuple(grid.index_of([0.5, 0.0])[0])]
    assert occupancy_grid(scene, 0.25, 0.05).occupied[tuple(grid.index_of([1.5, 0.0])[0])]  # below the opening


def test_docs_example_is_valid() -> None:
    text = (Path(__file__).resolve().parents[1] / "docs" / "scenes.md").read_text(encoding="utf-8")
    example = re.search(r"```yaml\n(.*?)```", text, re.S)
    assert example is not None
    scene = parse_scene(yaml.safe_load(example.group(1)), "docs example")
    xml, assets = scene_to_mjcf(scene, seed=5)
    model = mujoco.MjModel.from_xml_string(xml, assets)
    assert model.ngeom == len(object_boxes(scene)) + 1
    assert model.geom("wall0_seg2").id > 0  # the wall above the door
