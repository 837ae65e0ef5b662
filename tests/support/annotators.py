"""Play the annotators of a COCO export: return the file they would send back, drawn from the
simulator's ground truth of each exported frame (for pipelines whose frames have none, such as
LeRobot datasets written from simulator episodes)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from curator.store.frames import FrameKey, frame_names
from curator.labeling.oracle import oracle_frame_labels


def annotate_export(export_dir: Path, truth: Mapping[FrameKey, Mapping[str, Any]],
                    categories: Mapping[tuple[str, int], int], out: Path) -> Path:
    """Write ``out``: ``export_dir``'s annotations.json with every exported image's objects as RLE
    masks. ``truth``: key of each frame that may be exported -> the simulator row it was made from
    (with ``instance_ids``); ``categories``: (scene_id of the key, instance id) -> category id."""
    coco = json.loads((export_dir / "annotations.json").read_text())
    stems = frame_names(truth)
    annotations = []
    for image in coco["images"]:
        key = stems[Path(image["file_name"]).stem]
        frame = {**truth[key], "scene_id": key.scene_id, "episode_index": key.episode_index, "frame_index": key.frame_index}
        for row in oracle_frame_labels(frame, categories):
            if row["category_id"] == 0:
                continue
            x0, y0, x1, y1 = row["box"]
            annotations.append({
                "id": len(annotations) + 1, "image_id": image["id"], "category_id": row["category_id"],
                "segmentation": {"size": [image["height"], image["width"]], "counts": row["mask_rle"]},
                "area": row["area"], "bbox": [x0, y0, x1 - x0, y1 - y0], "iscrowd": 0,
            })
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({**coco, "annotations": annotations}))
    return out
