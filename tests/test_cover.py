"""Cover first (curator.selection.cover): distinct map objects before second views, class by class,
then the rules' ranking; through the select stage with a pseudo_label input."""

from __future__ import annotations

import pandas as pd
import pytest

from curator.selection.cover import cover_first, frame_objects
from curator.selection.walk import Walk

# One episode: frame -> [(object id, category, mask area)]. Chairs 1 (seen in 5 frames) and 2 (2),
# couch 3 (3 frames), plant 4 (1 frame, and once too small to count).
SHOWN = {0: [(1, 1, 200), (2, 1, 200)], 1: [(1, 1, 200)], 4: [(3, 2, 200)], 6: [(4, 3, 50)], 8: [(4, 3, 150)]}
VIEWS = {1: (1, 5), 2: (1, 2), 3: (2, 3), 4: (3, 1)}
U = {0: 0.05, 1: 0.40, 4: 0.02, 6: 0.30, 8: 0.01, 10: 0.20}


def _map_tables() -> tuple[pd.DataFrame, pd.DataFrame]:
    labels = pd.DataFrame([{"scene_id": "s", "episode_index": 0, "frame_index": f, "annotation_index": o, "category_id": c,
                            "area": float(a)} for f, objs in SHOWN.items() for o, c, a in objs])
    objects = pd.DataFrame([{"scene_id": "s", "episode_index": 0, "object_id": o, "category_id": c, "voxels": 100,
                             "confidence": 0.9, "frames": n} for o, (c, n) in VIEWS.items()])
    return labels, objects


def _scores() -> pd.DataFrame:
    return pd.DataFrame({"scene_id": ["s"] * len(U), "episode_index": [0] * len(U), "frame_index": list(U),
                         "u_max": list(U.values())})


def test_frame_objects_keeps_well_visible_views_with_their_reach():
    objects = frame_objects(*_map_tables(), min_area=100)
    assert objects[("s", 0, 0)] == [(("s", 0, 1), 1, 5), (("s", 0, 2), 1, 2)]
    assert ("s", 0, 6) not in objects and objects[("s", 0, 8)] == [(("s", 0, 4), 3, 1)]


def test_cover_takes_one_view_per_object_class_by_class_then_the_ranking():
    objects = frame_objects(*_map_tables(), min_area=100)
    scores = _scores().assign(rule="", score=0.0)
    ranked = scores[scores.u_max > 0.1].sort_values("u_max", ascending=False).assign(score=lambda d: d.u_max)
    chosen, covered = cover_first(scores, ranked, objects, budget=5, walk=Walk(min_frame_gap=2))
    # chairs first (frame 0 shows both: 7 views), then the couch (4), the plant (8); frame 1 shows
    # chair 1 again and lies next to frame 0; then u best first: 6 (0.30), 10 (0.20)
    assert chosen.frame_index.tolist() == [0, 4, 8, 6, 10] and covered == 4
    assert chosen.score.tolist()[:3] == [7.0, 3.0, 1.0] and chosen.rule.tolist()[0] == "cover: 2 new object(s)"
    # a budget smaller than the objects: one class each in turn
    few, _ = cover_first(scores, ranked, objects, budget=2, walk=Walk())
    assert few.frame_index.tolist() == [0, 4]


def test_the_select_stage_covers_from_a_pseudo_label_input_and_names_a_missing_one(tmp_path):
    from curator.pipeline.runner import StageFailed
    from support.labeling import run_stage_fn, write_stage
    from support.pipelines import read_table
    from test_select import _score_rows

    rows = _score_rows(_scores().assign(entropy_max=0.0, disagreement=0.0))
    scores = write_stage(tmp_path, "score", "score", {"scores": rows})
    labels, objects = _map_tables()
    map_rows = [{**r, "box": [0.0] * 4, "mask_rle": "", "label_source": "map"} for r in labels.to_dict("records")]
    pseudo = write_stage(tmp_path, "pseudo", "pseudo_label", {"labels": map_rows, "map_objects": objects.to_dict("records")})
    summary, _ = run_stage_fn(tmp_path, "select_cover", "select", {"budget": 5, "cover": True, "min_frame_gap": 2}, [scores, pseudo])
    assert read_table(tmp_path, "select_cover", "selections").column("frame_index").to_pylist() == [0, 4, 8, 6, 10]
    assert summary["covered_objects"] == 4 and "earlier_rounds" not in summary  # the map's labels are not a round
    with pytest.raises(StageFailed, match="cover needs the map's 3D objects: give it exactly one pseudo_label stage"):
        run_stage_fn(tmp_path, "select_nomap", "select", {"budget": 5, "cover": True}, [scores])
    from pydantic import ValidationError

    from curator.stages.select import SelectParams

    with pytest.raises(ValidationError, match="cover and spread"):
        SelectParams(cover=True, spread=True, budget=3)
