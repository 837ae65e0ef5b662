"""Rerun logging of curator's tables: one small function per thing shown.

Every function takes the :class:`rerun.RecordingStream` to log to, so the same code serves
`curator inspect` (a file or a viewer) and live logging from a stage. Entity paths come from
:mod:`curator.viz.paths`; what never changes is logged ``static=True``.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import torch

from curator.categories import PAPER_CATEGORIES, CategorySet
from curator.geometry import frame_intrinsics, frame_pose
from curator.mapping import decode_masks
from curator.measures import category_probs, entropy, second_max
from curator.store.codecs import DEPTH_SCALE_MM, decode_ids
from curator.viz import paths
from curator.viz.map_data import TOPDOWN_MARGIN_CELLS, MapView, topdown_image
from curator.viz.paths import SCORE_GROUPS, EpisodePaths
from curator.viz.run_data import Detection, EpisodeData, Selection, paint_labels

SURFACE_COLOR = (150, 150, 150)
TRAJECTORY_COLOR = (0, 200, 255)
SELECTED_COLOR = (255, 0, 255)
SCORE_COLUMNS = tuple(c for cols in SCORE_GROUPS.values() for c in cols)
IMAGE_PLANE_M = 0.3
RULE_PATTERN = re.compile(r"([A-Za-z_]+)>([-+0-9.eE]+)")


def annotation_context(categories: CategorySet = PAPER_CATEGORIES) -> rr.AnnotationContext:
    """The one annotation context: every category id of the run with its name and colour (0 = background)."""
    colors = categories.colors
    infos = [rr.AnnotationInfo(id=0, label="background", color=colors[0])]
    infos += [rr.AnnotationInfo(id=i + 1, label=name, color=colors[i + 1]) for i, name in enumerate(categories.names)]
    return rr.AnnotationContext(infos)


def log_static_context(rec: rr.RecordingStream, categories: CategorySet = PAPER_CATEGORIES) -> None:
    """Static, recording-wide: the annotation context of the run's categories at the root."""
    rec.log(paths.ANNOTATIONS, annotation_context(categories), static=True)


def log_episode_static(rec: rr.RecordingStream, p: EpisodePaths, frames: pa.Table) -> bool:
    """World axes, the camera model when it never changes, the whole trajectory.

    Returns whether the pinhole was logged static (else each frame logs its own).
    """
    rec.log(p.world, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    K_cols = frames.select(["fx", "fy", "cx", "cy", "width", "height"]).to_pylist()
    static_pinhole = bool(K_cols) and all(k == K_cols[0] for k in K_cols)
    if static_pinhole and K_cols[0]["fx"] > 0:  # fx = 0: a source without intrinsics, no camera model
        rec.log(p.image, pinhole(K_cols[0]), static=True)
    poses = [frame_pose(r) for r in frames.select(["pose_matrix", "pose_x", "pose_y", "pose_z", "pose_yaw"]).to_pylist()]
    poses = [T for T in poses if np.isfinite(T).all()]  # a source without poses has none
    if poses:
        xyz = np.stack([T[:3, 3] for T in poses]).astype(np.float32)
        rec.log(p.trajectory, rr.LineStrips3D([xyz], colors=TRAJECTORY_COLOR, radii=0.02), static=True)
    return static_pinhole


def pinhole(k: dict[str, Any]) -> rr.Pinhole:
    K = frame_intrinsics(k)
    return rr.Pinhole(image_from_camera=K.matrix(), resolution=[K.width, K.height], camera_xyz=rr.ViewCoordinates.RDF,
                      image_plane_distance=IMAGE_PLANE_M)


def log_frame(rec: rr.RecordingStream, p: EpisodePaths, row: dict[str, Any], static_pinhole: bool,
              instance_categories: dict[int, int] | None = None) -> None:
    """One frames row at its ``frame`` time: camera pose, RGB, depth, GT segmentation."""
    rec.set_time(paths.TIMELINE, sequence=int(row["frame_index"]))
    T = frame_pose(row)
    if np.isfinite(T).all():  # sources without poses (NaN) leave the camera where it is
        rec.log(p.camera, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
    if not static_pinhole and row["fx"] > 0:
        rec.log(p.image, pinhole(row))
    fmt = "image/jpeg" if row.get("rgb_format") in ("jpeg", "jpg") else "image/png"
    rec.log(p.rgb, rr.EncodedImage(contents=row["rgb"], media_type=fmt))
    if row["depth"]:  # empty: a source without depth
        rec.log(p.depth, rr.EncodedDepthImage(row["depth"], media_type="image/png", meter=DEPTH_SCALE_MM))
    if row.get("instance_ids") is not None and instance_categories:
        ids = decode_ids(row["instance_ids"])
        lut = np.zeros(max(int(ids.max()), max(instance_categories)) + 1, np.uint16)
        for inst, cat in instance_categories.items():
            lut[inst] = cat
        rec.log(p.gt, rr.SegmentationImage(lut[ids], opacity=0.5))


def detection_measures(d: Detection) -> tuple[float, float]:
    """(u, entropy) of one detection: u = second max of the category probs (paper Eq. 4),
    entropy over all C+1 entries in nats (curator.measures' conventions)."""
    p = torch.from_numpy(d.probs)
    return float(second_max(category_probs(p))), float(entropy(p))


def log_detections(rec: rr.RecordingStream, p: EpisodePaths, frame: int, dets: Sequence[Detection], height: int, width: int,
                   categories: CategorySet = PAPER_CATEGORIES) -> None:
    """Boxes labelled with class, score, u and entropy; masks painted as the predicted segmentation."""
    rec.set_time(paths.TIMELINE, sequence=int(frame))
    if not dets:
        rec.log(p.detections, rr.Clear(recursive=False))
        rec.log(p.pred, rr.SegmentationImage(np.zeros((height, width), np.uint16), opacity=0.5))
        return
    labels = []
    for d in dets:
        u, h = detection_measures(d)
        labels.append(f"{categories.name_of(d.label)} {d.score:.2f} u={u:.2f} H={h:.2f}")
    rec.log(p.detections, rr.Boxes2D(array=np.stack([d.box for d in dets]), array_format=rr.Box2DFormat.XYXY,
                                     class_ids=[d.label for d in dets], labels=labels, show_labels=True))
    masks = decode_masks([d.mask_rle for d in dets], height, width)
    seg = paint_labels(masks, [d.label for d in dets], [d.score for d in dets], height, width)
    rec.log(p.pred, rr.SegmentationImage(seg, opacity=0.5))


def log_map_labels(rec: rr.RecordingStream, p: EpisodePaths, frame: int, labels: Sequence[tuple[int, str]],
                   height: int, width: int) -> None:
    """The 3D map's labels of one frame (category, mask) as a segmentation image."""
    rec.set_time(paths.TIMELINE, sequence=int(frame))
    seg = np.zeros((height, width), np.uint16)
    if labels:
        masks = decode_masks([rle for _, rle in labels], height, width)
        seg = paint_labels(masks, [c for c, _ in labels], [0.0] * len(labels), height, width)
    rec.log(p.map_labels, rr.SegmentationImage(seg, opacity=0.5))


def log_score_styles(rec: rr.RecordingStream, p: EpisodePaths, columns: Sequence[str]) -> None:
    for c in columns:
        rec.log(p.score(c), rr.SeriesLines(names=c), static=True)


def log_scores(rec: rr.RecordingStream, p: EpisodePaths, scores: pa.Table) -> None:
    """Each score column as a time series (one ``send_columns`` call per column)."""
    frames = scores.column("frame_index").to_numpy()
    for c in SCORE_COLUMNS:
        if c not in scores.column_names:
            continue
        values = scores.column(c).to_numpy().astype(np.float64)
        rec.send_columns(p.score(c), indexes=[rr.TimeColumn(paths.TIMELINE, sequence=frames)],
                         columns=rr.Scalars.columns(scalars=values))


def rule_thresholds(selections: Sequence[Selection], params: dict[str, Any]) -> dict[str, float]:
    """Score column -> threshold of one select stage: parsed from its rule strings
    (``u_max>0.1,disagreement>0.35(q0.9)``), else from its params (``u_threshold``, ...)."""
    out: dict[str, float] = {}
    for s in selections:
        for col, thr in RULE_PATTERN.findall(s.rule):
            out[col] = float(thr)
    rules = params.get("rules") or ()
    for name, col, key in (("u", "u_max", "u_threshold"), ("entropy", "entropy_max", "entropy_threshold")):
        if name in rules and col not in out and key in params:
            out[col] = float(params[key])
    return out


def log_selections(rec: rr.RecordingStream, p: EpisodePaths, selections: Sequence[Selection], scores: pa.Table | None,
                   positions: dict[int, np.ndarray], select_params: dict[str, dict[str, Any]] | None = None) -> None:
    """Chosen frames: a marker series per select stage, a text log line each, points in 3D,
    and each stage's rule thresholds as flat lines in the score plots."""
    score_rows = {r["frame_index"]: r for r in scores.to_pylist()} if scores is not None else {}
    stages = sorted({s.stage for s in selections})
    frames = sorted(score_rows) or sorted(positions)
    for stage in stages:
        mine = [s for s in selections if s.stage == stage]
        rec.log(p.selected_by(stage), rr.SeriesPoints(names=f"chosen by {stage}", markers="diamond", marker_sizes=6.0,
                                                      colors=SELECTED_COLOR), static=True)
        for col, thr in rule_thresholds(mine, (select_params or {}).get(stage, {})).items():
            if col in SCORE_COLUMNS and frames:
                path = p.threshold(stage, col)
                rec.log(path, rr.SeriesLines(names=f"{stage}: {col} > {thr:.3g}", colors=SELECTED_COLOR, widths=1.0), static=True)
                ends = [frames[0], frames[-1]]
                rec.send_columns(path, indexes=[rr.TimeColumn(paths.TIMELINE, sequence=ends)],
                                 columns=rr.Scalars.columns(scalars=[thr, thr]))
    for s in sorted(selections, key=lambda s: (s.frame, s.stage)):
        rec.set_time(paths.TIMELINE, sequence=int(s.frame))
        rec.log(p.selected_by(s.stage), rr.Scalars(s.score))
        r = score_rows.get(s.frame, {})
        detail = ", ".join(f"{c}={r[c]:.3g}" for c in ("u_max", "entropy_max", "disagreement") if c in r)
        rec.log(p.selection_log, rr.TextLog(f"frame {s.frame} chosen by {s.stage} (rule {s.rule}): rank {s.rank}, "
                                            f"score {s.score:.3g}" + (f"; {detail}" if detail else ""), level="INFO"))
    chosen = sorted({s.frame for s in selections if s.frame in positions})
    if chosen:
        best = {f: min(s.rank for s in selections if s.frame == f) for f in chosen}
        rec.log(p.selected_points, rr.Points3D(np.stack([positions[f] for f in chosen]), colors=SELECTED_COLOR, radii=0.06,
                                               labels=[f"#{best[f]} (frame {f})" for f in chosen], show_labels=False),
                static=True)


def log_map(rec: rr.RecordingStream, p: EpisodePaths, m: MapView) -> None:
    """Final map, static: object voxels as boxes in class colours, background voxels as grey
    points, and every voxel with accumulated disagreement coloured by it (turbo, log scale)."""
    centres, cls = m.centres, m.argmax_class
    obj = cls > 0
    half = np.full((int(obj.sum()), 3), m.voxel_m / 2, np.float32)
    rec.log(p.map_objects, rr.Boxes3D(centers=centres[obj], half_sizes=half, class_ids=cls[obj],
                                      fill_mode=rr.components.FillMode.Solid), static=True)
    rec.log(p.map_surfaces, rr.Points3D(centres[~obj], colors=SURFACE_COLOR, radii=m.voxel_m * 0.3), static=True)
    if m.disagreement is not None:
        d = m.disagreement
        hot = d > 1e-6
        rec.log(p.map_disagreement, rr.Points3D(centres[hot], colors=turbo(np.log1p(d[hot])), radii=m.voxel_m * 0.5,
                                                labels=[f"KL {v:.3g}" for v in d[hot]] if hot.sum() <= 2000 else None),
                static=True)


def log_topdown(rec: rr.RecordingStream, p: EpisodePaths, m: MapView, positions: dict[int, np.ndarray],
                colors: Sequence[tuple[int, int, int]] = PAPER_CATEGORIES.colors) -> None:
    rec.log(p.topdown_map, rr.Image(topdown_image(m, colors)), static=True)
    if not positions:
        return
    frames = sorted(positions)
    xy = m.world_to_pixel(np.stack([positions[f][:2] for f in frames]), TOPDOWN_MARGIN_CELLS)
    rec.log(p.topdown_trajectory, rr.LineStrips2D([xy], colors=TRAJECTORY_COLOR, radii=0.5), static=True)
    rec.send_columns(p.topdown_agent, indexes=[rr.TimeColumn(paths.TIMELINE, sequence=frames)],
                     columns=rr.Points2D.columns(positions=xy).partition([1] * len(frames)))
    rec.log(p.topdown_agent, rr.Points2D.from_fields(colors=SELECTED_COLOR, radii=2.0), static=True)


def turbo(x: np.ndarray) -> np.ndarray:
    """Values -> (n, 3) uint8 colours on matplotlib's turbo map, scaled to the values' range."""
    from matplotlib import colormaps

    x = np.asarray(x, np.float64)
    lo, hi = (float(x.min()), float(x.max())) if x.size else (0.0, 1.0)
    t = (x - lo) / (hi - lo) if hi > lo else np.zeros_like(x)
    return (colormaps["turbo"](t)[:, :3] * 255).astype(np.uint8)


def log_episode(rec: rr.RecordingStream, data: EpisodeData, m: MapView | None) -> dict[str, int]:
    """Everything of one episode; returns counts of what was logged."""
    p = EpisodePaths.of(data.info.scene_id, data.info.episode)
    frames = data.frames
    static_pinhole = log_episode_static(rec, p, frames)
    positions: dict[int, np.ndarray] = {}
    for batch in frames.to_batches(max_chunksize=64):
        for row in batch.to_pylist():
            log_frame(rec, p, row, static_pinhole, data.instance_categories)
            positions[row["frame_index"]] = frame_pose(row)[:3, 3]
            log_detections(rec, p, row["frame_index"], data.detections.get(row["frame_index"], []), row["height"], row["width"],
                           data.categories)
            if data.map_labels:
                log_map_labels(rec, p, row["frame_index"], data.map_labels.get(row["frame_index"], []), row["height"], row["width"])
    if data.scores is not None and data.scores.num_rows:
        log_score_styles(rec, p, [c for c in SCORE_COLUMNS if c in data.scores.column_names])
        log_scores(rec, p, data.scores)
    if data.selections:
        log_selections(rec, p, data.selections, data.scores, positions, data.select_params)
    if m is not None:
        log_map(rec, p, m)
        log_topdown(rec, p, m, positions, data.categories.colors)
    return {"frames": frames.num_rows, "detections": sum(len(v) for v in data.detections.values()),
            "selections": len(data.selections), "map_voxels": 0 if m is None else len(m.voxel_index),
            "map_labels": sum(len(v) for v in data.map_labels.values())}
