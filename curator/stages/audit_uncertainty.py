"""``audit_uncertainty``: do the detector's uncertain detections lie on objects, or on walls?

Inputs: a ``collect`` stage over simulated houses (``frames`` with ground-truth instance ids and
``instances``) and a ``detect`` stage over it. Every detection gets u = its second-largest category
probability (as in ``score``) and a place (curator.scoring.audit: on a target of its own class,
on a target of another class, on other furniture, on structure). The report gives, for all
detections and for those with u > each threshold, the share in each place: if most uncertain
detections lie on structure, an uncertainty reward cannot tell a policy where objects are.

Writes ``audit.md`` (stamped with date, the commit rendering it, config hash, CPU and the commits
of the stages it measured) and ``audit.csv`` (the table) and ``detections.csv`` (u, score, label
and place of every detection); the summary's ``report`` is the Markdown table.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from pydantic import Field

from curator.pipeline import StageContext, StageInputError, StageParams, stage
from curator.store.reports import publish, stamp


class AuditUncertaintyParams(StageParams):
    thresholds: list[float] = Field([0.1, 0.2, 0.3], min_length=1, description="Values of delta: rows for detections with u > delta.")
    publish_dir: str | None = Field(None, description="Also copy audit.md and audit.csv here (e.g. benchmarks/results).")


def _frame_ids(frames: pd.DataFrame, stage_name: str) -> dict[tuple, np.ndarray]:
    from curator.store.codecs import decode_ids

    if frames["instance_ids"].isna().any():
        raise StageInputError(
            f"stage {stage_name!r}: some frames have no ground-truth instance ids (frames from a robot log?); "
            "audit_uncertainty needs simulated frames: give it a collect stage over the built-in simulator"
        )
    return {(r.scene_id, r.episode_index, r.frame_index): decode_ids(r.instance_ids).reshape(r.height, r.width)
            for r in frames.itertuples(index=False)}


def _second_max(probs: pd.Series) -> np.ndarray:
    """u of every detection: the second-largest category probability, the measure ``score`` uses."""
    import torch

    from curator.categories import NUM_CLASSES_WITH_BG
    from curator.measures import category_probs, second_max

    if probs.empty:
        return np.zeros(0)
    p = torch.as_tensor(np.stack(probs.to_numpy()).reshape(-1, NUM_CLASSES_WITH_BG), dtype=torch.float32)
    return second_max(category_probs(p)).numpy()


@stage("audit_uncertainty", params=AuditUncertaintyParams, outputs=(), version="1", needs=("frames", "instances", "detections"))
def audit_uncertainty(ctx: StageContext, params: AuditUncertaintyParams) -> dict:
    """Share of (uncertain) detections on targets, other furniture and structure."""
    from curator.detectors.rle import rle_to_mask
    from curator.scoring.audit import attribute, audit_table, report_markdown

    frames = ctx.input_table("frames").read(["scene_id", "episode_index", "frame_index", "width", "height", "instance_ids"]).to_pandas()
    instances = ctx.input_table("instances").read(["scene_id", "instance_id", "category_id"]).to_pandas()
    detections = ctx.input_table("detections").read(
        ["scene_id", "episode_index", "frame_index", "mask_rle", "score", "label", "probs"]).to_pandas()
    ids = _frame_ids(frames, ctx.stage_name)
    categories: dict[str, dict[int, int]] = {}
    for r in instances.itertuples(index=False):
        categories.setdefault(r.scene_id, {})[int(r.instance_id)] = int(r.category_id)

    us = _second_max(detections["probs"])
    rows = []
    for r, u in ctx.progress(zip(detections.itertuples(index=False), us), total=len(detections), description="detections"):
        key = (r.scene_id, r.episode_index, r.frame_index)
        if key not in ids:
            raise StageInputError(f"stage {ctx.stage_name!r}: a detection refers to frame {key}, which the frames table lacks; "
                                  "give it the collect stage the detect stage ran on")
        frame_ids = ids[key]
        mask = rle_to_mask(r.mask_rle, *frame_ids.shape)
        rows.append({"scene_id": r.scene_id, "episode_index": r.episode_index, "frame_index": r.frame_index,
                     "u": float(u), "score": float(r.score), "label": int(r.label),
                     "place": attribute(mask, frame_ids, categories.get(r.scene_id, {}), int(r.label))})
    per_detection = pd.DataFrame(rows, columns=["scene_id", "episode_index", "frame_index", "u", "score", "label", "place"])
    table = audit_table(per_detection, params.thresholds)
    _, line = stamp(ctx.cache_key, (inp.manifest.commit for inp in ctx.inputs.values()))
    text = report_markdown(table, len(frames), line)
    (ctx.stage_dir / "audit.md").write_text(text)
    table.to_csv(ctx.stage_dir / "audit.csv", index=False)
    per_detection.to_csv(ctx.stage_dir / "detections.csv", index=False)
    if params.publish_dir:
        publish(ctx.stage_dir, ("audit.md", "audit.csv"), params.publish_dir)
    on_target = table.loc[0, "target"] if len(per_detection) else float("nan")
    return {"report": text, "detections": len(per_detection), "share_on_targets": round(float(on_target), 3)}
