"""The category set of a run: the target classes every table, map channel, export and model head
follows (ids 1..C in list order; 0 is background).

A pipeline names its categories in ``settings.categories`` (curator.pipeline.config); stages get
them as ``ctx.categories``, a :class:`CategorySet`. The default is the paper's six,
:data:`PAPER_CATEGORIES` (chair, couch, potted_plant, bed, toilet, tv): the built-in simulator and
the built-in detector know only those. Each category may carry its COCO 2017 class (an id, or a
name such as ``potted plant``), so a torchvision model trained on COCO maps onto any subset of its
80 classes; a name that is a COCO class (``_`` for a space, any case) gets that class without
saying so, and a category with none needs a head fine-tuned for it.

COCO category ids in exports are curator's own ids, so they start at 1. The module constants
(CATEGORIES, NUM_CLASSES, CATEGORY_IDS, ...) are the paper set's values, for the code that only
ever runs on the simulator.
"""

from __future__ import annotations

import colorsys
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

BACKGROUND_ID = 0

COCO_2017: tuple[str, ...] = (
    "__background__", "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat",
    "traffic light", "fire hydrant", "N/A", "stop sign", "parking meter", "bench", "bird", "cat", "dog", "horse",
    "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "N/A", "backpack", "umbrella", "N/A", "N/A", "handbag",
    "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball", "kite", "baseball bat", "baseball glove",
    "skateboard", "surfboard", "tennis racket", "bottle", "N/A", "wine glass", "cup", "fork", "knife", "spoon", "bowl",
    "banana", "apple", "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair",
    "couch", "potted plant", "bed", "N/A", "dining table", "N/A", "N/A", "toilet", "N/A", "tv", "laptop", "mouse",
    "remote", "keyboard", "cell phone", "microwave", "oven", "toaster", "sink", "refrigerator", "N/A", "book",
    "clock", "vase", "scissors", "teddy bear", "hair drier", "toothbrush",
)  # fmt: skip
"""COCO 2017 class names by their original COCO id (0 = background, 'N/A' = an unused id): the
order of a torchvision COCO model's 91 outputs (torchvision.models._meta._COCO_CATEGORIES)."""

PALETTE: tuple[tuple[int, int, int], ...] = (
    (230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180), (70, 240, 240),
    (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128), (220, 190, 255), (170, 110, 40), (255, 250, 200),
    (128, 0, 0), (170, 255, 195), (128, 128, 0), (255, 215, 180), (0, 0, 128), (128, 128, 128),
)
"""Distinct RGB colours for category ids 1.. in order (the paper's six take the first six);
beyond them, hues spaced by the golden angle."""

NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
RESERVED_NAMES = ("background", "average", "all")
"""Names the tables use for something else: the background class, the mean over categories
(metrics), every category together (label quality)."""


class CategoryError(ValueError):
    """A category list that cannot be a run's category set; the message names the entry and the fix."""


def coco_id_of(coco_name: str) -> int | None:
    """The COCO 2017 id of a class name ('potted plant', 'potted_plant' and 'Potted Plant' alike), or None."""
    wanted = coco_name.replace("_", " ").strip().lower()
    if wanted in ("n/a", "__background__"):
        return None
    return next((i for i, n in enumerate(COCO_2017) if n == wanted), None)


def category_color(category_id: int) -> tuple[int, int, int]:
    """The RGB colour of category id ``category_id`` (0: black, the background)."""
    if category_id == BACKGROUND_ID:
        return (0, 0, 0)
    if category_id <= len(PALETTE):
        return PALETTE[category_id - 1]
    hue = (category_id * 0.618033988749895) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.75, 0.95)
    return (round(r * 255), round(g * 255), round(b * 255))


@dataclass(frozen=True)
class CategorySet:
    """The target categories of a run: names in id order (id = index + 1) and each one's COCO 2017
    id (None: not a COCO class, so a COCO model cannot predict it before a head is fine-tuned)."""

    names: tuple[str, ...]
    coco_ids: tuple[int | None, ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.coco_ids):
            raise CategoryError(f"{len(self.names)} names but {len(self.coco_ids)} COCO ids")

    @property
    def num_classes(self) -> int:
        """C."""
        return len(self.names)

    @property
    def num_classes_with_bg(self) -> int:
        """C + 1: the length of every class distribution."""
        return len(self.names) + 1

    @cached_property
    def ids(self) -> dict[str, int]:
        return {name: i + 1 for i, name in enumerate(self.names)}

    @property
    def colors(self) -> tuple[tuple[int, int, int], ...]:
        """RGB per id, index 0 the background."""
        return tuple(category_color(i) for i in range(self.num_classes_with_bg))

    @property
    def is_paper(self) -> bool:
        """Whether these are the paper's six (what the simulator and the built-in detector know)."""
        return self.names == PAPER_NAMES

    def id_of(self, name: str) -> int:
        """Id of a category name; a KeyError naming the known ones."""
        try:
            return self.ids[name]
        except KeyError:
            raise KeyError(f"unknown category {name!r}; this run's categories: {self.describe()}") from None

    def name_of(self, category_id: int) -> str:
        """Name of a category id (0 -> 'background')."""
        if category_id == BACKGROUND_ID:
            return "background"
        if not 0 < category_id <= self.num_classes:
            raise KeyError(f"category id {category_id} is not one of 1..{self.num_classes} ({self.describe()})")
        return self.names[category_id - 1]

    def coco_name(self, name: str) -> str | None:
        """The COCO 2017 class name of a category (None: not a COCO class)."""
        cid = self.coco_ids[self.id_of(name) - 1]
        return None if cid is None else COCO_2017[cid]

    def lookup(self) -> dict[str, int]:
        """Lower-case spelling -> id: each name, and its COCO name ('potted plant' for potted_plant),
        so files from annotation tools that use COCO's spelling map too."""
        out: dict[str, int] = {}
        for i, name in enumerate(self.names):
            out[name.lower()] = i + 1
            if self.coco_ids[i] is not None:
                out.setdefault(COCO_2017[self.coco_ids[i]].lower(), i + 1)
        return out

    def not_in_coco(self) -> tuple[str, ...]:
        """The categories no COCO model predicts (they need a fine-tuned head)."""
        return tuple(n for n, c in zip(self.names, self.coco_ids) if c is None)

    def describe(self) -> str:
        return ", ".join(self.names)

    def mismatch(self, other: Sequence[str] | None) -> str | None:
        """Why names recorded elsewhere (a manifest, a model card; None: the paper's six, written
        before categories were recorded) are not this set, or None when they are."""
        theirs = PAPER_NAMES if other is None else tuple(other)
        if theirs == self.names:
            return None
        return f"[{', '.join(theirs)}] instead of [{self.describe()}]"


def category_set(entries: Sequence[str | Mapping[str, Any]]) -> CategorySet:
    """A CategorySet from ``settings.categories`` entries: a name, or ``{name, coco}`` where coco
    is a COCO 2017 id or class name. Raises CategoryError naming the entry and the fix."""
    if not entries:
        raise CategoryError("the list is empty; name at least one category (or omit the key for the paper's six)")
    names: list[str] = []
    coco_ids: list[int | None] = []
    for i, entry in enumerate(entries):
        name, coco = (entry, None) if isinstance(entry, str) else (entry.get("name"), entry.get("coco"))
        where = f"categories[{i}]"
        if not isinstance(name, str) or not NAME_PATTERN.match(name):
            raise CategoryError(f"{where}: name {name!r} must be letters, digits, '_', '.' or '-' (no spaces: write "
                                "potted_plant for COCO's 'potted plant')")
        if name.lower() in RESERVED_NAMES:
            raise CategoryError(f"{where}: {name!r} is reserved ({', '.join(RESERVED_NAMES)} name other things); rename it")
        if name.lower() in (n.lower() for n in names):
            raise CategoryError(f"{where}: {name!r} is listed twice (names are compared ignoring case)")
        names.append(name)
        coco_ids.append(_coco_of(where, name, coco))
    duplicated = sorted({COCO_2017[c] for c in coco_ids if c is not None and coco_ids.count(c) > 1})
    if duplicated:
        raise CategoryError(f"COCO class(es) {', '.join(duplicated)} given to several categories; a COCO output maps to one")
    return CategorySet(tuple(names), tuple(coco_ids))


def _coco_of(where: str, name: str, coco: Any) -> int | None:
    """The COCO id an entry asks for (``coco``), else the one its name spells, else None."""
    if coco is None:
        return coco_id_of(name)
    if isinstance(coco, bool):
        raise CategoryError(f"{where}.coco: must be a COCO 2017 id (1..90) or class name, got {coco!r}")
    if isinstance(coco, int):
        if not 0 < coco < len(COCO_2017) or COCO_2017[coco] == "N/A":
            raise CategoryError(f"{where}.coco: {coco} is not a COCO 2017 class id (1..90 without the unused ones)")
        return coco
    if isinstance(coco, str) and (cid := coco_id_of(coco)) is not None:
        return cid
    raise CategoryError(f"{where}.coco: {coco!r} is not a COCO 2017 class name (e.g. 'cup', 'potted plant', 'dining table')")


CATEGORIES: tuple[str, ...] = ("chair", "couch", "potted_plant", "bed", "toilet", "tv")
"""The paper's categories, in id order (id = index + 1)."""
PAPER_NAMES = CATEGORIES

PAPER_CATEGORIES = category_set(CATEGORIES)
"""The paper's six with their COCO classes (62, 63, 64, 65, 70, 72): the default set."""

NUM_CLASSES = PAPER_CATEGORIES.num_classes  # C of the paper's set
NUM_CLASSES_WITH_BG = PAPER_CATEGORIES.num_classes_with_bg  # C + 1, the length of its class distributions

CATEGORY_IDS: dict[str, int] = dict(PAPER_CATEGORIES.ids)

# RGB colours (0-255), index = category id; used by exports and the Rerun annotation context.
CATEGORY_COLORS: tuple[tuple[int, int, int], ...] = PAPER_CATEGORIES.colors

# COCO 2017 names of the same six categories, for adapters of COCO-trained detectors.
COCO_NAMES: dict[str, str] = {name: PAPER_CATEGORIES.coco_name(name) for name in CATEGORIES}  # type: ignore[misc]


def category_id(name: str) -> int:
    """Id of a paper category name; raises a KeyError that lists the known names."""
    return PAPER_CATEGORIES.id_of(name)


def category_name(cat_id: int) -> str:
    """Name of a paper category id (0 -> 'background')."""
    return PAPER_CATEGORIES.name_of(cat_id)
