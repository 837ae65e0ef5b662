"""The stacked study (pipelines/stacked.yaml): it reuses the selection benchmark's and the
self-training study's stages as they are, and wires each lever's inputs as described."""

from __future__ import annotations


def test_the_stacked_study_shares_the_benchmarks_stages_and_wires_every_lever():
    from curator.studies.selection import SELECTION, build_selection
    from curator.studies.self_training import build_self_training
    from curator.studies.stacked import STACKED, build_stacked

    stages = {s["name"]: s for s in build_stacked()["stages"]}
    shared = {s["name"]: s for s in build_selection(SELECTION)["stages"]} | {
        s["name"]: s for s in build_self_training(SELECTION)["stages"]}
    for name in ("pool_s3", "pool_s3_score", "finetune_random_150_s3", "finetune_spread_150_s3", "pseudo_pool_s3",
                 "propagate_random_150_s3", "finetune_map_ignore_s3", "eval_label"):
        assert stages[name] == shared[name], name  # identical definitions: cached in the shared workdir
    assert stages["select_cover_150_s3"]["params"]["cover"] is True
    assert stages["select_cover_150_s3"]["inputs"] == ["pool_s3_score", "pseudo_pool_s3"]
    stacked = stages["finetune_stacked_150_s3"]
    assert stacked["params"] | {} == {"batch_size": 16, "lr": 0.0001, "stack": True, "min_confidence": STACKED.min_confidence,
                                      "unlabeled_pixels": "ignore"}
    assert stacked["inputs"] == ["pretrain", "pool_s3", "label_cover_150_s3", "propagate_cover_150_s3", "pseudo_pool_s3"]
    # round 2 starts from round 1's model and takes the map rebuilt from that model's detections
    r2 = stages["finetune_stacked_r2_150_s3"]
    assert r2["inputs"][0] == "finetune_stacked_150_s3" and r2["inputs"][-1] == "pseudo_pool_s3_r2"
    assert stages["pool_s3_r2_detect"]["inputs"] == ["pool_s3", "finetune_stacked_150_s3"]
    ev = stages["evaluate_stacked_s3"]["params"]
    assert ev["reference"] == "random@150" and len(ev["names"]) == 10
    assert all("epochs" not in stages[n]["params"] for n in ev["names"] if n.startswith("finetune_") and n not in shared)
