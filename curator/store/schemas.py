"""Arrow schemas of curator's tables, versioned.

This module is the source of truth; ``schemas/<table>.schema.json`` are generated from it
(``curator schemas --write``) and a test fails when they are stale. Readers validate every shard
against these schemas and name the table, shard and column on a mismatch.

Frames are addressed by (episode_index, frame_index). Boxes are pixel [x0, y0, x1, y1]
(x1, y1 exclusive); masks are COCO RLE (pycocotools, compressed ``counts`` as a string) at the
frame's full resolution. Class distributions have C + 1 entries: index 0 is background, index k
is category id k (see curator.categories). C is the run's category set's: the schemas here (and
``schemas/*.schema.json``) show the paper's six (7 entries); ``get_table(name, classes)`` gives a
table sized for another set, with the same name and version.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import pyarrow as pa

from curator.categories import NUM_CLASSES_WITH_BG

_PROBS = pa.list_(pa.float32(), NUM_CLASSES_WITH_BG)
_BOX = pa.list_(pa.float32(), 4)
_VEC3 = pa.list_(pa.float32(), 3)
_MAT4 = pa.list_(pa.float64(), 16)

FRAME_KEY_FIELDS = [
    pa.field("scene_id", pa.string(), nullable=False),
    pa.field("episode_index", pa.int32(), nullable=False),
    pa.field("frame_index", pa.int32(), nullable=False),
]


@dataclass(frozen=True)
class TableSchema:
    name: str
    version: int
    schema: pa.Schema
    doc: str
    class_fields: tuple[str, ...] = ()
    """Columns holding a class distribution (a fixed-size list of C + 1 floats)."""

    @property
    def classes(self) -> int | None:
        """C + 1 of the class distributions (None: the table has none)."""
        return self.schema.field(self.class_fields[0]).type.list_size if self.class_fields else None

    def sized(self, classes: int | None) -> TableSchema:
        """This table for distributions of ``classes`` (C + 1) entries; itself when it has none or
        they already have that size (None: as declared). Name and version stay: C is data, not format."""
        if classes is None or self.classes in (None, classes):
            return self
        fields = [pa.field(f.name, pa.list_(pa.float32(), classes), nullable=f.nullable) if f.name in self.class_fields else f
                  for f in self.schema]
        return replace(self, schema=pa.schema(fields, metadata=self.schema.metadata))


def table_schema(name: str, version: int, doc: str, fields: list[pa.Field], class_fields: tuple[str, ...] = ()) -> TableSchema:
    """A versioned table schema; the name and version also go into the Arrow metadata of every shard."""
    schema = pa.schema(fields, metadata={"curator.table": name, "curator.version": str(version)})
    return TableSchema(name=name, version=version, schema=schema, doc=doc, class_fields=class_fields)


FRAMES = table_schema(
    "frames",
    1,
    "One row per observation. rgb: PNG/JPEG bytes (rgb_format); depth: 16-bit PNG, millimetres "
    "(0 = no reading); instance_ids: 16-bit PNG of instance ids (0 = none) when the source has "
    "ground truth. pose_matrix: row-major 4x4 camera-to-world (curator.geometry).",
    [
        pa.field("source", pa.string(), nullable=False),
        *FRAME_KEY_FIELDS,
        pa.field("timestamp", pa.float64(), nullable=False),
        pa.field("pose_x", pa.float64(), nullable=False),
        pa.field("pose_y", pa.float64(), nullable=False),
        pa.field("pose_z", pa.float64(), nullable=False),
        pa.field("pose_yaw", pa.float64(), nullable=False),
        pa.field("pose_matrix", _MAT4),
        pa.field("fx", pa.float32(), nullable=False),
        pa.field("fy", pa.float32(), nullable=False),
        pa.field("cx", pa.float32(), nullable=False),
        pa.field("cy", pa.float32(), nullable=False),
        pa.field("width", pa.int32(), nullable=False),
        pa.field("height", pa.int32(), nullable=False),
        pa.field("rgb", pa.binary(), nullable=False),
        pa.field("rgb_format", pa.string(), nullable=False),
        pa.field("depth", pa.binary(), nullable=False),
        pa.field("instance_ids", pa.binary()),
        pa.field("action", pa.string()),
    ],
)

INSTANCES = table_schema(
    "instances",
    1,
    "Ground-truth object instances of simulated scenes: one row per instance, axis-aligned 3D box "
    "in world metres. Distractors carry category_id 0 and their own kind in `kind`.",
    [
        pa.field("scene_id", pa.string(), nullable=False),
        pa.field("instance_id", pa.int32(), nullable=False),
        pa.field("category_id", pa.int32(), nullable=False),
        pa.field("kind", pa.string(), nullable=False),
        pa.field("box_min", _VEC3, nullable=False),
        pa.field("box_max", _VEC3, nullable=False),
    ],
)

DETECTIONS = table_schema(
    "detections",
    1,
    "One row per predicted instance. probs: full class distribution over C+1 (background first), "
    "sums to 1. label: argmax over categories 1..C. Frames with no detection have no rows.",
    [
        *FRAME_KEY_FIELDS,
        pa.field("instance_index", pa.int32(), nullable=False),
        pa.field("box", _BOX, nullable=False),
        pa.field("mask_rle", pa.string(), nullable=False),
        pa.field("score", pa.float32(), nullable=False),
        pa.field("label", pa.int32(), nullable=False),
        pa.field("probs", _PROBS, nullable=False),
        pa.field("model_id", pa.string(), nullable=False),
    ],
    class_fields=("probs",),
)

SCORES = table_schema(
    "scores",
    3,
    "One row per frame: uncertainty measures aggregated over the frame's objects (max / mean / "
    "count above threshold), map disagreement, coverage gain and label inconsistency. Frames "
    "with no detection have n_objects = 0 and 0.0 for every object measure; episodes without depth "
    "or pose (no 3D map) have 0.0 for disagreement, coverage_gain_m2 and label_inconsistency. drivers: "
    "instance_index of the object(s) that set u_max. places / places_u: for each object with "
    "u > delta, most uncertain first, the world cell of its 3D centre (curator.mapping.places; -1 "
    "when its mask has no depth or the frame no pose), its u and its predicted category (places_label).",
    [
        *FRAME_KEY_FIELDS,
        pa.field("n_objects", pa.int32(), nullable=False),
        pa.field("u_max", pa.float32(), nullable=False),
        pa.field("u_mean", pa.float32(), nullable=False),
        pa.field("u_count", pa.int32(), nullable=False),
        pa.field("entropy_max", pa.float32(), nullable=False),
        pa.field("entropy_mean", pa.float32(), nullable=False),
        pa.field("entropy_count", pa.int32(), nullable=False),
        pa.field("margin_max", pa.float32(), nullable=False),
        pa.field("least_confidence_max", pa.float32(), nullable=False),
        pa.field("disagreement", pa.float32(), nullable=False),
        pa.field("coverage_gain_m2", pa.float32(), nullable=False),
        pa.field("label_inconsistency", pa.float32(), nullable=False),
        pa.field("drivers", pa.list_(pa.int32()), nullable=False),
        pa.field("places", pa.list_(pa.int64()), nullable=False),
        pa.field("places_u", pa.list_(pa.float32()), nullable=False),
        pa.field("places_label", pa.list_(pa.int32()), nullable=False),
    ],
)

SELECTIONS = table_schema(
    "selections",
    1,
    "One row per chosen frame: the rule that chose it, the score it was ranked by and its rank "
    "(0 = best).",
    [
        *FRAME_KEY_FIELDS,
        pa.field("rule", pa.string(), nullable=False),
        pa.field("score", pa.float64(), nullable=False),
        pa.field("rank", pa.int32(), nullable=False),
    ],
)

LABELS = table_schema(
    "labels",
    1,
    "Ground-truth instances of labeled frames: one row per object (from the simulator oracle or "
    "imported COCO). Frames labeled with no object get one row with category_id 0 and an empty "
    "mask so that 'labeled, empty' differs from 'not labeled'.",
    [
        *FRAME_KEY_FIELDS,
        pa.field("annotation_index", pa.int32(), nullable=False),
        pa.field("category_id", pa.int32(), nullable=False),
        pa.field("box", _BOX, nullable=False),
        pa.field("mask_rle", pa.string(), nullable=False),
        pa.field("area", pa.float32(), nullable=False),
        pa.field("label_source", pa.string(), nullable=False),
    ],
)

ANNOTATION_TASKS = table_schema(
    "annotation_tasks",
    1,
    "One row per frame pushed to an annotation tool (Label Studio): its task id in the tool's "
    "project, so the annotations pulled back are matched to the frame they label.",
    [
        *FRAME_KEY_FIELDS,
        pa.field("project_id", pa.int64(), nullable=False),
        pa.field("task_id", pa.int64(), nullable=False),
    ],
)

MAP_OBJECTS = table_schema(
    "map_objects",
    1,
    "3D objects the semantic distribution map fused with confidence (pseudo_label): per episode "
    "object_id 1.. (a map label's annotation_index), its category, confident voxels, confidence "
    "(mean fused probability of its category over those voxels) and the frames it labeled.",
    [
        pa.field("scene_id", pa.string(), nullable=False),
        pa.field("episode_index", pa.int32(), nullable=False),
        pa.field("object_id", pa.int32(), nullable=False),
        pa.field("category_id", pa.int32(), nullable=False),
        pa.field("voxels", pa.int32(), nullable=False),
        pa.field("confidence", pa.float32(), nullable=False),
        pa.field("frames", pa.int32(), nullable=False),
    ],
)

METRICS = table_schema(
    "metrics",
    2,
    "AP50 (0-100) per category and averaged ('average'), for bbox and segm, per evaluated model; "
    "ap50_se / ap50_low / ap50_high: bootstrap standard error and 95 % percentile interval over "
    "the evaluation set's frames or episodes (curator.evaluation.intervals; null without resampling).",
    [
        pa.field("model", pa.string(), nullable=False),
        pa.field("task", pa.string(), nullable=False),
        pa.field("category", pa.string(), nullable=False),
        pa.field("ap50", pa.float64(), nullable=False),
        pa.field("n_images", pa.int32(), nullable=False),
        pa.field("ap50_se", pa.float64(), nullable=True),
        pa.field("ap50_low", pa.float64(), nullable=True),
        pa.field("ap50_high", pa.float64(), nullable=True),
    ],
)

AP50_DIFFERENCES = table_schema(
    "ap50_differences",
    1,
    "Paired AP50 differences (model - reference, 0-100 points) on the same evaluation frames, per "
    "task and category ('average' too): the point difference, its bootstrap standard error and "
    "95 % percentile interval from the same resamples for both models; unit: 'frame' or "
    "'episode' (what a resample draws), n_units of them, resamples draws.",
    [
        pa.field("model", pa.string(), nullable=False),
        pa.field("reference", pa.string(), nullable=False),
        pa.field("task", pa.string(), nullable=False),
        pa.field("category", pa.string(), nullable=False),
        pa.field("diff", pa.float64(), nullable=False),
        pa.field("se", pa.float64(), nullable=True),
        pa.field("low", pa.float64(), nullable=True),
        pa.field("high", pa.float64(), nullable=True),
        pa.field("unit", pa.string(), nullable=False),
        pa.field("n_units", pa.int32(), nullable=False),
        pa.field("resamples", pa.int32(), nullable=False),
    ],
)

LOSS_CURVE = table_schema(
    "loss_curve",
    1,
    "Training curve of a fine-tune: one 'train' row per optimisation step (the step's loss) and one "
    "'holdout' row per epoch (mean loss over the held-out labeled frames, no augmentation).",
    [
        pa.field("split", pa.string(), nullable=False),
        pa.field("epoch", pa.int32(), nullable=False),
        pa.field("step", pa.int64(), nullable=False),
        pa.field("loss", pa.float64(), nullable=False),
    ],
)

POLICY_CURVE_FLOAT_COLUMNS = (
    "episode_return",
    "explored_m2",
    # one per reward term of curator.exploration.rewards (TERMS)
    "r_d_per_episode",
    "r_u_per_episode",
    "coverage_m2_per_episode",
    "inconsistency_per_episode",
    "loss",
    "pg_loss",
    "v_loss",
    "entropy",
    "approx_kl",
    "clipfrac",
    "explained_variance",
    "steps_per_s",
    "wall_s",
)

POLICY_CURVES = table_schema(
    "policy_curves",
    1,
    "One row per PPO update of a train_policy stage. episode_return: mean over the update's "
    "episodes and envs of the trained reward (before reward_coef); explored_m2: explored area "
    "at the end of the episodes; <term>_per_episode: episode sums of every reward term "
    "(r_d nats, r_u frames with u > delta, coverage_m2 m^2, inconsistency cells) whichever "
    "reward is trained; then PPO statistics (means over minibatches) and speed.",
    [
        pa.field("update", pa.int32(), nullable=False),
        pa.field("env_steps", pa.int64(), nullable=False),
        *(pa.field(c, pa.float64(), nullable=False) for c in POLICY_CURVE_FLOAT_COLUMNS),
    ],
)

BUILTIN_TABLES: tuple[TableSchema, ...] = (
    FRAMES, INSTANCES, DETECTIONS, SCORES, SELECTIONS, LABELS, ANNOTATION_TASKS, MAP_OBJECTS, METRICS, AP50_DIFFERENCES,
    LOSS_CURVE, POLICY_CURVES,
)
"""Every table curator's own stages write (``schemas/<table>.schema.json`` are made from these)."""

TABLES: dict[str, TableSchema] = {t.name: t for t in BUILTIN_TABLES}


def register_table(table: TableSchema) -> TableSchema:
    """Add the table of a stage type defined outside curator (the tests' example stages)."""
    existing = TABLES.get(table.name)
    if existing is not None and existing != table:
        raise ValueError(f"table {table.name!r} is already registered with another schema")
    TABLES[table.name] = table
    return table


def get_table(name: str, classes: int | None = None) -> TableSchema:
    """The registered table ``name``; with ``classes`` (C + 1), sized for that many class entries."""
    try:
        table = TABLES[name]
    except KeyError:
        raise KeyError(f"unknown table {name!r}; known: {', '.join(sorted(TABLES))}") from None
    return table.sized(classes)
