"""curator.sources.ingest.collect_recordings against a minimal stand-in for the StageContext."""

from __future__ import annotations

import pytest

from curator.sources import RosbagSourceParams, SourceError, TumSourceParams
from curator.sources import ingest
from curator.sources.synthetic import SyntheticLogSpec, write_rosbag, write_tum


class FakeContext:
    """map_units / stage_dir, as the engine's StageContext provides them."""

    def __init__(self, stage_dir, done=()):
        self.stage_dir = stage_dir
        self.done_units = {u: {} for u in done}
        self.writes: dict[str, list[int]] = {}

    def map_units(self, units, work, payloads, setup=None, label=""):
        state = setup() if setup else None
        for unit in [u for u in units if u not in self.done_units]:
            result = work(state, self.Out(self, unit), payloads[unit])
            self.done_units[unit] = {}
            yield unit, result

    class Out:
        def __init__(self, ctx, unit):
            self.ctx, self.unit = ctx, unit

        def write(self, table, rows):
            assert table == "frames"
            self.ctx.writes.setdefault(self.unit, []).append(len(rows))


def test_collect_recordings_units_batches_and_summary(tmp_path, monkeypatch):
    monkeypatch.setattr(ingest, "WRITE_BATCH_ROWS", 4)
    rec = tmp_path / "recs"
    rec.mkdir()
    write_rosbag(rec / "a.bag", SyntheticLogSpec(n_frames=10, withhold_depth=(1,)), fmt="ros1")
    write_rosbag(rec / "b.bag", SyntheticLogSpec(n_frames=3), fmt="ros1")
    ctx = FakeContext(tmp_path / "stage")
    summary = ingest.collect_recordings(ctx, "rosbag", RosbagSourceParams(path=str(rec)))
    assert ctx.writes == {"rosbag-00000": [4, 4, 1], "rosbag-00001": [3]}
    assert summary["source"] == "rosbag" and summary["recordings"] == 2
    assert summary["frames"] == 12 and summary["color_frames"] == 13
    assert summary["dropped"]["no_depth"] == 1

    # a resumed run (first recording done before a kill) still reports both recordings
    ctx2 = FakeContext(tmp_path / "stage", done=["rosbag-00000"])
    summary2 = ingest.collect_recordings(ctx2, "rosbag", RosbagSourceParams(path=str(rec)))
    assert list(ctx2.writes) == ["rosbag-00001"]
    assert summary2["frames"] == 12 and summary2["dropped"]["no_depth"] == 1


def test_collect_recordings_tum_and_errors(tmp_path):
    write_tum(tmp_path / "seq", SyntheticLogSpec(n_frames=3))
    summary = ingest.collect_recordings(FakeContext(tmp_path / "s1"), "tum", TumSourceParams(path=str(tmp_path / "seq")))
    assert summary["frames"] == 3 and summary["source"] == "tum"
    with pytest.raises(SourceError, match="needs its params block `rosbag:`"):
        ingest.collect_recordings(FakeContext(tmp_path / "s2"), "rosbag", None)
    write_rosbag(tmp_path / "nocam.bag", SyntheticLogSpec(n_frames=3, camera_info=False), fmt="ros1")
    with pytest.raises(SourceError, match=r"no frame of .*nocam.bag could be used.*no_intrinsics"):
        ingest.collect_recordings(FakeContext(tmp_path / "s3"), "rosbag", RosbagSourceParams(path=str(tmp_path / "nocam.bag")))


def test_replacing_a_recording_changes_the_collect_cache_key(tmp_path):
    from curator.pipeline.registry import get_stage_type
    from curator.stages.collect import CollectParams

    rec = tmp_path / "run.bag"
    rec.write_bytes(b"x")
    params = CollectParams(source="rosbag", rosbag={"path": str(rec)})
    fp = get_stage_type("collect").fingerprint
    before = fp(params)
    rec.write_bytes(b"xyz")
    assert fp(params) != before
    assert fp(CollectParams()) == ""
