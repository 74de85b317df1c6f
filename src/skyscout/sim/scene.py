"""Indoor scenes: a small YAML format, its validation, and its compilation to boxes and MJCF.

World frame: ENU, z up, floor top at z = 0, metres; yaws are degrees in YAML and radians in code.
Every scene object compiles to oriented boxes (``Box3``, yawed about z); ``object_boxes`` is the single
source both the MJCF (``scene_to_mjcf``) and the ground-truth maps (``skyscout.sim.groundtruth``) are
built from, so they cannot disagree. The format is documented in docs/scenes.md.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from skyscout.errors import SceneError
from skyscout.geometry import matrix_to_quat_wxyz
from skyscout.sim import textures

log = logging.getLogger(__name__)

_SCENE_PACKAGE = "skyscout.sim"
_SCENE_DIR = "scenes"


# ----------------------------------------------------------------------------------------------
# YAML schema
# ----------------------------------------------------------------------------------------------


def _check_material(name: str) -> str:
    if name not in textures.material_names():
        raise ValueError(f"unknown material {name!r} (known: {', '.join(textures.material_names())})")
    return name


Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Size2 = tuple[Positive, Positive]
Size3 = tuple[Positive, Positive, Positive]
Material = Annotated[str, AfterValidator(_check_material)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, validate_default=True)


class Floor(_Model):
    """The floor rectangle, top surface at z = 0: ``size`` (x, y) metres centred on ``centre`` (x, y)."""

    size: Size2
    centre: Vec2 = (0.0, 0.0)
    material: Material = "floor"


class Opening(_Model):
    """A rectangular hole in a wall: ``offset`` metres from the wall start to the hole's near edge,
    ``width`` along the wall, from z = ``bottom`` to z = ``top`` (a door: bottom 0)."""

    offset: NonNegative
    width: Positive
    bottom: NonNegative = 0.0
    top: Positive

    @model_validator(mode="after")
    def _bottom_below_top(self) -> Opening:
        if self.bottom >= self.top:
            raise ValueError(f"bottom ({self.bottom}) must be below top ({self.top})")
        return self


class Wall(_Model):
    """A straight wall centred on the segment ``start`` -> ``end`` (x, y), extended by thickness / 2
    beyond both ends so that walls meeting at a corner close it."""

    start: Vec2
    end: Vec2
    thickness: Positive = 0.2
    height: Positive | None = None  # None: the scene's wall_height_m
    material: Material = "plaster"
    openings: tuple[Opening, ...] = ()

    @property
    def length(self) -> float:
        """Length of the centre segment, metres."""
        return math.dist(self.start, self.end)

    @model_validator(mode="after")
    def _openings_fit(self) -> Wall:
        if self.length <= 1e-6:
            raise ValueError("start and end must differ (zero-length wall)")
        ordered = sorted(enumerate(self.openings), key=lambda item: item[1].offset)
        previous_end = -math.inf
        for j, op in ordered:
            if op.offset + op.width > self.length + 1e-9:
                raise ValueError(
                    f"openings[{j}] (offset {op.offset} + width {op.width}) exceeds the wall length {self.length:.3f}"
                )
            if op.offset < previous_end - 1e-9:
                raise ValueError(f"openings[{j}] overlaps another opening")
            previous_end = op.offset + op.width
        return self


class BoxObject(_Model):
    """A free box: ``centre`` (x, y, z) and full ``size`` (x, y, z) in its own yawed frame."""

    centre: Vec3
    size: Size3
    yaw_deg: float = 0.0
    material: Material = "cardboard"


class Table(_Model):
    """A table standing on the floor: a top of ``top_size`` (x, y) at ``height`` plus 4 legs."""

    centre: Vec2
    top_size: Size2
    height: Positive
    yaw_deg: float = 0.0
    top_thickness: Positive = 0.04
    leg_width: Positive = 0.05
    material: Material = "wood"

    @model_validator(mode="after")
    def _proportions(self) -> Table:
        if self.height <= self.top_thickness:
            raise ValueError(f"height ({self.height}) must exceed top_thickness ({self.top_thickness})")
        if min(self.top_size) < 2 * self.leg_width + 0.06:
            raise ValueError(f"top_size must be at least 2 * leg_width + 0.06 = {2 * self.leg_width + 0.06:.3f}")
        return self


class Chair(_Model):
    """A chair facing local +x: a seat of ``seat_size`` at ``seat_height``, 4 legs, a backrest up to
    ``back_height``."""

    centre: Vec2
    yaw_deg: float = 0.0
    seat_size: Size2 = (0.45, 0.45)
    seat_height: Positive = 0.46
    back_height: Positive = 0.9
    material: Material = "wood"

    @model_validator(mode="after")
    def _proportions(self) -> Chair:
        if self.seat_height <= 0.05:
            raise ValueError("seat_height must be > 0.05")
        if self.back_height <= self.seat_height:
            raise ValueError(f"back_height ({self.back_height}) must exceed seat_height ({self.seat_height})")
        if min(self.seat_size) < 0.15:
            raise ValueError("seat_size must be at least 0.15 m")
        return self


class Sofa(_Model):
    """A sofa facing local +y: ``size`` = (length x, depth y, total height); seat, back, two arms."""

    centre: Vec2
    size: Size3 = (2.0, 0.9, 0.85)
    yaw_deg: float = 0.0
    seat_height: Positive = 0.45
    material: Material = "fabric"

    @model_validator(mode="after")
    def _proportions(self) -> Sofa:
        if self.size[2] <= self.seat_height + 0.05:
            raise ValueError(f"size[2] ({self.size[2]}) must exceed seat_height + 0.05")
        if self.size[0] < 0.6 or self.size[1] < 0.4:
            raise ValueError("size must be at least 0.6 m long and 0.4 m deep")
        return self


class Shelf(_Model):
    """An open shelf facing local +y: ``size`` = (width x, depth y, height), ``levels`` compartments."""

    centre: Vec2
    size: Size3 = (1.2, 0.4, 1.8)
    levels: int = Field(4, ge=1, le=12)
    yaw_deg: float = 0.0
    material: Material = "wood"

    @model_validator(mode="after")
    def _proportions(self) -> Shelf:
        if self.size[0] < 0.2 or self.size[1] < 0.1:
            raise ValueError("size must be at least 0.2 m wide and 0.1 m deep")
        if self.size[2] < 0.1 + 0.05 * self.levels:
            raise ValueError(f"size[2] is too small for {self.levels} levels")
        return self


class Spawn(_Model):
    """Where the vehicle starts: on the floor at (x, y), heading ``yaw_deg`` (0 = +x, 90 = +y)."""

    x: float
    y: float
    yaw_deg: float = 0.0


Polyline = Annotated[tuple[Vec2, ...], Field(min_length=2)]


class Scene(_Model):
    """A whole scene; see docs/scenes.md. Build it with ``load_scene`` or ``parse_scene``."""

    name: Annotated[str, Field(min_length=1)]
    floor: Floor
    wall_height_m: Positive = 2.7
    walls: tuple[Wall, ...] = ()
    boxes: tuple[BoxObject, ...] = ()
    tables: tuple[Table, ...] = ()
    chairs: tuple[Chair, ...] = ()
    sofas: tuple[Sofa, ...] = ()
    shelves: tuple[Shelf, ...] = ()
    spawn: Spawn
    paths: dict[str, Polyline] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _consistent(self) -> Scene:
        for i, wall in enumerate(self.walls):
            height = wall.height or self.wall_height_m
            for j, op in enumerate(wall.openings):
                if op.bottom >= height:
                    raise ValueError(
                        f"walls[{i}].openings[{j}].bottom ({op.bottom}) must be below the wall top ({height})")
        _check_spawn(self)
        return self

    def path(self, name: str) -> np.ndarray:
        """(N, 2) world x, y points of the named path, metres."""
        if name not in self.paths:
            raise SceneError(f"scene {self.name}: no path {name!r} (paths: {', '.join(sorted(self.paths)) or 'none'})")
        return np.asarray(self.paths[name], dtype=np.float64)

    def floor_bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the floor rectangle, metres."""
        (cx, cy), (sx, sy) = self.floor.centre, self.floor.size
        return (cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2)


# ----------------------------------------------------------------------------------------------
# Compilation to boxes
# ----------------------------------------------------------------------------------------------

#: YAML list name of each object kind (also the order in which ``object_boxes`` lists them)
_KIND_FIELDS = (("wall", "walls"), ("box", "boxes"), ("table", "tables"), ("chair", "chairs"), ("sofa", "sofas"),
                ("shelf", "shelves"))


@dataclass(frozen=True)
class Box3:
    """A solid box of the scene, yawed about the world z axis.

    ``centre`` world (x, y, z) metres; ``half_size`` (x, y, z) half extents metres in the box frame, which
    is the world frame rotated by ``yaw_rad`` about z. ``name`` is the MJCF geom name
    ``"<kind><index>_<part>"``; ``surface`` names the textured surface (one per scene object).
    """

    name: str
    kind: str
    index: int
    part: str
    centre: tuple[float, float, float]
    half_size: tuple[float, float, float]
    yaw_rad: float
    material: str

    @property
    def surface(self) -> str:
        """Texture surface name shared by all parts of one object, e.g. ``"table1"``."""
        return f"{self.kind}{self.index}"

    @property
    def field(self) -> str:
        """The YAML field that produced this box, e.g. ``"tables[1]"``."""
        return f"{dict(_KIND_FIELDS)[self.kind]}[{self.index}]"

    def contains_xy(self, x: float, y: float) -> bool:
        """True if the world point (x, y) lies inside the box footprint (closed)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        dx, dy = x - self.centre[0], y - self.centre[1]
        return abs(c * dx + s * dy) <= self.half_size[0] and abs(-s * dx + c * dy) <= self.half_size[1]


_Part = tuple[str, tuple[float, float, float], tuple[float, float, float]]  # name, local centre, half size


def _place(kind: str, index: int, centre_xy: Vec2, yaw_deg: float, parts: list[_Part], material: str) -> list[Box3]:
    """Parts given in the object frame (origin at (centre_xy, floor), yawed) -> world boxes."""
    yaw = math.radians(yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    boxes = []
    for part, (lx, ly, lz), half in parts:
        centre = (centre_xy[0] + c * lx - s * ly, centre_xy[1] + s * lx + c * ly, lz)
        boxes.append(Box3(f"{kind}{index}_{part}", kind, index, part, centre, half, yaw, material))
    return boxes


def _wall_boxes(index: int, wall: Wall, default_height: float) -> list[Box3]:
    """A wall split into full-height pieces and pieces below / above each opening."""
    height = wall.height or default_height
    t = wall.thickness
    pieces = []  # (s0, s1, z0, z1) along the wall from its start
    cursor = -t / 2
    for op in sorted(wall.openings, key=lambda o: o.offset):
        if op.offset > cursor + 1e-9:
            pieces.append((cursor, op.offset, 0.0, height))
        if op.bottom > 1e-9:
            pieces.append((op.offset, op.offset + op.width, 0.0, op.bottom))
        if op.top < height - 1e-9:
            pieces.append((op.offset, op.offset + op.width, op.top, height))
        cursor = op.offset + op.width
    if wall.length + t / 2 > cursor + 1e-9:
        pieces.append((cursor, wall.length + t / 2, 0.0, height))
    dx, dy = wall.end[0] - wall.start[0], wall.end[1] - wall.start[1]
    yaw_deg = math.degrees(math.atan2(dy, dx))
    parts = [(f"seg{j}", ((s0 + s1) / 2, 0.0, (z0 + z1) / 2), ((s1 - s0) / 2, t / 2, (z1 - z0) / 2))
             for j, (s0, s1, z0, z1) in enumerate(pieces)]
    return _place("wall", index, wall.start, yaw_deg, parts, wall.material)


def _free_box(index: int, box: BoxObject) -> list[Box3]:
    half = (box.size[0] / 2, box.size[1] / 2, box.size[2] / 2)
    return [Box3(f"box{index}_body", "box", index, "body", box.centre, half, math.radians(box.yaw_deg), box.material)]


def _legs(prefix: str, sx: float, sy: float, leg: float, inset: float, leg_top: float) -> list[_Part]:
    """Four square legs of side ``leg`` under a sx x sy rectangle, from the floor to ``leg_top``."""
    ox, oy = sx / 2 - inset - leg / 2, sy / 2 - inset - leg / 2
    corners = ((ox, oy), (-ox, oy), (-ox, -oy), (ox, -oy))
    return [(f"{prefix}{k}", (x, y, leg_top / 2), (leg / 2, leg / 2, leg_top / 2)) for k, (x, y) in enumerate(corners)]


def _table_boxes(index: int, table: Table) -> list[Box3]:
    (sx, sy), h, th = table.top_size, table.height, table.top_thickness
    parts: list[_Part] = [("top", (0.0, 0.0, h - th / 2), (sx / 2, sy / 2, th / 2))]
    parts += _legs("leg", sx, sy, table.leg_width, 0.03, h - th)
    return _place("table", index, table.centre, table.yaw_deg, parts, table.material)


def _chair_boxes(index: int, chair: Chair) -> list[Box3]:
    (sx, sy), sh, bh = chair.seat_size, chair.seat_height, chair.back_height
    seat_t, back_t, leg = 0.04, 0.04, 0.04
    parts: list[_Part] = [("seat", (0.0, 0.0, sh - seat_t / 2), (sx / 2, sy / 2, seat_t / 2))]
    parts += _legs("leg", sx, sy, leg, 0.0, sh - seat_t)
    parts.append(("back", (-sx / 2 + back_t / 2, 0.0, (sh + bh) / 2), (back_t / 2, sy / 2, (bh - sh) / 2)))
    return _place("chair", index, chair.centre, chair.yaw_deg, parts, chair.material)


def _sofa_boxes(index: int, sofa: Sofa) -> list[Box3]:
    (length, depth, height), sh = sofa.size, sofa.seat_height
    back_t, arm_w = min(0.2, depth / 3), min(0.18, length / 6)
    arm_top = min(sh + 0.2, height)
    parts: list[_Part] = [
        ("seat", (0.0, 0.0, sh / 2), (length / 2, depth / 2, sh / 2)),
        ("back", (0.0, -depth / 2 + back_t / 2, (sh + height) / 2), (length / 2, back_t / 2, (height - sh) / 2)),
    ]
    arm_half = (arm_w / 2, (depth - back_t) / 2, (arm_top - sh) / 2)
    for k, sign in enumerate((1.0, -1.0)):
        parts.append((f"arm{k}", (sign * (length / 2 - arm_w / 2), back_t / 2, (sh + arm_top) / 2), arm_half))
    return _place("sofa", index, sofa.centre, sofa.yaw_deg, parts, sofa.material)


def _shelf_boxes(index: int, shelf: Shelf) -> list[Box3]:
    (w, d, h), pt, back_t, base = shelf.size, 0.03, 0.01, 0.05
    parts: list[_Part] = [(f"side{k}", (sign * (w / 2 - pt / 2), 0.0, h / 2), (pt / 2, d / 2, h / 2))
                          for k, sign in enumerate((1.0, -1.0))]
    inner = w / 2 - pt
    step = (h - base - pt) / shelf.levels
    for k in range(shelf.levels + 1):
        parts.append((f"board{k}", (0.0, back_t / 2, base + k * step + pt / 2), (inner, d / 2 - back_t / 2, pt / 2)))
    parts.append(("back", (0.0, -d / 2 + back_t / 2, h / 2), (inner, back_t / 2, h / 2)))
    return _place("shelf", index, shelf.centre, shelf.yaw_deg, parts, shelf.material)


def object_boxes(scene: Scene) -> list[Box3]:
    """Every solid box of the scene (walls, boxes, tables, chairs, sofas, shelves; not the floor).

    Order: walls, boxes, tables, chairs, sofas, shelves, each in YAML order, parts in a fixed order.
    """
    out: list[Box3] = []
    for i, wall in enumerate(scene.walls):
        out += _wall_boxes(i, wall, scene.wall_height_m)
    compilers = ((scene.boxes, _free_box), (scene.tables, _table_boxes), (scene.chairs, _chair_boxes),
                 (scene.sofas, _sofa_boxes), (scene.shelves, _shelf_boxes))
    for items, compile_one in compilers:
        for i, item in enumerate(items):
            out += compile_one(i, item)  # type: ignore[arg-type]  # each kind with its own compiler
    return out


def surfaces(scene: Scene) -> list[tuple[str, str]]:
    """(surface name, material) of every textured surface: ``floor`` first, then one per object.

    The position in this list is the surface index that seeds the surface's texture.
    """
    out = [("floor", scene.floor.material)]
    seen = set()
    for box in object_boxes(scene):
        if box.surface not in seen:
            seen.add(box.surface)
            out.append((box.surface, box.material))
    return out


def _check_spawn(scene: Scene) -> None:
    x, y = scene.spawn.x, scene.spawn.y
    x0, y0, x1, y1 = scene.floor_bounds()
    if not (x0 < x < x1 and y0 < y < y1):
        raise ValueError(f"spawn ({x}, {y}) lies outside the floor [{x0}, {x1}] x [{y0}, {y1}]")
    for box in object_boxes(scene):
        if box.contains_xy(x, y):
            raise ValueError(f"spawn ({x}, {y}) is inside {box.field} (geom {box.name})")


# ----------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------


def _loc(loc: tuple[Any, ...]) -> str:
    text = ""
    for item in loc:
        text += f"[{item}]" if isinstance(item, int) else (f".{item}" if text else str(item))
    return text


def _describe(error: Any) -> str:
    """One pydantic error -> 'walls[2].thickness must be > 0'."""
    kind, loc = error["type"], _loc(error["loc"])
    ctx = {k: f"{v:g}" if isinstance(v, float) else v for k, v in (error.get("ctx") or {}).items()}
    templates = {
        "greater_than": "must be > {gt}",
        "greater_than_equal": "must be >= {ge}",
        "less_than": "must be < {lt}",
        "less_than_equal": "must be <= {le}",
        "extra_forbidden": "is not a known key",
        "missing": "is required",
        "finite_number": "must be a finite number (not NaN or inf)",
    }
    if kind in templates:
        text = templates[kind].format(**ctx)
    elif kind == "value_error":
        text = str(ctx.get("error", error["msg"]))
    else:
        text = error["msg"][:1].lower() + error["msg"][1:]
    if not loc:
        return text
    return f"{loc} {text}" if kind in templates else f"{loc}: {text}"


def parse_scene(data: Any, source: str = "<dict>") -> Scene:
    """Validate a parsed YAML mapping into a ``Scene``; ``source`` names it in error messages."""
    if not isinstance(data, dict):
        raise SceneError(f"scene {source}: the top level must be a mapping, got {type(data).__name__}")
    try:
        return Scene.model_validate(data)
    except ValidationError as exc:
        raise SceneError(f"scene {source}: " + "; ".join(_describe(e) for e in exc.errors())) from None


def builtin_scenes() -> list[str]:
    """Names of the scenes shipped with skyscout (``room``, ``lshape``, ``height-course``), sorted."""
    folder = resources.files(_SCENE_PACKAGE).joinpath(_SCENE_DIR)
    return sorted(entry.name[: -len(".yaml")] for entry in folder.iterdir() if entry.name.endswith(".yaml"))


def _parse_yaml(text: str, source: str) -> Scene:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SceneError(f"scene {source}: invalid YAML: {exc}") from None
    return parse_scene(data, source)


def load_scene(name_or_path: str | Path) -> Scene:
    """A built-in scene by name (see ``builtin_scenes``) or a scene YAML file by path."""
    builtins = builtin_scenes()
    if isinstance(name_or_path, str) and name_or_path in builtins:
        entry = resources.files(_SCENE_PACKAGE).joinpath(_SCENE_DIR, f"{name_or_path}.yaml")
        log.debug("loading built-in scene %s", name_or_path)
        return _parse_yaml(entry.read_text(encoding="utf-8"), f"{name_or_path}.yaml")
    path = Path(name_or_path)
    if path.is_dir():
        raise SceneError(f"scene {path} is a folder: give a scene YAML file or a built-in scene name")
    if path.is_file():
        log.debug("loading scene file %s", path)
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise SceneError(f"scene file {path} is not text (UTF-8 YAML expected): is it the right file?") from None
        return _parse_yaml(text, path.name)
    if isinstance(name_or_path, Path) or path.suffix in (".yaml", ".yml") or len(path.parts) > 1:
        raise SceneError(f"scene file not found: {path}")
    raise SceneError(f"unknown scene {name_or_path!r}: not a file and not a built-in scene ({', '.join(builtins)})")


# ----------------------------------------------------------------------------------------------
# MJCF
# ----------------------------------------------------------------------------------------------

#: vehicle fragment elements that go into <worldbody>; the others go into the top-level section of that tag
_WORLDBODY_TAGS = frozenset({"body", "frame", "geom", "site", "camera", "light"})
_SECTION_TAGS = ("default", "asset", "worldbody", "contact", "equality", "tendon", "actuator", "sensor", "keyframe")


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.9g}" if abs(v) > 1e-12 else "0" for v in values)


def _geom_frame(box: Box3) -> tuple[tuple[float, ...], tuple[float, float, float]]:
    """Box3 -> (MJCF quat w x y z, MJCF half sizes) with the geom axes sorted by decreasing size.

    MuJoCo's texuniform scales box texture coordinates by size[0] and size[1] on every face, which is
    exact only on the +-z faces; putting the two largest extents on local x and y makes the biggest
    faces exact and only compresses the texture on the smaller faces.
    """
    order = sorted(range(3), key=lambda k: -box.half_size[k])
    perm = np.zeros((3, 3))
    for col, axis in enumerate(order):
        perm[axis, col] = 1.0
    if np.linalg.det(perm) < 0:
        perm[:, 2] *= -1.0
    c, s = math.cos(box.yaw_rad), math.sin(box.yaw_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ perm
    quat = tuple(float(q) for q in matrix_to_quat_wxyz(rot))
    half = tuple(box.half_size[k] for k in order)
    return quat, (half[0], half[1], half[2])


def _vehicle_elements(fragment: str, label: str) -> list[ET.Element]:
    if not fragment.strip():
        return []
    try:
        return list(ET.fromstring(f"<fragment>{fragment}</fragment>"))
    except ET.ParseError as exc:
        raise SceneError(f"{label} is not well-formed XML: {exc}") from None


def _insert_vehicle(sections: dict[str, ET.Element], elements: list[ET.Element], target: str | None) -> None:
    """Insert vehicle elements: section wrappers (``<actuator>...``) are merged, bare elements go to
    ``target`` (or, without a target, worldbody elements to the worldbody)."""
    for el in elements:
        if el.tag in _SECTION_TAGS:
            sections[el.tag].extend(list(el))
        elif target is not None:
            sections[target].append(el)
        elif el.tag in _WORLDBODY_TAGS:
            sections["worldbody"].append(el)
        else:
            raise SceneError(f"vehicle XML: <{el.tag}> is not allowed at the top level of vehicle_xml")


def _lights(scene: Scene, worldbody: ET.Element) -> None:
    x0, y0, x1, y1 = scene.floor_bounds()
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    directions = ((0.4, 0.25, -1.0), (-0.3, -0.45, -1.0), (0.1, -0.2, -1.0))
    for k, (dx, dy, dz) in enumerate(directions):
        ET.SubElement(worldbody, "light", name=f"light{k}", directional="true", castshadow="false",
                      pos=_fmt(cx, cy, 10.0), dir=_fmt(dx, dy, dz), diffuse=_fmt(0.22, 0.22, 0.22),
                      specular=_fmt(0.02, 0.02, 0.02))


def _visual(root: ET.Element, extent: float) -> None:
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "quality", shadowsize="0", offsamples="0")
    ET.SubElement(visual, "global", offwidth="640", offheight="480")
    # MuJoCo scales znear / zfar by stat.extent, which we pin below: absolute 0.01 m and 60 m
    ET.SubElement(visual, "map", znear=_fmt(0.01 / extent), zfar=_fmt(60.0 / extent))
    ET.SubElement(visual, "headlight", ambient=_fmt(0.3, 0.3, 0.3), diffuse=_fmt(0.35, 0.35, 0.35),
                  specular=_fmt(0, 0, 0))


def _assets(scene: Scene, seed: int, asset: ET.Element) -> dict[str, bytes]:
    files: dict[str, bytes] = {}
    repeat = 2.0 / textures.TEXTURE_PERIOD_M  # MuJoCo: period = 2 / texrepeat with texuniform
    for index, (surface, material) in enumerate(surfaces(scene)):
        file = f"tex_{surface}.png"
        files[file] = textures.encode_png(textures.make_texture(textures.surface_seed(seed, index), material))
        ET.SubElement(asset, "texture", name=f"tex_{surface}", type="2d", file=file)
        ET.SubElement(asset, "material", name=f"mat_{surface}", texture=f"tex_{surface}", texuniform="true",
                      texrepeat=_fmt(repeat, repeat), specular="0.05", shininess="0.1", reflectance="0")
    return files


def scene_to_mjcf(scene: Scene, seed: int, vehicle_xml: str = "", *, vehicle_body: str = "",
                  vehicle_actuators: str = "", vehicle_sensors: str = "") -> tuple[str, dict[str, bytes]]:
    """Compile ``scene`` into a complete MJCF string plus its texture assets {file name: PNG bytes}.

    Use as ``mujoco.MjModel.from_xml_string(xml, assets)``. Angles are radians (``<compiler
    angle="radian"/>``), also in vehicle fragments. ``vehicle_xml`` may hold ``<body>`` (or site, camera,
    light, geom) elements for the worldbody and ``<actuator>``, ``<sensor>``, ``<asset>``, ``<default>``,
    ``<contact>``, ``<equality>``, ``<tendon>``, ``<keyframe>`` sections whose children are merged;
    ``vehicle_body`` / ``vehicle_actuators`` / ``vehicle_sensors`` are bare children of those sections.
    Static geoms: ``floor`` (a plane, top at z = 0) and one box ``"<kind><index>_<part>"`` per ``Box3``,
    all in geom group 0. ``seed`` (>= 0) seeds every texture.
    """
    if seed < 0:
        raise SceneError(f"scene {scene.name}: seed must be >= 0, got {seed}")
    x0, y0, x1, y1 = scene.floor_bounds()
    extent = max(1.0, math.hypot(x1 - x0, y1 - y0) / 2)
    root = ET.Element("mujoco", model=f"skyscout-{scene.name}")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(root, "statistic", extent=_fmt(extent), center=_fmt((x0 + x1) / 2, (y0 + y1) / 2, 1.0))
    _visual(root, extent)
    sections = {tag: ET.SubElement(root, tag) for tag in _SECTION_TAGS}
    assets = _assets(scene, seed, sections["asset"])
    worldbody = sections["worldbody"]
    _lights(scene, worldbody)
    ET.SubElement(worldbody, "geom", name="floor", type="plane", pos=_fmt((x0 + x1) / 2, (y0 + y1) / 2, 0.0),
                  # size[2] is the plane's render-grid spacing: 0.05 m cost 5 ms a frame (llvmpipe), 1 m 0.1 ms
                  size=_fmt((x1 - x0) / 2, (y1 - y0) / 2, 1.0), material="mat_floor", group="0")
    for box in object_boxes(scene):
        quat, half = _geom_frame(box)
        ET.SubElement(worldbody, "geom", name=box.name, type="box", pos=_fmt(*box.centre), quat=_fmt(*quat),
                      size=_fmt(*half), material=f"mat_{box.surface}", group="0")
    _insert_vehicle(sections, _vehicle_elements(vehicle_xml, "vehicle_xml"), None)
    _insert_vehicle(sections, _vehicle_elements(vehicle_body, "vehicle_body"), "worldbody")
    _insert_vehicle(sections, _vehicle_elements(vehicle_actuators, "vehicle_actuators"), "actuator")
    _insert_vehicle(sections, _vehicle_elements(vehicle_sensors, "vehicle_sensors"), "sensor")
    for tag, element in sections.items():
        if len(element) == 0 and tag != "worldbody":
            root.remove(element)
    ET.indent(root)
    log.debug("scene %s: %d static boxes, %d textures", scene.name, len(worldbody), len(assets))
    return ET.tostring(root, encoding="unicode"), assets
