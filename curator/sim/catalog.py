"""Catalog images: the stand-in for "internet photos" a detector is pre-trained on.

Object-centric product shots: one to three target objects, centred and large, seen from
canonical viewpoints (front, three-quarter, side; slightly from above), under bright studio
lights (key, fill, rim) in front of a plain or textured backdrop. The objects come from the same
part-based builders as the houses but from a separate random stream, and their textures from a
disjoint seed range, so no catalog instance or texture ever appears in a house. What differs
from the houses (framing, lighting, clutter, occlusion, camera height) is the domain gap.

A share of the images (``context``; 0.5 here, 0.2 in the pretrain stage's default mix) are *lifestyle* shots instead, as product photos
on the internet often are: the targets stand in a furnished room corner (two walls, a floor, a
ceiling; a window in 60 % of them, a doorway onto another room in 40 %; one to four non-target
pieces such as tables, cabinets, shelves, lamps, pictures, rugs, bathtubs, fridges; a plant may
stand on a table, a TV on a cabinet; a quarter of them show no target at all) under room lights,
seen from a person's eye height or lower, from further away. They teach the detector that walls,
doors of cabinets and framed pictures are not objects; without them a catalog-trained detector
fires on every textured wall of a house. Their pieces and textures come from the same disjoint
catalog streams. Windows, doorways and ceilings came in catalog version 2, after the pre-trained
detector was seen painting house windows as TVs and toilets: on 640 `test`-house frames they cut
the share of background pixels it calls an object from 8.7 % to 2.5 % and its instances per frame
from 10.7 to 5.6 (those lying on a target of their class: 4.0 % -> 7.9 %), at the same AP50
(10.5 before, 10.3 after; one pre-training each, of the half-lifestyle, half-product mix).

Another share (``homes``; 0 here, 0.8 in the pretrain stage's default mix) are *home photos*:
pictures of whole furnished homes that the catalog builds with the house generator but from its
own random stream and texture range (so, again, no instance or texture of a scene set's house),
taken the way people photograph rooms: from a standing person's eye height (1.1-1.7 m), a few
metres from one of the targets, aimed at it and tilted down, with a clean camera (no vignetting).
What still separates them from the robot's frames is the viewpoint (the robot's camera is at
0.88 m, level, and pointed wherever it happens to walk), the framing and the houses themselves.
With the full augmentation (mosaics) they did not help (80 %: 11.2 AP50 on 640 test-house frames
against 11.0); with the light one they do (15.4; curator.stages.pretrain says why).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import ndimage

from curator.categories import CATEGORIES, CATEGORY_IDS, NUM_CLASSES
from curator.geometry import Intrinsics, camera_to_world, intrinsics_from_hfov
from curator.sim.furniture import BUILDERS, Furniture
from curator.sim.house import House, add_window, build_house
from curator.sim.layout import WALL_THICKNESS, Window
from curator.sim.materials import CATALOG_SEED_RANGE, Material, Palette, Pattern, hsv
from curator.sim.mesh import Mesh, MeshBuilder, pose
from curator.sim.scene import Light, Scene
from curator.sim.topdown import rasterize

CATALOG_STREAM = 0x434154414C  # "CATAL": keeps catalog randomness apart from the houses'
CATALOG_VERSION = 2
"""Changes whenever the images catalog_samples renders change (2: windows, doorways, ceilings in the
lifestyle shots). Model cards record it, so a fine-tune that replays pre-training images knows
whether it renders the same ones."""
SPLITS = {"train": 1, "val": 2, "test": 3}
HFOV_DEG = 79.0
_MAP_CELL = 0.05
_MAP_HALF = 6.0  # backdrop map covers [-6, 6] m around the objects
_BATCH = 16
DISTRACTORS = ("table", "coffee_table", "cabinet", "bookshelf", "lamp", "stool", "bench", "desk", "clutter", "sink", "wardrobe", "picture", "rug", "counter",
               "bathtub", "fridge")
"""Non-target pieces a lifestyle shot may show (they render as background)."""
EXTRA_CLASSES: tuple[str, ...] = tuple(kind for kind in BUILDERS if kind not in CATEGORY_IDS)
"""The catalog's other furniture, in builder order: the classes a pre-training with
``extra_classes`` labels besides the six (ids C + 1 ...), as COCO labels 80 where EITS keeps six."""
_KIND_CLASS = {"nightstand": "cabinet", "tv_stand": "cabinet"}  # variants that name their own kind


def extra_class_id(kind: str) -> int:
    """Category id of a non-target furniture kind in an extra-classes pre-training (C + 1 ...)."""
    name = _KIND_CLASS.get(kind, kind)
    if name not in EXTRA_CLASSES:
        raise KeyError(f"furniture kind {kind!r} is neither a target nor one of the extra classes {', '.join(EXTRA_CLASSES)}")
    return NUM_CLASSES + 1 + EXTRA_CLASSES.index(name)

_AGAINST_WALL = {"cabinet", "bookshelf", "wardrobe", "counter", "sink", "desk", "bathtub", "fridge"}
WINDOW_SHARE = 0.6
"""Share of lifestyle shots whose room corner has a window (glowing glass in a frame, as in the
houses): a catalog without windows taught the detector that a bright framed panel is a TV."""
DOORWAY_SHARE = 0.4
"""Share of lifestyle shots whose back wall has a door opening onto another room, as most house
views have: the opening's edges and the room behind are background too."""
PHOTOS_PER_HOME = 8
"""Consecutive home photos taken in one catalog home (building a home takes ~0.15 s)."""


@dataclass
class CatalogSample:
    rgb: np.ndarray  # (H, W, 3) uint8
    instance_ids: np.ndarray  # (H, W) int32, 0 = background
    categories: dict[int, int]  # instance id -> category id 1..6 (curator.categories; 7.. extra classes when asked)
    depth: np.ndarray | None = None  # (H, W) float32 metres, the agent's sensor range (0 = no reading)
    pose_matrix: np.ndarray | None = None  # (4, 4) camera-to-world; the floor is z = 0
    intrinsics: Intrinsics | None = None


def _target(rng: np.random.Generator, pal: Palette, cat: str) -> Furniture:
    if cat == "potted_plant":
        return BUILDERS[cat](rng, pal, small=bool(rng.random() < 0.4))
    return BUILDERS[cat](rng, pal)


def _backdrop(rng: np.random.Generator, pal: Palette) -> Mesh:
    """A floor and a back wall far enough behind the objects; plain (seamless) or textured."""
    b = MeshBuilder()
    style = rng.choice(["seamless", "floor", "textured"], p=[0.45, 0.35, 0.2])
    plain = Material(hsv(float(rng.uniform(0, 1)), float(rng.uniform(0, 0.3)), float(rng.uniform(0.35, 1.0))), (0, 0, 0), Pattern.PLAIN, 1.0, pal._seed(), 0.0)
    floor = plain if style == "seamless" else (pal.floor("living") if rng.random() < 0.6 else pal.rug())
    wall = plain if style != "textured" else pal.wall() if rng.random() < 0.5 else pal.fabric()
    s, back = 4 * _MAP_HALF, -float(rng.uniform(1.5, 3.0))
    b.quad(np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]]), floor)
    b.quad(np.array([[back, -s, 0], [back, s, 0], [back, s, 12], [back, -s, 12]]), wall)  # faces +x, the camera
    return b.build(0)


def _studio_lights(rng: np.random.Generator, center: np.ndarray, scale: float) -> tuple[tuple[float, float, float], list[Light]]:
    """Key, fill and rim lights around the subject; bright, slightly tinted."""
    warm = float(rng.uniform(0, 1))
    tint = np.array([1.0, 0.9, 0.8]) * warm + np.array([0.92, 0.96, 1.0]) * (1 - warm)
    d = max(scale, 0.6) * float(rng.uniform(1.5, 2.5))
    key_a = float(rng.uniform(0.4, 1.0)) * (1 if rng.random() < 0.5 else -1)
    lights = [
        Light(tuple(center + [d * math.cos(key_a), d * math.sin(key_a), d * 0.9]), tuple(tint * float(rng.uniform(2.0, 3.0))), d * 1.2),
        Light(tuple(center + [d * math.cos(-key_a), d * math.sin(-key_a), d * 0.4]), tuple(tint * float(rng.uniform(0.6, 1.2))), d * 1.2),
        Light(tuple(center + [-d, float(rng.uniform(-0.5, 0.5)) * d, d * 1.2]), tuple(tint * float(rng.uniform(0.5, 1.2))), d),
    ]
    ambient = tuple(float(v) for v in tint * float(rng.uniform(0.25, 0.45)))
    return ambient, lights  # type: ignore[return-value]


def catalog_scene(split: str, seed: int, index: int, aspect: float = 4 / 3, context: float = 0.5,
                  homes: float = 0.0, extra_classes: bool = False) -> tuple[Scene, np.ndarray, dict[int, int]]:
    """One catalog image: (scene, 4x4 camera pose, instance id -> category id).

    With probability ``homes`` a home photo, ``context`` a lifestyle shot in a furnished room
    corner, else a product shot. Home photos come in runs of PHOTOS_PER_HOME images per home.
    ``extra_classes``: the other furniture in the picture is labeled too (extra_class_id).
    """
    scene, T, categories = _catalog_scene(split, seed, index, aspect, context, homes)
    if not extra_classes:
        categories = {i: c for i, c in categories.items() if c <= NUM_CLASSES}
    return scene, T, categories


def _catalog_scene(split: str, seed: int, index: int, aspect: float, context: float,
                   homes: float) -> tuple[Scene, np.ndarray, dict[int, int]]:
    if split not in SPLITS:
        raise ValueError(f"unknown catalog split {split!r}; known: {', '.join(SPLITS)}")
    if not (0.0 <= context <= 1.0 and 0.0 <= homes <= 1.0 and context + homes <= 1.0):
        raise ValueError(f"context and homes must be fractions in [0, 1] with context + homes <= 1, got {context} and {homes}")
    rng = np.random.default_rng([CATALOG_STREAM, SPLITS[split], seed, index])
    pal = Palette(np.random.default_rng([CATALOG_STREAM, SPLITS[split], seed, index, 1]), CATALOG_SEED_RANGE)
    home = index // PHOTOS_PER_HOME
    if homes and np.random.default_rng([CATALOG_STREAM, SPLITS[split], seed, home, 2]).random() < homes:  # the whole run
        return _home_photo(rng, _catalog_home(split, seed, home))
    kind = rng.random() * (1.0 - homes)
    if kind < context:
        return _context_scene(rng, pal, f"catalog-{split}-{seed}-{index}", aspect)
    return _product_scene(rng, pal, f"catalog-{split}-{seed}-{index}", aspect)


@lru_cache(maxsize=2)
def _catalog_home(split: str, seed: int, home: int) -> House:
    """A home of the catalog: the house generator on the catalog's own stream and texture range."""
    return build_house(f"catalog-{split}-{seed}-home{home}", (SPLITS[split] << 40) | (seed << 20) | home,
                       stream=CATALOG_STREAM, seed_range=CATALOG_SEED_RANGE)


def _home_photo(rng: np.random.Generator, house: House) -> tuple[Scene, np.ndarray, dict[int, int]]:
    """A person's photo of one target in a catalog home: standing 1-4 m away in the same room,
    eye height 1.1-1.7 m, aimed at the object (give or take), so the camera tilts down."""
    targets = [i for i in house.instances if i.category_id > 0]
    if not targets:  # a home with no target: a photo of a random spot
        x, y = house.topdown.navigable_points(rng, 1)[0]
        aim = np.array([x + 1.0, y, 1.0])
    else:
        t = targets[int(rng.integers(len(targets)))]
        aim = (t.box_min + t.box_max) / 2 + rng.normal(0.0, 0.2, 3)
        aim[2] = float(rng.uniform(t.box_min[2], t.box_max[2]))
        room = house.plan.rooms[t.room].interior.shrink(0.3)
        for _ in range(40):
            d, a = float(rng.uniform(1.0, 4.0)), float(rng.uniform(-np.pi, np.pi))
            x, y = aim[0] + d * math.cos(a), aim[1] + d * math.sin(a)
            if room.x0 < x < room.x1 and room.y0 < y < room.y1 and bool(np.asarray(house.topdown.is_navigable(x, y))):
                break
        else:  # no free spot in the room: from anywhere free (it may show something else)
            x, y = house.topdown.navigable_points(rng, 1)[0]
    cam = np.array([float(x), float(y), float(rng.uniform(1.1, 1.7))])
    extras = {i.instance_id: extra_class_id(i.kind) for i in house.instances if i.category_id == 0}
    return house.scene, _look_at(cam, aim), {**house.categories(), **extras}


def _look_at(cam: np.ndarray, target: np.ndarray) -> np.ndarray:
    d = target - cam
    return camera_to_world(float(cam[0]), float(cam[1]), math.atan2(d[1], d[0]), float(cam[2]), pitch=math.atan2(d[2], math.hypot(d[0], d[1])))


def _shade_map(objects: Mesh) -> tuple[np.ndarray, tuple[float, float]]:
    shape = (int(2 * _MAP_HALF / _MAP_CELL),) * 2
    origin = (-_MAP_HALF, -_MAP_HALF)
    foot = rasterize(objects.positions.reshape(-1, 3, 3)[:, :, :2], shape, origin, _MAP_CELL)
    return np.clip(ndimage.gaussian_filter(foot.astype(np.float32), 2.5) * 1.2, 0, 1).astype(np.float32), origin


def _room_corner(rng: np.random.Generator, pal: Palette, back: float, side: float) -> tuple[Mesh, float]:
    """Floor, ceiling, a back wall at x = ``back`` facing +x (maybe with a doorway), a side wall at
    y = ``side`` facing the middle (maybe with a window); returns the mesh and the ceiling height."""
    b = MeshBuilder()
    s, top = 4 * _MAP_HALF, float(rng.uniform(2.4, 2.8))
    kind = str(rng.choice(["living", "bedroom", "bathroom", "kitchen"]))
    b.quad(np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]]), pal.floor(kind))
    ceiling = Material(hsv(0.1, float(rng.uniform(0, 0.05)), float(rng.uniform(0.85, 0.97))), (0, 0, 0), Pattern.PLAIN, 1.0, pal._seed(), 0.0)
    b.quad(np.array([[-s, -s, top], [-s, s, top], [s, s, top], [s, -s, top]]), ceiling)  # faces down, as in the houses
    back_wall = pal.wall()
    rng.random()  # a draw once meant to repeat the back wall's paint; kept so catalogs stay reproducible
    door = _doorway(b, rng, pal, back, side, top, back_wall) if rng.random() < DOORWAY_SHARE else None
    if door is None:
        b.quad(np.array([[back, -s, 0], [back, s, 0], [back, s, top], [back, -s, top]]), back_wall)
    side_wall = pal.wall()
    if side < 0:
        b.quad(np.array([[s, side, 0], [back, side, 0], [back, side, top], [s, side, top]]), side_wall)
    else:
        b.quad(np.array([[back, side, 0], [s, side, 0], [s, side, top], [back, side, top]]), side_wall)
    if rng.random() < WINDOW_SHARE:
        add_window(b, _corner_window(rng, back, side, top, door), pal.wood("painted") if rng.random() < 0.5 else pal.wood(),
                   pal.emissive(hsv(float(rng.uniform(0.55, 0.62)), float(rng.uniform(0.05, 0.3)), float(rng.uniform(0.85, 1.0)))),
                   bool(rng.random() < 0.5))
    return b.build(0), top


def _doorway(b: MeshBuilder, rng: np.random.Generator, pal: Palette, back: float, side: float, top: float,
             wall: Material) -> tuple[float, float]:
    """The back wall with a door opening (0.8-1.1 m wide, 2.0-2.15 m high) onto another room: the
    wall around the opening, its jambs, and that room's far wall 1.5-4 m behind. Returns the
    opening's (y0, y1)."""
    s = 4 * _MAP_HALF
    width, height = float(rng.uniform(0.8, 1.1)), min(top - 0.1, float(rng.uniform(2.0, 2.15)))
    y0 = float(rng.uniform(-abs(side) + 0.2, max(-abs(side) + 0.2, abs(side) - width - 0.2)))
    y1, d = y0 + width, WALL_THICKNESS
    for ya, yb, za in ((-s, y0, 0.0), (y1, s, 0.0), (y0, y1, height)):  # left, right, lintel; all face +x
        b.quad(np.array([[back, ya, za], [back, yb, za], [back, yb, top], [back, ya, top]]), wall)
    b.quad(np.array([[back, y0, 0], [back - d, y0, 0], [back - d, y0, height], [back, y0, height]]), wall)  # jambs
    b.quad(np.array([[back - d, y1, 0], [back, y1, 0], [back, y1, height], [back - d, y1, height]]), wall)
    far = back - d - float(rng.uniform(1.5, 4.0))
    b.quad(np.array([[far, -s, 0], [far, s, 0], [far, s, top], [far, -s, top]]), pal.wall())
    return y0, y1


def _corner_window(rng: np.random.Generator, back: float, side: float, top: float,
                   door: tuple[float, float] | None = None) -> Window:
    """A window 0.6-1.6 m wide on the back wall (x = ``back``) or the side wall (y = ``side``);
    on the side wall when the back wall has a doorway."""
    width, z0 = float(rng.uniform(0.6, 1.6)), float(rng.uniform(0.5, 1.0))
    z1 = min(top - 0.15, z0 + float(rng.uniform(0.8, 1.5)))
    half_wall = WALL_THICKNESS / 2
    if door is None and rng.random() < 0.6:  # back wall: along y, its face at x = back
        mid = float(rng.uniform(-abs(side) + width / 2 + 0.2, abs(side) - width / 2 - 0.2))
        return Window("x", back - half_wall, mid - width / 2, mid + width / 2, z0, z1, 1, 0)
    mid = float(rng.uniform(back + width / 2 + 0.2, back + 3.0))  # side wall: along x, its face at y = side
    sign = 1 if side > 0 else -1
    return Window("y", side + sign * half_wall, mid - width / 2, mid + width / 2, z0, z1, -sign, 0)


def _room_lights(rng: np.random.Generator, center: np.ndarray, ceiling: float) -> tuple[tuple[float, float, float], list[Light]]:
    """One or two ceiling lights (just below ``ceiling``) and a dimmer ambient, like the houses' rooms."""
    warm = float(rng.uniform(0, 1))
    tint = np.array([1.0, 0.8, 0.6]) * warm + np.array([0.9, 0.94, 1.0]) * (1 - warm)
    level = float(rng.uniform(0.6, 1.4))
    lights = [
        Light((float(center[0] + rng.uniform(-1, 1.5)), float(center[1] + rng.uniform(-1.5, 1.5)), min(float(rng.uniform(2.2, 2.6)), ceiling - 0.15)),
              tuple(tint * level * 1.6), float(rng.uniform(1.8, 3.2)))
        for _ in range(int(rng.integers(1, 3)))
    ]
    return tuple(float(v) for v in tint * level * float(rng.uniform(0.15, 0.3))), lights  # type: ignore[return-value]


def _context_scene(rng: np.random.Generator, pal: Palette, key: str, aspect: float) -> tuple[Scene, np.ndarray, dict[int, int]]:
    """A lifestyle shot: targets among non-target furniture in a room corner, under room lights."""
    back = -float(rng.uniform(1.2, 2.2))
    side = float(rng.choice([-1.0, 1.0])) * float(rng.uniform(1.6, 2.8))
    placed: list[tuple[float, float, float]] = []  # (x, y, radius) footprints on the floor

    def spot(f: Furniture, against_wall: bool) -> tuple[float, float] | None:
        r = 0.5 * math.hypot(f.size[0], f.size[1])
        for _ in range(30):
            x = back + f.size[0] / 2 + 0.02 if against_wall else float(rng.uniform(back + r, back + 2.6))
            y = float(rng.uniform(-abs(side) + r, abs(side) - r)) if abs(side) > r else 0.0
            if all(math.hypot(x - px, y - py) > r + pr for px, py, pr in placed):
                placed.append((x, y, r))
                return x, y
        return None

    meshes, categories, target_parts = [], {}, []
    extras: list[tuple[int, str]] = []  # (index in meshes, kind): labeled after the targets
    # a quarter show none of the six categories (most internet photos of rooms do not): pure negatives
    n_targets = int(rng.choice([0, 1, 2, 3], p=[0.25, 0.4, 0.25, 0.1]))
    next_id = 1
    for _ in range(n_targets):
        cat = CATEGORIES[int(rng.integers(len(CATEGORIES)))]
        f = _target(rng, pal, cat)
        at = spot(f, against_wall=cat in ("bed", "couch", "tv") and rng.random() < 0.6)
        if at is None:
            continue
        lift = 0.0
        if cat in ("tv", "potted_plant") and rng.random() < 0.4:  # on a stand / table, as in houses
            stand = BUILDERS["cabinet" if cat == "tv" else "table"](rng, pal)
            extras.append((len(meshes), stand.kind))
            meshes.append(stand.mesh.transformed(pose(0.0, (at[0], at[1], 0.0))))
            lift = stand.size[2]
        yaw = float(rng.uniform(-0.5, 0.5))
        m = f.mesh.transformed(pose(yaw, (at[0], at[1], lift))).with_id(next_id)
        meshes.append(m)
        target_parts.append(m)
        categories[next_id] = CATEGORY_IDS[f.kind]
        next_id += 1
    if n_targets and not target_parts:  # nothing fitted (very rare): fall back to a product shot
        return _product_scene(rng, pal, key, aspect)
    for _ in range(int(rng.integers(1, 5))):
        kind = str(rng.choice(DISTRACTORS))
        f = BUILDERS[kind](rng, pal)
        if kind == "picture":
            x, y, z = back + 0.03, float(rng.uniform(-abs(side) + 0.6, abs(side) - 0.6)), float(rng.uniform(1.2, 1.6))
            extras.append((len(meshes), f.kind))
            meshes.append(f.mesh.transformed(pose(0.0, (x, y, z))))
        else:
            at = spot(f, against_wall=kind in _AGAINST_WALL)
            if at is None:
                continue
            extras.append((len(meshes), f.kind))
            meshes.append(f.mesh.transformed(pose(0.0 if kind in _AGAINST_WALL else float(rng.uniform(-np.pi, np.pi)), (at[0], at[1], 0.0))))
    if not meshes:  # a negative with nothing placed: a bare corner
        extras.append((len(meshes), "rug"))
        meshes.append(BUILDERS["rug"](rng, pal).mesh.transformed(pose(0.0, (back + 1.0, 0.0, 0.0))))
    for k, piece_kind in extras:  # ids after the targets' 1..n
        meshes[k] = meshes[k].with_id(next_id)
        categories[next_id] = extra_class_id(piece_kind)
        next_id += 1
    objects = Mesh.concat(meshes)
    lo, hi = Mesh.concat(target_parts or meshes).bounds()
    center = (lo + hi) / 2
    center[2] = float(rng.uniform(lo[2], max(hi[2], lo[2] + 0.3)))
    if not target_parts:  # negatives look at the wall as often as at the furniture
        center = np.array([back, float(rng.uniform(-abs(side), abs(side))), float(rng.uniform(0.3, 2.0))]) if rng.random() < 0.5 else center
    # camera: a person's eye height or lower, in front, 1.5-4.5 m from the targets
    dist = float(rng.uniform(1.5, 4.5) if target_parts else rng.uniform(1.0, 3.5))
    azim = float(rng.uniform(-0.6, 0.6))
    height = float(rng.uniform(0.5, 1.7))
    cam = np.array([center[0] + dist * math.cos(azim), center[1] + dist * math.sin(azim), height])
    cam[1] = float(np.clip(cam[1], -abs(side) + 0.3, abs(side) - 0.3))
    cam[0] = max(cam[0], float(objects.bounds()[1][0]) + 0.4)
    T = _look_at(cam, center)
    room, ceiling = _room_corner(rng, pal, back, side)
    mesh = Mesh.concat([objects, room])
    shade, origin = _shade_map(objects)
    ambient, lights = _room_lights(rng, center, ceiling)
    scene = Scene(key, mesh, np.zeros(shade.shape, np.float32), shade, origin, _MAP_CELL, [ambient], [lights], float(rng.uniform(0.85, 1.25)))
    return scene, T, categories


def _product_scene(rng: np.random.Generator, pal: Palette, key: str, aspect: float) -> tuple[Scene, np.ndarray, dict[int, int]]:
    """A product shot: one to three targets, centred, in front of a backdrop, under studio lights."""
    n = int(rng.choice([1, 2, 3], p=[0.6, 0.3, 0.1]))
    cats = [CATEGORIES[int(rng.integers(len(CATEGORIES)))] for _ in range(n)]
    # objects face the camera (local +x, the camera is at +x), side by side along y, the first
    # one square to the view and the others turned a little
    view_yaw = float(rng.choice([0.0, 0.0, 0.7, -0.7, 1.57, -1.57])) + float(rng.uniform(-0.25, 0.25))
    furniture = [_target(rng, pal, cat) for cat in cats]
    radii = [0.5 * math.hypot(f.size[0], f.size[1]) for f in furniture]
    gap = 0.15
    y = (sum(2 * r for r in radii) + gap * (n - 1)) / 2  # left edge of the row
    meshes, categories = [], {}
    for k, (f, radius) in enumerate(zip(furniture, radii)):
        cy = y - radius
        y -= 2 * radius + gap
        x = float(rng.uniform(-0.2, 0.2)) * radius if n > 1 else 0.0
        yaw = view_yaw + (float(rng.uniform(-0.4, 0.4)) if k else 0.0)
        iid = k + 1
        meshes.append(f.mesh.transformed(pose(yaw, (x, cy, 0.0))).with_id(iid))
        categories[iid] = CATEGORY_IDS[f.kind]
    objects = Mesh.concat(meshes)
    lo, hi = objects.bounds()
    center = (lo + hi) / 2
    extent = float(np.max(hi - lo))
    # camera: in front (+x), slightly above, looking at the centre; distance frames the group
    elev = float(rng.uniform(0.05, 0.5))
    K = intrinsics_from_hfov(max(1, round(120 * aspect)), 120, HFOV_DEG)
    vfov = 2 * math.atan(K.height / 2 / K.fy)
    fit = 0.5 * max(hi[2] - lo[2], (hi[1] - lo[1]) * K.height / K.width)
    dist = max(fit / math.tan(vfov / 2) * float(rng.uniform(1.0, 1.45)) + 0.5 * (hi[0] - lo[0]), 0.6)
    azim = float(rng.uniform(-0.35, 0.35))
    cam = center + dist * np.array([math.cos(elev) * math.cos(azim), math.cos(elev) * math.sin(azim), math.sin(elev)])
    cam[2] = max(cam[2], 0.15)
    T = _look_at(cam, center)
    mesh = Mesh.concat([objects, _backdrop(rng, pal)])
    shade, origin = _shade_map(objects)
    ambient, lights = _studio_lights(rng, center, extent)
    scene = Scene(key, mesh, np.zeros(shade.shape, np.float32), shade, origin, _MAP_CELL, [ambient], [lights], float(rng.uniform(0.9, 1.2)))
    return scene, T, categories


def catalog_samples(count: int, seed: int, width: int = 160, height: int = 120, split: str = "train", context: float = 0.5,
                    homes: float = 0.0, extra_classes: bool = False) -> Iterator[CatalogSample]:
    """``count`` catalog images; (seed, split) fixes them all, and splits never share a sample.

    ``context`` / ``homes``: the shares of lifestyle shots (targets in a furnished room corner) and
    of home photos (see the module); the rest are product shots.

    Instance ids are the labeled instances' (targets; with ``extra_classes`` the other furniture
    too, category ids from extra_class_id), 0 elsewhere (walls, floors and unlabeled pieces); only
    instances with visible pixels are in ``categories``. The images do not depend on
    ``extra_classes``, only the labels do.
    """
    from curator.sim.render import Renderer  # EGL only when images are actually wanted

    from curator.sim.agent import AgentConfig, process_depth

    sensor = AgentConfig()  # the agent's depth range, so catalog depth looks like the robot's
    renderer = Renderer(width, height, max_batch=_BATCH, cache_size=_BATCH)
    K = intrinsics_from_hfov(width, height, HFOV_DEG)
    for start in range(0, count, _BATCH):
        shots = [catalog_scene(split, seed, k, width / height, context, homes, extra_classes) for k in range(start, min(count, start + _BATCH))]
        out = renderer.render([s for s, _, _ in shots], [T for _, T, _ in shots], K, sensor_noise=0.01, noise_seeds=[float(start + k) for k in range(len(shots))])
        for k, (scene, _, cats) in enumerate(shots):
            ids = np.where(np.isin(out.ids[k], np.fromiter(cats, np.int64, len(cats))), out.ids[k], 0).astype(out.ids[k].dtype)
            present = set(np.unique(ids).tolist())
            yield CatalogSample(out.rgb[k], ids, {i: c for i, c in cats.items() if i in present}, process_depth(out.depth[k], sensor),
                                shots[k][1], K)
        for key in {scene.key for scene, _, _ in shots}:
            renderer.forget(key)
    renderer.release()
