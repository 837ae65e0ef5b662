"""`rerun_live` on collect and score writes a live recording and does not change the cache key."""

from __future__ import annotations

from curator.pipeline.manifest import read_manifest
from curator.pipeline.runner import plan
from support.pipelines import load_dict, run_pipeline


def test_collect_rerun_live_writes_live_rrd_without_changing_the_key(tmp_path):
    spec = {"stages": [{"name": "collect", "type": "collect",
                        "params": {"scenes": 1, "steps": 3, "width": 32, "height": 24, "rerun_live": True}}]}
    run_pipeline(spec, tmp_path)
    d = tmp_path / "work" / "collect"
    assert (d / "live.rrd").stat().st_size > 0
    assert "rerun_sdk" in read_manifest(d).extra
    spec["stages"][0]["params"]["rerun_live"] = False
    items = plan(load_dict(spec, tmp_path))
    assert items[0].action == "skip"  # the live recording is a side output, not part of the key
