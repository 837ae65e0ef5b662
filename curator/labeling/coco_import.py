"""Import a COCO instances file returned by annotators into the ``labels`` table.

Everything is checked before anything is kept, and every problem is reported in one
:class:`CocoImportError` (``problems`` holds one line each, naming the annotation, image or
category id and what is wrong), so an annotator fixes the file in one pass and nothing is ever
half-imported. Checks:

- the file: JSON with ``images``, ``annotations`` and ``categories`` lists;
- categories: integer ids, unique; names are the run's categories' (settings.categories; the
  COCO spelling of one with a COCO class, ``potted plant`` with a space, is accepted; case is
  ignored). A category the run does not name is an error only for the annotations that use it
  (annotation tools often carry extra labels). Ids may differ from curator's: annotations are
  mapped through the names;
- images: integer ids >= 0 (Label Studio's COCO export counts from 0; curator's exports from 1), unique; ``file_name`` (its base name without extension, so a tool may
  add folders or change .png to .jpg) matches exactly one frame of the input frames table and no
  two images match the same frame; width and height equal the frame's; the key fields, when
  present, agree with the file name; the image file exists in the images folder, when one is given;
- annotations: integer ids >= 0, unique; ``image_id`` and ``category_id`` refer to entries of the
  file; ``bbox`` is four finite numbers with w, h > 0 inside the image (``EDGE_TOLERANCE``);
  ``segmentation`` is a list of polygons, each with an even number >= 6 of finite coordinates
  inside the image, or an RLE whose size is the image's; the segmentation covers at least one
  pixel; ``iscrowd`` is 0 or 1 (crowd masks - CVAT's mask shapes - are imported as objects).
  An annotation without segmentation is an error with ``box_only='error'`` (the default), is
  skipped with ``'ignore'`` (Label Studio exports each rectangle as a box-only annotation beside
  the polygon of the same object), or has its box filled as its mask with ``'fill'``.

Masks come from the segmentation (boxes are recomputed from the masks, as the oracle does), so an
export -> import round trip gives back the same ``labels`` rows. Images listed with no annotation
are imported as "labeled, empty"; frames not listed stay unlabeled.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from curator.categories import PAPER_CATEGORIES, CategorySet
from curator.store.frames import FrameKey
from curator.labeling.oracle import label_rows
from curator.labeling.polygons import segmentation_to_mask

EDGE_TOLERANCE = 0.5
"""How far (pixels) a box edge or polygon vertex may lie outside the image (sub-pixel drags)."""

IMPORT_SOURCE = "coco"
BOX_ONLY_MODES = ("error", "ignore", "fill")
MAX_LISTED = 200  # problems listed in the error message (all are kept in .problems)


class CocoImportError(ValueError):
    """A COCO file that cannot be imported; ``problems`` lists each problem on its own line."""

    def __init__(self, source: str, problems: list[str]):
        self.source = source
        self.problems = list(problems)
        listed = "\n".join(f"  - {p}" for p in self.problems[:MAX_LISTED])
        more = f"\n  ... and {len(self.problems) - MAX_LISTED} more" if len(self.problems) > MAX_LISTED else ""
        super().__init__(f"{source}: {len(self.problems)} problem(s), nothing imported:\n{listed}{more}")


@dataclass(frozen=True)
class FrameInfo:
    key: FrameKey
    width: int
    height: int


@dataclass
class ImportResult:
    rows: list[dict[str, Any]]
    images: int
    annotations: int
    empty_images: int


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _stem(file_name: str) -> str:
    base = file_name.replace("\\", "/").rsplit("/", 1)[-1]
    return base.rsplit(".", 1)[0] if "." in base else base


def _fmt(v: Any) -> str:
    text = json.dumps(v) if not isinstance(v, str) else repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def read_coco_file(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as e:
        raise CocoImportError(str(path), [f"cannot read the file: {e.strerror}"]) from None
    except json.JSONDecodeError as e:
        raise CocoImportError(str(path), [f"not valid JSON: {e.msg} at line {e.lineno}, column {e.colno}"]) from None
    return data


def import_coco(
    coco: Mapping[str, Any] | str | Path,
    frames: Mapping[str, FrameInfo],
    images_dir: str | Path | None = None,
    box_only: str = "error",
    source: str = IMPORT_SOURCE,
    categories: CategorySet = PAPER_CATEGORIES,
) -> ImportResult:
    """Validate a COCO instances file against ``frames`` ({file stem: FrameInfo}) and the run's
    ``categories`` -> ``labels`` rows.

    Raises CocoImportError listing every problem; returns rows only when there is none.
    ``box_only``: what to do with annotations that have no segmentation ('error', 'ignore', 'fill').
    """
    if box_only not in BOX_ONLY_MODES:
        raise ValueError(f"box_only must be one of {BOX_ONLY_MODES}, got {box_only!r}")
    where = str(coco) if isinstance(coco, (str, Path)) else "COCO file"
    data = read_coco_file(coco) if isinstance(coco, (str, Path)) else coco
    _check_sections(data, where)
    problems: list[str] = []
    file_categories = _read_categories(data["categories"], categories, problems)
    image_frames = _match_images(data["images"], frames, Path(images_dir) if images_dir is not None else None, problems)
    known_images = {im.get("id") for im in data["images"] if isinstance(im, Mapping) and _is_int(im.get("id"))}
    per_image = _read_annotations(data["annotations"], known_images, image_frames, file_categories, box_only, problems)
    if problems:
        raise CocoImportError(where, problems)
    return _result(image_frames, per_image, source)


def _check_sections(data: Any, where: str) -> None:
    """The file must be an object with ``images``, ``annotations`` and ``categories`` lists."""
    if not isinstance(data, Mapping):
        raise CocoImportError(where, ["the file must hold a JSON object with images, annotations and categories"])
    problems = [
        f"top level: {section!r} must be a list (got {type(data.get(section)).__name__})"
        for section in ("images", "annotations", "categories")
        if not isinstance(data.get(section), list)
    ]
    if problems:
        raise CocoImportError(where, problems)


@dataclass
class _Categories:
    """The file's categories: file id -> curator id (None: a category the run does not name), and
    names; ``run``: the run's categories."""

    curator_id: dict[int, int | None]
    names: dict[int, str]
    run: CategorySet = PAPER_CATEGORIES


def _read_categories(categories: list[Any], run: CategorySet, problems: list[str]) -> _Categories:
    """Map the file's category ids to the run's through the names (ids may differ)."""
    lookup = run.lookup()
    out = _Categories({}, {}, run)
    for i, cat in enumerate(categories):
        cid = cat.get("id") if isinstance(cat, Mapping) else None
        if not _is_int(cid):
            problems.append(f"categories[{i}]: id must be an integer (got {_fmt(cid)})")
            continue
        if cid in out.curator_id:
            problems.append(f"category id {cid}: listed twice")
            continue
        name = cat.get("name")
        if not isinstance(name, str):
            problems.append(f"categories[{i}]: name must be a string (got {_fmt(name)})")
        out.names[cid] = str(name)
        out.curator_id[cid] = lookup.get(str(name).strip().lower()) if isinstance(name, str) else None
    return out


def _match_images(
    images: list[Any], frames: Mapping[str, FrameInfo], images_dir: Path | None, problems: list[str]
) -> dict[int, FrameInfo]:
    """File image id -> the frame it shows, for the images without a problem."""
    image_frames: dict[int, FrameInfo] = {}
    frame_owner: dict[FrameKey, int] = {}
    for i, im in enumerate(images):
        if not isinstance(im, Mapping):
            problems.append(f"images[{i}]: must be an object")
            continue
        iid = im.get("id")
        label = f"image id {iid}" if _is_int(iid) else f"images[{i}]"
        if not _is_int(iid) or iid < 0:
            problems.append(f"{label}: id must be an integer >= 0 (got {_fmt(iid)})")
            continue
        if iid in image_frames:
            problems.append(f"image id {iid}: listed twice")
            continue
        fname = im.get("file_name")
        if not isinstance(fname, str) or not fname:
            problems.append(f"{label}: file_name is missing")
            continue
        info = frames.get(_stem(fname))
        if info is None:
            problems.append(
                f"{label} ({fname!r}): matches no frame of the input (exported names look like "
                f"<scene_id>_e0003_f0042.png; was the file renamed?)"
            )
            continue
        found = _image_problems(f"{label} ({fname!r})", im, fname, info, frame_owner, images_dir)
        problems += found
        if not found:
            image_frames[iid] = info
            frame_owner[info.key] = iid
    return image_frames


def _image_problems(
    label: str, im: Mapping[str, Any], fname: str, info: FrameInfo, frame_owner: dict[FrameKey, int], images_dir: Path | None
) -> list[str]:
    """What is wrong with an image that matched ``info`` by name: frame taken, size, key fields, file."""
    problems = []
    if info.key in frame_owner:
        problems.append(f"{label}: same frame as image id {frame_owner[info.key]}")
    size = (im.get("width"), im.get("height"))
    if not all(_is_int(v) for v in size):
        problems.append(f"{label}: width and height must be integers (got {_fmt(size[0])}, {_fmt(size[1])})")
    elif size != (info.width, info.height):
        problems.append(f"{label}: size {im.get('width')}x{im.get('height')} differs from the frame's {info.width}x{info.height}")
    for field, want in (("scene_id", info.key.scene_id), ("episode_index", info.key.episode_index),
                        ("frame_index", info.key.frame_index)):
        if field in im and im[field] != want:
            problems.append(f"{label}: {field} {_fmt(im[field])} disagrees with the file name ({_fmt(want)})")
    if images_dir is not None:
        base = fname.replace("\\", "/").rsplit("/", 1)[-1]
        if not (images_dir / base).is_file() and not (images_dir / fname).is_file():
            problems.append(f"{label}: no such file in {images_dir}")
    return problems


_Objects = dict[int, list[tuple[int, np.ndarray, int]]]
"""File image id -> its objects as (annotation id, mask, curator category id)."""


def _read_annotations(
    annotations: list[Any], known_images: set[Any], image_frames: dict[int, FrameInfo], categories: _Categories,
    box_only: str, problems: list[str],
) -> _Objects:
    """Check every annotation; the masks of the good ones, per image."""
    seen_ids: set[int] = set()
    per_image: _Objects = {}
    for i, ann in enumerate(annotations):
        if not isinstance(ann, Mapping):
            problems.append(f"annotations[{i}]: must be an object")
            continue
        aid = ann.get("id")
        label = f"annotation id {aid}" if _is_int(aid) else f"annotations[{i}]"
        if not _is_int(aid) or aid < 0:
            problems.append(f"{label}: id must be an integer >= 0 (got {_fmt(aid)})")
        elif aid in seen_ids:
            problems.append(f"{label}: id used twice")
        else:
            seen_ids.add(aid)
        iid = ann.get("image_id")
        if not _is_int(iid) or iid not in known_images:
            problems.append(f"{label}: image_id {_fmt(iid)} is not an image of the file")
            continue
        label += f" (image {iid})"
        cat = _annotation_category(label, ann.get("category_id"), categories, problems)
        if not _is_int(ann.get("iscrowd", 0)) or ann.get("iscrowd", 0) not in (0, 1):
            problems.append(f"{label}: iscrowd must be 0 or 1 (got {_fmt(ann.get('iscrowd'))})")
        info = image_frames.get(iid)
        if info is None:
            continue  # the image itself has a problem; box and shape cannot be checked against it
        mask = _annotation_mask(label, ann, info.width, info.height, box_only, problems)
        if mask is not None and cat is not None and _is_int(aid):
            per_image.setdefault(iid, []).append((aid, mask, cat))
    return per_image


def _annotation_category(label: str, cid: Any, categories: _Categories, problems: list[str]) -> int | None:
    """Curator's category id of an annotation's ``category_id`` (None, with a problem, when there is none)."""
    if not _is_int(cid) or cid not in categories.curator_id:
        problems.append(f"{label}: category_id {_fmt(cid)} is not a category of the file")
        return None
    if categories.curator_id[cid] is None:
        problems.append(f"{label}: category {cid} ({categories.names[cid]!r}) is not a curator category of this run "
                        f"({categories.run.describe()}: settings.categories); rename it in the file, or add it to settings.categories")
    return categories.curator_id[cid]


def _bbox_ok(label: str, bbox: Any, w: int, h: int, problems: list[str]) -> bool:
    """Whether ``bbox`` is a usable [x, y, w, h] inside the image (a missing one is no problem)."""
    if bbox is None:
        return False  # boxes are recomputed from masks; a missing bbox is fine when there is a segmentation
    if not (isinstance(bbox, list) and len(bbox) == 4 and all(_is_num(v) for v in bbox)):
        problems.append(f"{label}: bbox must be 4 finite numbers [x, y, w, h] (got {_fmt(bbox)})")
        return False
    x, y, bw, bh = (float(v) for v in bbox)
    if bw <= 0 or bh <= 0:
        problems.append(f"{label}: bbox {_fmt(bbox)} has width or height <= 0")
        return False
    if x < -EDGE_TOLERANCE or y < -EDGE_TOLERANCE or x + bw > w + EDGE_TOLERANCE or y + bh > h + EDGE_TOLERANCE:
        problems.append(f"{label}: bbox {_fmt(bbox)} extends outside the {w}x{h} image")
        return False
    return True


def _annotation_mask(label: str, ann: Mapping[str, Any], w: int, h: int, box_only: str, problems: list[str]) -> np.ndarray | None:
    """The annotation's mask from its segmentation (or its box, with ``box_only='fill'``); None
    when it has none or a problem."""
    bbox = ann.get("bbox")
    box_ok = _bbox_ok(label, bbox, w, h, problems)
    seg = ann.get("segmentation")
    mask = None
    if seg is None or (isinstance(seg, list) and len(seg) == 0):
        if box_only == "error":
            problems.append(f"{label}: no segmentation (draw a polygon or mask, or import with box_only: fill / ignore)")
        elif box_only == "fill" and box_ok:
            x, y, bw, bh = (float(v) for v in bbox)
            mask = np.zeros((h, w), bool)
            mask[max(0, round(y)) : min(h, round(y + bh)), max(0, round(x)) : min(w, round(x + bw))] = True
        elif box_only == "fill" and bbox is None:
            problems.append(f"{label}: neither a segmentation nor a bbox")
    elif isinstance(seg, list):
        mask = _polygons_mask(label, seg, w, h, problems)
    elif isinstance(seg, Mapping):
        mask = _rle_mask(label, seg, w, h, problems)
    else:
        problems.append(f"{label}: segmentation must be a list of polygons or an RLE object (got {_fmt(seg)})")
    if mask is not None and not mask.any():
        problems.append(f"{label}: segmentation covers no pixel")
        return None
    return mask


def _polygons_mask(label: str, seg: list[Any], w: int, h: int, problems: list[str]) -> np.ndarray | None:
    """The mask of a polygon list, when every polygon is well formed and inside the image."""
    shape_ok = True
    for j, poly in enumerate(seg):
        if not isinstance(poly, list) or not all(_is_num(v) for v in poly):
            problems.append(f"{label}: polygon {j} must be a list of finite numbers")
            shape_ok = False
        elif len(poly) % 2 or len(poly) < 6:
            problems.append(f"{label}: polygon {j} has {len(poly)} coordinates; a polygon needs an even number >= 6 (x, y pairs, 3+ points)")
            shape_ok = False
        else:
            xs, ys = np.asarray(poly[0::2], float), np.asarray(poly[1::2], float)
            if (xs.min() < -EDGE_TOLERANCE or ys.min() < -EDGE_TOLERANCE or xs.max() > w + EDGE_TOLERANCE
                    or ys.max() > h + EDGE_TOLERANCE):
                problems.append(f"{label}: polygon {j} has points outside the {w}x{h} image")
                shape_ok = False
    return segmentation_to_mask(seg, h, w) if shape_ok else None


def _rle_mask(label: str, seg: Mapping[str, Any], w: int, h: int, problems: list[str]) -> np.ndarray | None:
    """The mask of a COCO RLE whose size is the image's."""
    size, counts = seg.get("size"), seg.get("counts")
    if not (isinstance(size, list) and all(_is_int(v) for v in size)):
        problems.append(f"{label}: RLE size must be a list [height, width] of integers (got {_fmt(size)})")
    elif size != [h, w]:
        problems.append(f"{label}: RLE size {_fmt(size)} differs from the image's [height, width] [{h}, {w}]")
    elif not isinstance(counts, (str, list)):
        problems.append(f"{label}: RLE counts must be a string or a list of integers")
    else:
        try:
            return segmentation_to_mask(seg, h, w)
        except Exception as e:  # noqa: BLE001 - pycocotools raises bare exceptions on bad RLE
            problems.append(f"{label}: unreadable RLE ({e})")
    return None


def _result(image_frames: dict[int, FrameInfo], per_image: _Objects, source: str) -> ImportResult:
    """``labels`` rows of every listed image, in frame order (an image without objects is "labeled, empty")."""
    rows: list[dict[str, Any]] = []
    empty = 0
    for iid, info in sorted(image_frames.items(), key=lambda kv: kv[1].key):
        objects = sorted(per_image.get(iid, []), key=lambda t: t[0])
        empty += not objects
        rows += label_rows(info.key, [m for _, m, _ in objects], [c for _, _, c in objects], info.height, info.width, source)
    return ImportResult(rows=rows, images=len(image_frames), annotations=sum(len(v) for v in per_image.values()), empty_images=empty)
