"""Which labels a fine-tune trains on (curator.labeling.rounds): rounds together, a frame labeled
twice refused, and stacked human > propagated > map labels."""

from __future__ import annotations

import pytest

from curator.labeling.rounds import drop_unconfident, merge_rounds


def _rows(frames: list[int], source: str, objects: int = 1) -> list[dict]:
    return [{"scene_id": "s", "episode_index": 0, "frame_index": f, "annotation_index": k, "label_source": source}
            for f in frames for k in range(objects)]


BY_INPUT = {"label_r1": _rows([0, 5], "simulator"), "propagate_r1": _rows([1, 2, 3], "propagated"),
            "pseudo": _rows([0, 2, 7, 8], "map", objects=2)}


def test_a_frame_labeled_by_two_inputs_is_refused_unless_stacked():
    with pytest.raises(ValueError, match=r"frame \('s', 0, 0\) is labeled by both 'label_r1' and 'pseudo'"):
        merge_rounds(BY_INPUT, "ft")
    rows = merge_rounds(BY_INPUT, "ft", stacked=True)
    # human labels on 0 and 5, propagation on 1-3, map labels only on 7 and 8 (0 and 2 are taken)
    assert {(r["frame_index"], r["label_source"]) for r in rows} == {
        (0, "simulator"), (5, "simulator"), (1, "propagated"), (2, "propagated"), (3, "propagated"), (7, "map"), (8, "map")}
    assert len(rows) == 2 + 3 + 2 * 2


def test_stacking_keeps_two_inputs_of_one_kind_on_one_frame_an_error():
    two_humans = {"label_r1": _rows([0], "simulator"), "import_r2": _rows([0], "coco")}
    with pytest.raises(ValueError, match="labeled by both 'label_r1' and 'import_r2'"):
        merge_rounds(two_humans, "ft", stacked=True)


def test_unsure_map_objects_are_left_out():
    rows = merge_rounds(BY_INPUT, "ft", stacked=True)
    objects = [{"scene_id": "s", "episode_index": 0, "object_id": 1, "confidence": 0.5}]
    kept = drop_unconfident(rows, objects, 0.7, "ft")
    assert [(r["frame_index"], r["annotation_index"]) for r in kept if r["label_source"] == "map"] == [(7, 0), (8, 0)]


def _stage(work, name: str, type_: str, tables: dict | None = None, inputs: tuple[str, ...] = ()):
    import json

    from curator.pipeline.manifest import MANIFEST
    from support.labeling import as_input, write_stage

    write_stage(work, name, type_, tables or {})
    path = work / name / MANIFEST
    manifest = json.loads(path.read_text())
    manifest["input_digests"] = {i: f"digest-of-{i}" for i in inputs}
    path.write_text(json.dumps(manifest))
    return as_input(work / name)


def test_a_second_round_must_start_from_the_model_that_rebuilt_the_map(tmp_path):
    from curator.pipeline.config import Settings
    from curator.pipeline.context import StageContext
    from curator.pipeline.context import StageInputError
    from curator.stages.models import check_second_round

    objects = {"map_objects": [{"scene_id": "s", "episode_index": 0, "object_id": 1, "category_id": 1, "voxels": 9,
                                "confidence": 0.9, "frames": 3}]}
    _stage(tmp_path, "pretrain", "pretrain")
    round1 = _stage(tmp_path, "finetune_r1", "finetune", inputs=("pretrain",))
    _stage(tmp_path, "detect_pre", "detect", inputs=("pretrain",))
    _stage(tmp_path, "detect_r1", "detect", inputs=("finetune_r1",))
    stale = _stage(tmp_path, "pseudo_pre", "pseudo_label", objects, inputs=("detect_pre",))
    fresh = _stage(tmp_path, "pseudo_r1", "pseudo_label", objects, inputs=("detect_r1",))

    def ctx(*inputs):
        return StageContext(stage_name="finetune_r2", stage_type="finetune", stage_dir=tmp_path / "finetune_r2", workdir=tmp_path,
                            seed=0, settings=Settings(), outputs=(), cache_key="k", inputs={s.name: s for s in inputs})

    check_second_round(ctx(round1, fresh), None)  # on from round 1, on round 1's map
    with pytest.raises(StageInputError, match="map labels 'pseudo_pre' come from the map of 'pretrain'.s detections, but it "
                                              "starts from 'finetune_r1'"):
        check_second_round(ctx(round1, stale), None)
    check_second_round(ctx(round1, stale), "model.safetensors")  # a checkpoint file: no lineage to check


def test_label_counts_per_class_empty_frames_and_frames_per_source():
    from curator.labeling.rounds import label_counts
    from curator.stages.evaluate import finetune_note

    rows = [{"scene_id": "s", "episode_index": 0, "frame_index": f, "category_id": c, "label_source": src}
            for f, c, src in ((0, 1, "simulator"), (0, 1, "simulator"), (0, 6, "simulator"), (1, 0, "simulator"),
                              (2, 3, "propagated"), (3, 3, "propagated"), (4, 2, "map"))]
    counts = label_counts(rows)
    assert counts == {"objects_per_class": {"chair": 2, "couch": 1, "potted_plant": 2, "bed": 0, "toilet": 0, "tv": 1},
                      "empty_frames": 1, "frames_by_source": {"map": 1, "propagated": 2, "simulator": 2}}
    note = finetune_note({"labeled_frames": 5, "objects": 6, "steps": 10, **counts}, "m.safetensors")
    assert note.startswith("fine-tuned on 5 labeled frames: 1 map + 2 propagated + 2 simulator (6 objects), 10 steps")
    assert "no bed, toilet labeled" in note
