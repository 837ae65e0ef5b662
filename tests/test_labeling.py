"""Oracle labels from the simulator's ground truth, exact mask <-> polygon conversion, the label stage."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from curator.store.frames import FrameKey, frame_stem
from curator.labeling.oracle import OracleError, instance_categories, oracle_frame_labels, oracle_labels
from curator.labeling.polygons import mask_to_polygons, outer_polygons, polygons_to_mask
from curator.detectors.rle import box_from_mask, rle_to_mask
from curator.pipeline.runner import StageFailed
from curator.store.codecs import decode_ids, encode_ids
from support.labeling import run_stage_fn, synthetic_frames, write_stage
from support.pipelines import read_table


@pytest.fixture
def scene():

    from curator.store.schemas import INSTANCES

    frames, instances = synthetic_frames(episodes=2, frames=4)
    return frames, instances, instance_categories(pa.Table.from_pylist(instances, schema=INSTANCES.schema))


def test_oracle_labels_match_the_simulator_instances(scene):
    frames, instances, cats = scene
    rows = oracle_labels(pa.Table.from_pylist(frames), cats, min_area=1)
    by_frame: dict = {}
    for r in rows:
        by_frame.setdefault((r["episode_index"], r["frame_index"]), []).append(r)
    for f in frames:
        ids = decode_ids(f["instance_ids"])
        want = [(i, cats[(f["scene_id"], i)]) for i in np.unique(ids) if i and cats[(f["scene_id"], i)] != 0]
        got = by_frame[(f["episode_index"], f["frame_index"])]
        assert [r["annotation_index"] for r in got] == list(range(len(got)))
        assert [r["category_id"] for r in got] == [c for _, c in want]
        for r, (inst, _) in zip(got, want):
            mask = rle_to_mask(r["mask_rle"], f["height"], f["width"])
            np.testing.assert_array_equal(mask, ids == inst)
            assert r["area"] == mask.sum()
            np.testing.assert_array_equal(r["box"], box_from_mask(mask))
            assert r["label_source"] == "simulator"


def test_oracle_drops_distractors_and_small_objects_and_marks_empty_frames():
    ids = np.zeros((20, 30), np.uint16)
    ids[2:12, 2:12] = 1  # chair, 100 px
    ids[15:17, 20:22] = 2  # chair, 4 px: below min_area
    ids[0:10, 20:30] = 3  # distractor
    frame = {"scene_id": "s", "episode_index": 0, "frame_index": 3, "instance_ids": encode_ids(ids)}
    cats = {("s", 1): 1, ("s", 2): 1, ("s", 3): 0}
    rows = oracle_frame_labels(frame, cats, min_area=5)
    assert [(r["category_id"], r["area"]) for r in rows] == [(1, 100.0)]
    assert rows[0]["box"] == [2.0, 2.0, 12.0, 12.0]
    empty = oracle_frame_labels({**frame, "instance_ids": encode_ids(np.where(ids == 3, 3, 0).astype(np.uint16))}, cats)
    assert len(empty) == 1 and empty[0]["category_id"] == 0 and empty[0]["area"] == 0
    assert not rle_to_mask(empty[0]["mask_rle"], 20, 30).any()


def test_oracle_errors_name_the_frame():
    frame = {"scene_id": "s", "episode_index": 1, "frame_index": 2, "instance_ids": None, "source": "rosbag"}
    with pytest.raises(OracleError, match=r"no ground-truth instance ids.*import"):
        oracle_frame_labels(frame, {})
    ids = np.zeros((4, 4), np.uint16)
    ids[0, 0] = 7
    with pytest.raises(OracleError, match=r"instance id 7 is not in the instances table"):
        oracle_frame_labels({**frame, "instance_ids": encode_ids(ids)}, {})


def _random_masks(rng, n=60):
    import cv2

    for i in range(n):
        h, w = int(rng.integers(4, 50)), int(rng.integers(4, 60))
        if i % 3 == 0:
            m = rng.random((h, w)) < rng.uniform(0.05, 0.9)  # speckle: holes, islands, diagonal touches
        elif i % 3 == 1:
            m = cv2.GaussianBlur(rng.random((h, w)), (0, 0), 1.5) > 0.5
        else:
            m = np.zeros((h, w), np.uint8)
            cv2.circle(m, (w // 2, h // 2), min(h, w) // 2, 1, -1)
            m = m.astype(bool) & (rng.random((h, w)) > 0.1)
        yield m


def test_polygons_are_exact_including_holes():
    rng = np.random.default_rng(3)
    for m in _random_masks(rng):
        polys = mask_to_polygons(m)
        assert all(len(p) % 2 == 0 and len(p) >= 6 for p in polys)
        np.testing.assert_array_equal(polygons_to_mask(polys, *m.shape), m)
    one = np.zeros((5, 5), bool)
    one[3, 1] = True
    assert mask_to_polygons(one) == [[1.0, 3.0, 1.0, 4.0, 2.0, 4.0, 2.0, 3.0]]
    assert mask_to_polygons(np.zeros((5, 5), bool)) == []


def test_simplified_outer_polygons_stay_close():
    m = np.zeros((40, 60), np.uint8)
    import cv2

    cv2.ellipse(m, (30, 20), (20, 12), 15, 0, 360, 1, -1)
    rings = outer_polygons(m.astype(bool), tolerance=0.75)
    assert len(rings) == 1 and len(rings[0]) < 40
    back = polygons_to_mask([rings[0].ravel().tolist()], 40, 60)
    assert (back & m.astype(bool)).sum() / (back | m.astype(bool)).sum() > 0.95


def test_frame_stem_sanitises_scene_ids():
    assert frame_stem(FrameKey("train-0003", 2, 42)) == "train-0003_e0002_f0042"
    assert frame_stem(FrameKey("bags/run 1", 0, 7)) == "bags-run-1_e0000_f0007"


def test_label_stage_selected_frames_and_seeded_samples(tmp_path, scene):
    frames, instances, _ = scene
    collect = write_stage(tmp_path, "collect", "collect", {"frames": frames, "instances": instances})
    sel_rows = [{"scene_id": "test-0000", "episode_index": e, "frame_index": f, "rule": "u", "score": 0.5, "rank": i}
                for i, (e, f) in enumerate([(0, 1), (1, 3)])]
    select = write_stage(tmp_path, "select", "select", {"selections": sel_rows})
    summary, _ = run_stage_fn(tmp_path, "label", "label", {}, [collect, select])
    labels = read_table(tmp_path, "label", "labels")
    keys = sorted(set(zip(labels["episode_index"].to_pylist(), labels["frame_index"].to_pylist())))
    assert keys == [(0, 1), (1, 3)] and summary["chosen_by"] == "selections"

    picks = []
    for name in ("eval_a", "eval_b"):
        run_stage_fn(tmp_path, name, "label", {"sample_frames": 3}, [collect], seed=5)
        t = read_table(tmp_path, name, "labels")
        picks.append(sorted(set(zip(t["episode_index"].to_pylist(), t["frame_index"].to_pylist()))))
    assert picks[0] == picks[1] and len(picks[0]) == 3  # fixed by the seed

    bad = write_stage(tmp_path, "select_bad", "select", {"selections": [{**sel_rows[0], "frame_index": 99}]})
    with pytest.raises(StageFailed, match="not in the frames input"):
        run_stage_fn(tmp_path, "label_bad", "label", {}, [collect, bad])


def test_balanced_sample_meets_every_class_minimum_then_fills_at_random():
    from curator.labeling.sampling import ClassMinimumError, balanced_sample

    rng = np.random.default_rng(0)
    counts = np.zeros((200, 3), np.int64)
    counts[:, 0] = rng.integers(0, 3, 200)  # common
    counts[rng.choice(200, 12, replace=False), 1] = 1  # rare: 12 frames
    counts[rng.choice(200, 40, replace=False), 2] = 2
    idx = balanced_sample(counts, 50, 10, np.random.default_rng(1), class_names=("a", "b", "c"))
    assert len(idx) == 50 and len(set(idx)) == 50 and list(idx) == sorted(idx)
    assert (counts[idx].sum(axis=0) >= 10).all()
    assert np.array_equal(idx, balanced_sample(counts, 50, 10, np.random.default_rng(1), class_names=("a", "b", "c")))
    uniform = [counts[np.random.default_rng(s).choice(200, 50, replace=False), 1].sum() for s in range(20)]
    assert max(uniform) < 10  # a uniform draw of 50 would rarely hold 10 of the rare class
    with pytest.raises(ClassMinimumError, match="for: b 12"):
        balanced_sample(counts, 50, 13, np.random.default_rng(1), class_names=("a", "b", "c"))
    with pytest.raises(ClassMinimumError, match="raise sample_frames"):
        balanced_sample(counts, 5, 10, np.random.default_rng(1), class_names=("a", "b", "c"))


def test_label_stage_balanced_sample_and_its_errors(tmp_path, scene):
    frames, instances, _ = scene
    collect = write_stage(tmp_path, "collect", "collect", {"frames": frames, "instances": instances})
    summary, _ = run_stage_fn(tmp_path, "eval", "label", {"sample_frames": 4, "min_instances_per_class": 1}, [collect], seed=5)
    labels = read_table(tmp_path, "eval", "labels")
    present = {int(c) for c in labels["category_id"].to_pylist() if c}
    everywhere = {int(r["category_id"]) for r in instances if r["category_id"]}
    assert summary["frames"] == 4 and "objects per class" in summary["chosen_by"]
    seen = set()
    for f in frames:  # every category that some frame shows is in the sample
        ids = set(np.unique(decode_ids(f["instance_ids"])).tolist())
        seen |= {int(r["category_id"]) for r in instances if r["instance_id"] in ids and r["category_id"]}
    assert present >= seen and seen <= everywhere
    with pytest.raises(StageFailed, match="params.min_instances_per_class: fewer than 1000 objects"):
        run_stage_fn(tmp_path, "eval_many", "label", {"sample_frames": 4, "min_instances_per_class": 1000}, [collect])
    with pytest.raises(StageFailed, match="needs sample_frames"):
        run_stage_fn(tmp_path, "eval_nosize", "label", {"min_instances_per_class": 1}, [collect])
