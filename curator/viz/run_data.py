"""What `curator inspect` reads from a run's workdir, as plain numpy / pyarrow (no Rerun here).

Stages are found by their manifest's ``type`` (``collect``, ``detect``, ``score``, ``select``),
whatever they are named in the pipeline; tables are read through the validating TableReader.
Only ``frames`` is required: every other table is optional and its views stay empty without it.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curator.categories import PAPER_CATEGORIES, PAPER_NAMES, CategorySet
from curator.pipeline.manifest import Manifest, read_manifest
from curator.store.tables import TableReader

log = logging.getLogger("curator")

FRAME_SOURCE_TYPES = ("collect",)
"""Stage types whose ``frames`` table is inspected (a robot-log import stage can join here)."""


class InspectError(ValueError):
    """A workdir that cannot be inspected (no finished stage with frames, unknown episode)."""


@dataclass(frozen=True)
class StageRef:
    name: str
    dir: Path
    manifest: Manifest

    def reader(self, table: str) -> TableReader | None:
        if table not in self.manifest.tables:
            return None
        return TableReader(self.dir, self.manifest.table_schema(table), self.manifest.shard_files(table))


@dataclass
class RunStages:
    """The finished stages of a workdir that inspect uses, by role."""

    workdir: Path
    frames: StageRef
    detect: StageRef | None = None
    score: StageRef | None = None
    selects: list[StageRef] = field(default_factory=list)
    map_labels: StageRef | None = None
    """A pseudo_label stage: the 3D map's labels, shown beside the detector's and the ground truth."""
    categories: CategorySet = PAPER_CATEGORIES
    """What the stages ran with (settings.categories): names and colours of the class ids shown."""

    def used(self) -> list[StageRef]:
        return [s for s in (self.frames, self.detect, self.score, *self.selects, self.map_labels) if s is not None]


def find_stages(workdir: Path, collect: str | None = None) -> RunStages:
    """Finished stages by manifest type.

    With several stages of one type, the one that the later stages read (through their
    manifests' ``input_keys``) wins; every ``select``-type stage is kept (one rule each).
    ``collect`` names the stage whose frames are shown (`inspect --collect NAME`); the other
    roles are then taken only from the stages that read it (directly or through others).
    """
    workdir = Path(workdir)
    if not workdir.is_dir():
        raise InspectError(f"{workdir} is not a directory")
    refs = []
    for d in sorted(p for p in workdir.iterdir() if p.is_dir()):
        m = read_manifest(d)
        if m is not None:
            refs.append(StageRef(d.name, d, m))
    chosen = None
    if collect is not None:
        chosen = next((r for r in refs if r.name == collect and "frames" in r.manifest.tables), None)
        if chosen is None:
            have = [r.name for r in refs if "frames" in r.manifest.tables]
            raise InspectError(f"--collect {collect}: {workdir} has no finished stage {collect!r} with a frames table; "
                               f"stages with frames: {', '.join(have) or 'none'}")
        refs = [r for r in refs if r.name in downstream_of(refs, collect)]
    by_type: dict[str, list[StageRef]] = {}
    for r in refs:
        by_type.setdefault(r.manifest.type, []).append(r)
    read_by_others = {name for r in refs for name in r.manifest.input_keys}

    def pick(types: Iterable[str], table: str) -> StageRef | None:
        found = [r for t in types for r in by_type.get(t, []) if table in r.manifest.tables]
        if len(found) > 1:
            preferred = [r for r in found if r.name in read_by_others] or found
            hint = " (--collect NAME picks another)" if table == "frames" else ""
            log.warning("several %s stages (%s); inspecting %r%s", "/".join(types), ", ".join(r.name for r in found),
                        preferred[0].name, hint)
            return preferred[0]
        return found[0] if found else None

    frames = chosen or pick(FRAME_SOURCE_TYPES, "frames")
    if frames is None:  # any finished stage that has a frames table will do
        frames = next((r for r in refs if "frames" in r.manifest.tables), None)
    if frames is None:
        raise InspectError(f"{workdir} has no finished stage with a frames table (run `curator run` first; "
                           f"found: {', '.join(r.name for r in refs) or 'no finished stage'})")
    stages = RunStages(
        workdir=workdir,
        frames=frames,
        detect=pick(("detect",), "detections"),
        score=pick(("score",), "scores"),
        selects=[r for r in by_type.get("select", []) if "selections" in r.manifest.tables],
        map_labels=pick(("pseudo_label",), "labels"),
    )
    stages.categories = run_categories(workdir, stages.used())
    return stages


def run_categories(workdir: Path, used: list[StageRef]) -> CategorySet:
    """The categories the inspected stages ran with (a manifest without a record: the paper's
    six); InspectError naming two stages that disagree (their class ids would mean other things)."""
    first = used[0]
    names = tuple(first.manifest.categories or PAPER_NAMES)
    drawn = PAPER_CATEGORIES if names == PAPER_NAMES else CategorySet(names, (None,) * len(names))  # names and colours only
    for r in used[1:]:
        if (why := drawn.mismatch(r.manifest.categories)) is not None:
            raise InspectError(f"{workdir}: stage {r.name!r} ran with categories {why} of stage {first.name!r}; inspect one "
                               f"run's stages at a time (--collect NAME picks the frames and what reads them)")
    return drawn


def downstream_of(refs: list[StageRef], name: str) -> set[str]:
    """Names of the finished stages that read ``name`` (by their manifests' inputs, transitively), itself included."""
    out = {name}
    grew = True
    while grew:
        grew = False
        for r in refs:
            if r.name not in out and any(i in out for i in r.manifest.input_keys):
                out.add(r.name)
                grew = True
    return out


def _read_episode(reader: TableReader | None, scene_id: str, episode: int, columns: list[str] | None = None) -> pa.Table | None:
    """One episode's rows of a table, streamed batch by batch (other episodes never held).

    Shards are checked on their key columns first, so shards of other episodes (the stages
    write one unit per episode) are never read in full.
    """
    if reader is None:
        return None
    parts = []
    for rel in reader.shard_files:
        shard = TableReader(reader.stage_dir, reader.table, [rel])
        keys = shard.read(columns=["scene_id", "episode_index"])
        if not pc.any(pc.and_(pc.equal(keys["episode_index"], episode), pc.equal(keys["scene_id"], scene_id))).as_py():
            continue
        for batch in shard.iter_batches(columns=columns, batch_size=256):
            keep = pc.and_(pc.equal(batch.column("episode_index"), episode), pc.equal(batch.column("scene_id"), scene_id))
            if pc.any(keep).as_py():
                parts.append(batch.filter(keep))
    if not parts:
        return (pa.schema([reader.table.schema.field(c) for c in columns]) if columns else reader.table.schema).empty_table()
    return pa.Table.from_batches(parts)


@dataclass(frozen=True)
class EpisodeInfo:
    """One episode, keyed like the detect and score stages key them: (scene_id, episode_index)."""

    scene_id: str
    episode: int
    frames: int


def list_episodes(stages: RunStages) -> list[EpisodeInfo]:
    reader = stages.frames.reader("frames")
    assert reader is not None
    t = reader.read(columns=["scene_id", "episode_index"])
    counts: dict[tuple[str, int], int] = {}
    for key in zip(t.column("scene_id").to_pylist(), t.column("episode_index").to_pylist()):
        counts[key] = counts.get(key, 0) + 1
    return [EpisodeInfo(scene, ep, n) for (scene, ep), n in sorted(counts.items(), key=lambda kv: (kv[0][1], kv[0][0]))]


@dataclass
class Detection:
    instance_index: int
    box: np.ndarray  # (4,) x0, y0, x1, y1 pixels
    mask_rle: str
    score: float
    label: int
    probs: np.ndarray  # (C+1,)


@dataclass
class Selection:
    stage: str
    rule: str
    frame: int
    score: float
    rank: int


@dataclass
class EpisodeData:
    """Everything inspect logs for one episode, frames sorted by ``frame_index``."""

    info: EpisodeInfo
    frames: pa.Table
    detections: dict[int, list[Detection]]
    scores: pa.Table | None
    selections: list[Selection]
    instance_categories: dict[int, int]  # GT instance id -> category id (empty: no ground truth)
    select_params: dict[str, dict[str, Any]]  # select stage name -> its params
    map_labels: dict[int, list[tuple[int, str]]] = field(default_factory=dict)  # frame -> (category id, mask RLE)
    categories: CategorySet = PAPER_CATEGORIES

    @property
    def frame_indices(self) -> list[int]:
        return self.frames.column("frame_index").to_pylist()


def load_episode(stages: RunStages, info: EpisodeInfo) -> EpisodeData:
    key = (info.scene_id, info.episode)
    frames = _read_episode(stages.frames.reader("frames"), *key)
    assert frames is not None
    frames = frames.sort_by("frame_index")
    detections: dict[int, list[Detection]] = {}
    det = _read_episode(stages.detect.reader("detections") if stages.detect else None, *key)
    if det is not None:
        for r in det.to_pylist():
            detections.setdefault(r["frame_index"], []).append(Detection(
                r["instance_index"], np.asarray(r["box"], np.float32), r["mask_rle"], float(r["score"]), int(r["label"]),
                np.asarray(r["probs"], np.float32)))
    scores = _read_episode(stages.score.reader("scores") if stages.score else None, *key)
    if scores is not None:
        scores = scores.sort_by("frame_index")
    selections = []
    for s in stages.selects:
        t = _read_episode(s.reader("selections"), *key)
        for r in (t.to_pylist() if t is not None else []):
            selections.append(Selection(s.name, r["rule"], r["frame_index"], float(r["score"]), int(r["rank"])))
    selections.sort(key=lambda s: (s.stage, s.rule, s.rank))
    cats: dict[int, int] = {}
    inst = stages.frames.reader("instances")
    if inst is not None:
        t = inst.read(columns=["scene_id", "instance_id", "category_id"])
        t = t.filter(pc.equal(t.column("scene_id"), info.scene_id))
        cats = dict(zip(t.column("instance_id").to_pylist(), t.column("category_id").to_pylist()))
    map_labels: dict[int, list[tuple[int, str]]] = {}
    labels = _read_episode(stages.map_labels.reader("labels") if stages.map_labels else None, *key)
    for r in (labels.to_pylist() if labels is not None else []):
        map_labels.setdefault(r["frame_index"], []).append((int(r["category_id"]), r["mask_rle"]))
    return EpisodeData(info, frames, detections, scores, selections, cats, {s.name: s.manifest.params for s in stages.selects},
                       map_labels, stages.categories)



def paint_labels(masks: np.ndarray, labels: Iterable[int], scores: Iterable[float], height: int, width: int) -> np.ndarray:
    """``(H, W)`` uint16 class ids: each mask painted with its label, higher score on top."""
    out = np.zeros((height, width), np.uint16)
    labels, scores = list(labels), list(scores)
    for i in sorted(range(len(labels)), key=lambda i: scores[i]):  # lowest first, best painted last
        out[masks[i]] = labels[i]
    return out
