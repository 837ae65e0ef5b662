"""``import``: labels from a COCO file returned by annotators (CVAT, Label Studio, ...).

Images are matched to the frames of the frames input by file name (the names the export stage
gave them); every problem in the file is reported at once, with the annotation / image /
category id and what is wrong, and nothing is imported until the file is clean (see
curator.labeling.coco_import for the checks).

The file's content (SHA-256) enters the cache key: when the annotators send a corrected file,
saving it over the old one reruns the stage and everything downstream; the summary records the
digest too.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Literal

from pydantic import Field

from curator.pipeline import StageContext, StageParams, follows_categories, stage
from curator.pipeline.manifest import path_params_fingerprint


class ImportParams(StageParams):
    annotations: str = Field(description="COCO instances JSON returned by the annotators (relative to the current directory).")
    images: str | None = Field(
        None, description="Folder of the annotated images, to check every listed image exists; default: images/ beside the file, if present."
    )
    box_only: Literal["error", "ignore", "fill"] = Field(
        "error",
        description="Annotations without a segmentation: report them ('error'), skip them ('ignore': Label Studio's box "
        "duplicates of polygons), or fill their box as the mask ('fill').",
    )
    label_source: str = Field("coco", description="Value of the labels table's label_source column (e.g. 'cvat', 'vendor-x').")


@stage("import", params=ImportParams, outputs=("labels",), version="1", needs=("frames",),
       fingerprint=path_params_fingerprint("annotations"), categories=follows_categories)
def import_labels(ctx: StageContext, params: ImportParams) -> dict:
    """Import a COCO file from annotators as labels, matched to frames by file name; every problem reported at once."""
    from curator.labeling.coco_import import FrameInfo, import_coco
    from curator.store.frames import frame_stem, iter_frames, key_of

    path = Path(params.annotations)
    if params.images is not None:
        images_dir: Path | None = Path(params.images)
        if not images_dir.is_dir():
            raise FileNotFoundError(f"images folder {images_dir} does not exist")
    else:
        images_dir = path.parent / "images" if (path.parent / "images").is_dir() else None
    frames = {}
    for row in iter_frames(ctx.input_table("frames"), columns=("width", "height")):
        key = key_of(row)
        frames[frame_stem(key)] = FrameInfo(key, int(row["width"]), int(row["height"]))
    result = import_coco(path, frames, images_dir, params.box_only, params.label_source, ctx.categories)
    ctx.write("labels", result.rows)
    return {
        "file": str(path.resolve()),
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "images": result.images,
        "annotations": result.annotations,
        "empty_images": result.empty_images,
    }
