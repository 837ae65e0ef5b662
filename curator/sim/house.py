"""Procedural houses from a scene id: floor plan, furniture, lighting, ground-truth maps.

Scene ids are ``"<set>-<index>"`` (``"train-0003"``); the three sets draw from disjoint seed
ranges, so no house is ever in two sets. Everything about a house is a pure function of its
seed: the same id gives the same geometry, materials, lights and instance ids on every machine.
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy import ndimage

from curator.categories import CATEGORY_IDS
from curator.sim.furnish import ROBOT_HEIGHT, Placed, furnish
from curator.sim.layout import WALL_THICKNESS, FloorPlan, Window, generate_floor_plan
from curator.sim.materials import HOUSE_SEED_RANGE, Material, Palette, Pattern, hsv
from curator.sim.mesh import Mesh, MeshBuilder
from curator.sim.scene import Light, Scene
from curator.sim.topdown import MAP_CELL, TopDownMap, navigable_from, rasterize, rasterize_rects

SCENE_SETS: dict[str, int] = {"train": 0, "val": 1_000_000, "test": 2_000_000}
"""Scene set -> first seed. Indices stay below 1e6, so the sets' seeds never meet."""
MAX_SCENES_PER_SET = 1_000_000
HOUSE_STREAM = 0x484F555345  # "HOUSE": keeps house randomness apart from the catalog's
SHADE_MAP_CELL = 0.05  # room-index / contact-shade map the shader reads
_SCENE_ID = re.compile(r"^(train|val|test)-(\d{4,6})$")


@dataclass
class Instance:
    """One object in a house. Boxes are axis-aligned, world metres."""

    instance_id: int  # 1..N, unique within the house
    kind: str  # chair, ..., tv for targets; table, cabinet, ... for distractors
    variant: str  # shape variant of its kind
    category_id: int  # 1..6 for targets, 0 for distractors
    room: int
    box_min: np.ndarray
    box_max: np.ndarray
    host: int  # instance id of what it stands on (0: the floor or a wall)
    mesh: Mesh  # world coordinates, ids = instance_id

    @property
    def signature(self) -> str:
        """Hash of the geometry and materials: equal signatures mean the same object instance."""
        h = hashlib.sha1()
        lo = self.mesh.positions.min(axis=0)
        h.update(np.round(self.mesh.positions - lo, 4).tobytes())
        h.update(self.mesh.attrs.tobytes())
        return h.hexdigest()


@dataclass
class House:
    scene_id: str
    seed: int
    plan: FloorPlan
    instances: list[Instance]
    scene: Scene  # what the renderer draws
    topdown: TopDownMap  # ground-truth occupancy / navigable grid
    _categories: dict[int, int] | None = field(default=None, repr=False)

    def categories(self) -> dict[int, int]:
        """Instance id -> category id for every target instance (distractors left out)."""
        if self._categories is None:
            self._categories = {i.instance_id: i.category_id for i in self.instances if i.category_id > 0}
        return dict(self._categories)

    def instance(self, instance_id: int) -> Instance:
        return self.instances[instance_id - 1]


def scene_id(scene_set: str, index: int) -> str:
    if scene_set not in SCENE_SETS:
        raise ValueError(f"unknown scene set {scene_set!r}; known: {', '.join(SCENE_SETS)}")
    if not 0 <= index < MAX_SCENES_PER_SET:
        raise ValueError(f"scene index must be in [0, {MAX_SCENES_PER_SET}), got {index}")
    return f"{scene_set}-{index:04d}"


def scene_ids(scene_set: str, count: int, start: int = 0) -> list[str]:
    """The first ``count`` scene ids of a set (from ``start``)."""
    return [scene_id(scene_set, start + k) for k in range(count)]


def parse_scene_id(sid: str) -> tuple[str, int]:
    m = _SCENE_ID.match(sid)
    if m is None:
        raise ValueError(f"bad scene id {sid!r}; expected '<train|val|test>-<index>', e.g. 'train-0003'")
    return m.group(1), int(m.group(2))


def scene_seed(sid: str) -> int:
    s, i = parse_scene_id(sid)
    return SCENE_SETS[s] + i


@lru_cache(maxsize=32)
def load_house(sid: str) -> House:
    """The house of a scene id (cached: building one takes ~0.1 s)."""
    return build_house(sid, scene_seed(sid))


def build_house(sid: str, seed: int, stream: int = HOUSE_STREAM, seed_range: tuple[float, float] = HOUSE_SEED_RANGE) -> House:
    """The house of ``seed``. ``stream`` and ``seed_range`` (texture noise offsets) are the houses'
    own; the catalog passes its own to build the homes of its photos, which share no instance or
    texture with any scene set's house."""
    rng = np.random.default_rng([stream, seed])
    pal = Palette(np.random.default_rng([stream, seed, 1]), seed_range)
    plan = generate_floor_plan(rng)
    placed = furnish(plan, rng, pal)
    instances = _instances(placed)
    light_rng = np.random.default_rng([stream, seed, 2])
    ambient, lights, exposure = _lighting(plan, light_rng)
    structure = _structure_meshes(plan, pal, lights)
    topdown = _topdown(plan, instances)
    room_map, shade_map, origin = _room_and_shade_maps(plan, instances)
    # room by room, objects before walls and floor (they occlude them: fewer shaded pixels)
    parts, chunks, first = [], [], 0
    ranges, boxes, part_room = [], [], []  # per object / room structure: for frustum culling
    for room in plan.rooms:
        room_parts = [m for m in [i.mesh for i in instances if i.room == room.index] + [structure[room.index]] if len(m.positions)]
        chunks.append((first, sum(len(m.positions) for m in room_parts)))
        for m in room_parts:
            ranges.append((first, len(m.positions)))
            boxes.append(m.bounds())
            part_room.append(room.index)
            first += len(m.positions)
        parts += room_parts
    portals = [(d.rooms[0], d.rooms[1], *((d.pos, d.lo, d.pos, d.hi) if d.axis == "x" else (d.lo, d.pos, d.hi, d.pos))) for d in plan.doors]
    scene = Scene(
        sid, Mesh.concat(parts), room_map, shade_map, origin, SHADE_MAP_CELL, ambient, lights, exposure,
        chunks=chunks, rooms=[(r.rect.x0, r.rect.y0, r.rect.x1, r.rect.y1) for r in plan.rooms], portals=portals,
        parts=np.array(ranges, np.int64), part_boxes=np.array(boxes, np.float64), part_room=np.array(part_room, np.int64),
    )
    return House(sid, seed, plan, instances, scene, topdown)


def _instances(placed: list[Placed]) -> list[Instance]:
    out = []
    for k, p in enumerate(placed):
        iid = k + 1
        host = 0 if p.host is None else p.host + 1
        out.append(Instance(iid, p.kind, p.furniture.variant, CATEGORY_IDS.get(p.kind, 0), p.room, p.lo.astype(np.float64), p.hi.astype(np.float64), host, p.mesh.with_id(iid)))
    return out


def _lighting(plan: FloorPlan, rng: np.random.Generator) -> tuple[list, list[list[Light]], float]:
    """Per-house mood (colour temperature, brightness), per-room ceiling lights and window light."""
    warmth = float(rng.uniform(0, 1))
    base = np.array([1.0, 0.78, 0.55]) * warmth + np.array([0.88, 0.93, 1.0]) * (1 - warmth)
    bright = float(rng.uniform(0.55, 1.35))
    ambient, lights = [], []
    for room in plan.rooms:
        a = room.interior
        dim = rng.random() < 0.15
        level = bright * float(rng.uniform(0.7, 1.3)) * (0.35 if dim else 1.0)
        room_lights = []
        long_x = a.w >= a.h
        n = 2 if max(a.w, a.h) > 4.5 else 1
        z = plan.wall_height - float(rng.uniform(0.25, 0.6))
        for k in range(n):
            f = (k + 0.5) / n
            x = a.x0 + (f if long_x else 0.5) * a.w + float(rng.uniform(-0.3, 0.3))
            y = a.y0 + (0.5 if long_x else f) * a.h + float(rng.uniform(-0.3, 0.3))
            col = base * np.array([1.0, 1.0, 1.0]) * float(rng.uniform(0.9, 1.1)) * level * 1.6
            room_lights.append(Light((x, y, z), tuple(col), float(rng.uniform(1.8, 3.2))))
        amb = base * level * float(rng.uniform(0.12, 0.22))
        wins = [w for w in plan.windows if w.room == room.index]
        if wins:
            w = wins[0]
            c = (w.lo + w.hi) / 2
            off = w.pos + w.side * 0.6
            p = (off, c, (w.z0 + w.z1) / 2) if w.axis == "x" else (c, off, (w.z0 + w.z1) / 2)
            day = np.array([0.85, 0.92, 1.0]) * float(rng.uniform(0.3, 1.2))
            room_lights.append(Light(p, tuple(day), 1.5, fixture=False))
            amb = amb + day * 0.06 * len(wins)
        ambient.append(tuple(float(v) for v in amb))
        lights.append(room_lights)
    return ambient, lights, float(rng.uniform(0.85, 1.25))


def _structure_meshes(plan: FloorPlan, pal: Palette, lights: list[list[Light]]) -> list[Mesh]:
    """Per room: floor, ceiling, the wall faces it sees (painted its colour), skirting, windows, lamps."""
    builders = [MeshBuilder() for _ in plan.rooms]
    r = pal.rng
    H, t = plan.wall_height, WALL_THICKNESS
    ceiling = Material(hsv(0.1, float(r.uniform(0, 0.05)), float(r.uniform(0.85, 0.97))), (0, 0, 0), Pattern.PLAIN, 1.0, pal._seed(), 0.0)
    skirting = pal.wood("painted") if r.random() < 0.6 else pal.wood()
    wall_mats = [pal.wall() for _ in plan.rooms]
    if r.random() < 0.5:  # many homes paint most rooms alike
        common = pal.wall()
        wall_mats = [common if (k.kind not in ("bathroom", "kitchen") and r.random() < 0.7) else m for k, m in zip(plan.rooms, wall_mats)]
    for room in plan.rooms:
        rc = room.rect
        fm = pal.floor(room.kind)
        b = builders[room.index]
        b.quad(np.array([[rc.x0, rc.y0, 0], [rc.x1, rc.y0, 0], [rc.x1, rc.y1, 0], [rc.x0, rc.y1, 0]]), fm)
        b.quad(np.array([[rc.x0, rc.y0, H], [rc.x0, rc.y1, H], [rc.x1, rc.y1, H], [rc.x1, rc.y0, H]]), ceiling)
    for seg in plan.walls:
        b = builders[seg.room]
        m = wall_mats[seg.room]
        h = H - seg.z0
        mid = (seg.lo + seg.hi) / 2
        length = seg.hi - seg.lo
        off = seg.pos + seg.side * t / 4
        if seg.axis == "x":
            b.box((t / 2, length, h), (off, mid, seg.z0 + h / 2), m)
        else:
            b.box((length, t / 2, h), (mid, off, seg.z0 + h / 2), m)
        if seg.z0 == 0 and length > 0.05:
            so = seg.pos + seg.side * (t / 2 + 0.006)
            if seg.axis == "x":
                b.box((0.012, length, 0.08), (so, mid, 0.04), skirting, skip_bottom=True)
            else:
                b.box((length, 0.012, 0.08), (mid, so, 0.04), skirting, skip_bottom=True)
    frame = Material(hsv(0, 0, float(r.uniform(0.7, 0.95))), (0, 0, 0), Pattern.PLAIN, 1.0, pal._seed(), 0.3)
    for w in plan.windows:
        add_window(builders[w.room], w, frame, pal.emissive(hsv(float(r.uniform(0.55, 0.62)), float(r.uniform(0.05, 0.3)), float(r.uniform(0.85, 1.0)))), bool(r.random() < 0.5))
    lamp_m = pal.emissive((1.0, 0.95, 0.85))
    for b, room_lights in zip(builders, lights):
        for light in room_lights:
            x, y, z = light.position
            if light.fixture:  # ceiling lamps (window light has no fixture)
                if z < H - 0.2 and r.random() < 0.5:  # pendant
                    b.cylinder(0.006, H - z - 0.1, (x, y, z + 0.1), frame, segments=4, caps=False)
                    b.cylinder(0.18, 0.14, (x, y, z - 0.04), lamp_m, radius_top=0.06, segments=10)
                else:
                    b.cylinder(0.2, 0.05, (x, y, H - 0.05), lamp_m, segments=12)
    return [b.build(0) for b in builders]


def add_window(b: MeshBuilder, w: Window, frame: Material, glass: Material, transom: bool) -> None:
    """Glowing glass on the wall face, a frame around it, a mullion (and maybe a transom)."""
    t = WALL_THICKNESS

    def box(sc: float, nc: float, zc: float, ds: float, dn: float, dz: float, m: Material) -> None:
        n = w.pos + w.side * (t / 2 + nc)
        if w.axis == "x":
            b.box((dn, ds, dz), (n, sc, zc), m)
        else:
            b.box((ds, dn, dz), (sc, n, zc), m)

    width, height = w.hi - w.lo, w.z1 - w.z0
    mid_s, mid_z = (w.lo + w.hi) / 2, (w.z0 + w.z1) / 2
    box(mid_s, 0.002, mid_z, width, 0.004, height, glass)
    bar = 0.05
    for zc in (w.z0, w.z1):
        box(mid_s, 0.015, zc, width + bar, 0.03, bar, frame)
    for sc in (w.lo, w.hi, mid_s):
        box(sc, 0.015, mid_z, bar if sc != mid_s else bar * 0.7, 0.03, height, frame)
    if transom:
        box(mid_s, 0.015, w.z0 + height * 0.7, width, 0.03, bar * 0.7, frame)
    box(mid_s, 0.04, w.z0 - bar / 2 - 0.01, width + 0.15, 0.08, 0.03, frame)  # sill


def _grid_frame(plan: FloorPlan, cell: float, margin: float = 0.2) -> tuple[tuple[int, int], tuple[float, float]]:
    origin = (-margin, -margin)
    shape = (int(math.ceil((plan.depth + 2 * margin) / cell)), int(math.ceil((plan.width + 2 * margin) / cell)))
    return shape, origin


def _obstacle_triangles(instances: list[Instance]) -> np.ndarray:
    """XY triangles of every part below the agent's height (rugs are walked over)."""
    tris = []
    for inst in instances:
        if inst.kind == "rug":
            continue
        p = inst.mesh.positions.reshape(-1, 3, 3)
        low = p[:, :, 2].min(axis=1) < ROBOT_HEIGHT
        tris.append(p[low, :, :2])
    return np.concatenate(tris) if tris else np.zeros((0, 3, 2))


def _topdown(plan: FloorPlan, instances: list[Instance]) -> TopDownMap:
    shape, origin = _grid_frame(plan, MAP_CELL)
    t = WALL_THICKNESS
    wall_rects = []
    for seg in plan.walls:
        if seg.z0 > 0:
            continue
        a, b = sorted((seg.pos, seg.pos + seg.side * t / 2))
        wall_rects.append((a, seg.lo, b, seg.hi) if seg.axis == "x" else (seg.lo, a, seg.hi, b))
    # outer walls' outside halves are not modelled as geometry; the map treats outside as occupied
    occupied = rasterize_rects(wall_rects, shape, origin, MAP_CELL)
    occupied |= rasterize(_obstacle_triangles(instances), shape, origin, MAP_CELL)
    inside = rasterize_rects([(0.0, 0.0, plan.width, plan.depth)], shape, origin, MAP_CELL)
    occupied |= ~inside
    navigable = navigable_from(occupied, inside, MAP_CELL)
    return TopDownMap(occupied, navigable, inside, MAP_CELL, origin)


def _room_and_shade_maps(plan: FloorPlan, instances: list[Instance]) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    shape, origin = _grid_frame(plan, SHADE_MAP_CELL)
    room_map = np.full(shape, -1.0, np.float32)
    for room in plan.rooms:
        grid = rasterize_rects([(room.rect.x0, room.rect.y0, room.rect.x1, room.rect.y1)], shape, origin, SHADE_MAP_CELL)
        room_map[grid] = room.index
    floor_tris = []
    for inst in instances:
        if inst.kind in ("rug", "picture") or inst.host or inst.box_min[2] > 0.5:
            continue
        floor_tris.append(inst.mesh.positions.reshape(-1, 3, 3)[:, :, :2])
    foot = rasterize(np.concatenate(floor_tris), shape, origin, SHADE_MAP_CELL) if floor_tris else np.zeros(shape, bool)
    shade = ndimage.gaussian_filter(foot.astype(np.float32), sigma=0.15 / SHADE_MAP_CELL)
    return room_map, np.clip(shade * 1.3, 0, 1).astype(np.float32), origin


__all__ = ["House", "Instance", "SCENE_SETS", "build_house", "load_house", "scene_id", "scene_ids", "parse_scene_id", "scene_seed"]
