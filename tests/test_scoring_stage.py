"""The ``score`` and ``select`` stages end to end on tiny hand-made frames and detections."""

from __future__ import annotations

import math

import numpy as np
import pytest

from curator.categories import CATEGORY_IDS, NUM_CLASSES_WITH_BG
from curator.geometry import camera_to_world, intrinsics_from_hfov
from curator.mapping import encode_mask
from curator.mapping.places import object_places
from curator.pipeline import StageContext, StageParams, stage
from curator.store.codecs import encode_depth, encode_rgb
from support.pipelines import read_table, run_pipeline

W, H = 16, 12
K = intrinsics_from_hfov(W, H, 60.0)
CHAIR, COUCH, TV = CATEGORY_IDS["chair"], CATEGORY_IDS["couch"], CATEGORY_IDS["tv"]


def probs(bg: float, **cats: float) -> list[float]:
    p = [0.0] * NUM_CLASSES_WITH_BG
    p[0] = bg
    for name, v in cats.items():
        p[CATEGORY_IDS[name]] = v
    return p


def frame_row(episode: int, frame: int, with_matrix: bool = True) -> dict:
    T = camera_to_world(0.0, 0.0, 0.0, 1.0)
    return {
        "source": "test", "scene_id": "scene-a", "episode_index": episode, "frame_index": frame,
        "timestamp": float(frame), "pose_x": 0.0, "pose_y": 0.0, "pose_z": 1.0, "pose_yaw": 0.0,
        "pose_matrix": T.reshape(-1).tolist() if with_matrix else None,
        "fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": W, "height": H,
        "rgb": encode_rgb(np.zeros((H, W, 3), np.uint8)), "rgb_format": "png",
        "depth": encode_depth(np.full((H, W), 2.05, np.float32)), "instance_ids": None, "action": None,
    }  # fmt: skip


def det_row(episode: int, frame: int, index: int, cols: slice, p: list[float]) -> dict:
    mask = np.zeros((H, W), bool)
    mask[:, cols] = True
    return {
        "scene_id": "scene-a", "episode_index": episode, "frame_index": frame, "instance_index": index,
        "box": [float(cols.start), 0.0, float(cols.stop), float(H)], "mask_rle": encode_mask(mask),
        "score": max(p[1:]), "label": int(np.argmax(p[1:])) + 1, "probs": p, "model_id": "test",
    }  # fmt: skip


# Episode 0: a wall 2.05 m ahead; frame 0 a confident chair, frame 1 the same pixels as an
# uncertain couch/chair plus a confident tv, frame 2 no detections. Episode 1: one frame, no
# pose_matrix (built from pose_x/y/z/yaw).
FRAMES = [frame_row(0, 0), frame_row(0, 1), frame_row(0, 2), frame_row(1, 0, with_matrix=False)]
DETECTIONS = [
    det_row(0, 0, 0, slice(0, 8), probs(0.1, chair=0.9)),
    det_row(0, 1, 0, slice(0, 8), probs(0.2, couch=0.5, chair=0.3)),
    det_row(0, 1, 1, slice(10, 14), probs(0.05, tv=0.95)),
    det_row(1, 0, 0, slice(4, 12), probs(0.3, couch=0.4, bed=0.3)),
]


class _NoParams(StageParams):
    pass


@stage("_test_score_inputs", params=_NoParams, outputs=("frames", "detections"), version="1")
def _inputs(ctx: StageContext, params: _NoParams) -> dict:
    """Test fixture: the frames and detections above."""
    ctx.write("frames", FRAMES)
    ctx.write("detections", DETECTIONS)
    return {}


def spec(**select_params) -> dict:
    return {
        "seed": 0,
        "stages": [
            {"name": "inputs", "type": "_test_score_inputs"},
            {"name": "score", "type": "score", "inputs": ["inputs"], "params": {"map_size_m": 8.0}},
            {"name": "select", "type": "select", "inputs": ["score"], "params": select_params},
        ],
    }


def entropy(*p: float) -> float:
    return -sum(x * math.log(x) for x in p if x > 0)


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("score")
    run_pipeline(spec(), tmp)
    return tmp / "work"


def test_score_rows_hand_computed(scored):
    rows = {(r["episode_index"], r["frame_index"]): r for r in read_table(scored, "score", "scores").to_pylist()}
    assert sorted(rows) == [(0, 0), (0, 1), (0, 2), (1, 0)]
    f0, f1, f2 = rows[0, 0], rows[0, 1], rows[0, 2]
    # frame 0: one confident chair; u = second-largest category prob = 0.
    assert f0["n_objects"] == 1 and f0["u_max"] == 0.0 and f0["u_count"] == 0 and f0["drivers"] == [0]
    assert f0["entropy_max"] == pytest.approx(entropy(0.9, 0.1), abs=1e-5)
    assert f0["disagreement"] == 0.0 and f0["coverage_gain_m2"] > 0
    # frame 1: couch 0.5 / chair 0.3 (u 0.3) and tv 0.95 (u 0).
    assert f1["n_objects"] == 2 and f1["u_max"] == pytest.approx(0.3) and f1["u_mean"] == pytest.approx(0.15)
    assert f1["u_count"] == 1 and f1["drivers"] == [0]
    assert f1["entropy_max"] == pytest.approx(entropy(0.5, 0.3, 0.2), abs=1e-5)
    assert f1["entropy_count"] == 1  # 1.03 > 0.4; the tv's 0.199 is not
    assert f1["margin_max"] == pytest.approx(1 - (0.5 - 0.3), abs=1e-6)
    assert f1["least_confidence_max"] == pytest.approx((1 - 0.5) * 7 / 6, abs=1e-6)
    assert f1["disagreement"] > 0 and f1["coverage_gain_m2"] == 0.0  # same view, new labels
    assert f1["label_inconsistency"] > 0  # chair cells now also couch
    # places: only the uncertain couch/chair (u 0.3 > delta), where frame 0's chair was seen
    assert f0["places"] == [] and len(f1["places"]) == 1 and f1["places_u"] == pytest.approx([0.3])
    (place,) = f1["places"]
    assert place == object_places(np.stack([np.arange(W) < 8] * H)[None], np.full((H, W), 2.05, np.float32), K,
                                  camera_to_world(0.0, 0.0, 0.0, 1.0))[0]
    # frame 2: no detections -> every object measure 0, still a map update.
    assert f2["n_objects"] == 0 and f2["u_max"] == 0.0 and f2["entropy_mean"] == 0.0 and f2["drivers"] == []
    assert f2["disagreement"] > 0  # the wall went back to background
    assert rows[1, 0]["u_max"] == pytest.approx(0.3) and rows[1, 0]["disagreement"] == 0.0


def test_score_saves_final_maps(scored):
    maps = sorted((scored / "score" / "maps").rglob("*.npz"))
    assert [p.name for p in maps] == ["episode-00000.npz", "episode-00001.npz"]
    with np.load(maps[0]) as m:
        assert m["voxel_index"].shape[1] == 3 and m["class_probs"].shape[1] == NUM_CLASSES_WITH_BG - 1
        assert m["semantic_2d"].shape == (NUM_CLASSES_WITH_BG - 1, 80, 80)


def test_select_stage_writes_rule_and_rank(scored):
    table = read_table(scored, "select", "selections").to_pylist()
    assert [(r["episode_index"], r["frame_index"], r["rank"]) for r in table] == [(0, 1, 0), (1, 0, 1)]
    assert table[0]["rule"] == "u_max>0.1" and table[0]["score"] == pytest.approx(0.3)


def test_empty_selection_is_a_clear_error(tmp_path):
    with pytest.raises(RuntimeError, match=r"no frame passes u_max>0.5 .*max u_max = 0.3"):
        run_pipeline(spec(u_threshold=0.5), tmp_path)


def test_empty_selection_allowed(tmp_path):
    run_pipeline(spec(u_threshold=0.5, allow_empty=True), tmp_path)
    assert read_table(tmp_path / "work", "select", "selections").num_rows == 0
