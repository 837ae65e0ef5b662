"""`curator inspect`: a recording saved from a small run, read back with Rerun's own reader.

The run is synthetic (tests/support/viz_run.py: a room, two objects, exact depth, scores from the
score stage's own function), so these tests need none of the other stages to exist.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow.compute as pc
import pytest
import rerun as rr
from support.pipelines import read_table
from support.viz_run import MAP_PARAMS, write_synthetic_run
from typer.testing import CliRunner

from curator.categories import CATEGORIES, CATEGORY_COLORS
from curator.cli import app
from curator.scoring.episode import ScoreSettings, make_map, score_episode
from curator.viz import paths
from curator.viz.map_data import episode_map, replay_map
from curator.viz.paths import EpisodePaths
from curator.viz.readback import read_recording
from curator.viz.recording import inspect_run, sidecar_path
from curator.viz.run_data import find_stages, list_episodes, load_episode

FRAMES = 12
SCENES = {0: "scene-000", 1: "scene-001"}  # support.viz_run: episode e is in scene e % 2


def _flat(text: str) -> str:
    """Console output with rich's line wrapping undone."""
    return " ".join(text.split())


def _rgba(c):
    r, g, b = c
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return write_synthetic_run(tmp_path_factory.mktemp("viz") / "work", episodes=2, frames=FRAMES)


@pytest.fixture(scope="module")
def saved(run):
    result = inspect_run(run)
    return result.meta, read_recording(result.meta["rrd"])


def test_recording_has_every_view_of_every_episode(saved):
    meta, rec = saved
    assert rec.application_id == "curator" and rec.blueprints == 1
    for ep in (0, 1):
        p = EpisodePaths.of(SCENES[ep], ep)
        expected_temporal = {p.camera, p.rgb, p.depth, p.pred, p.gt, p.detections, p.topdown_agent,
                             p.score("u_max"), p.score("entropy_max"), p.score("disagreement"),
                             p.score("coverage_gain_m2"), p.score("label_inconsistency"), p.score("n_objects")}
        expected_static = {p.world, p.image, p.trajectory, p.map_objects, p.map_surfaces, p.map_disagreement,
                           p.topdown_map, p.topdown_trajectory}
        assert expected_temporal <= {e.lstrip("/") for e in rec.temporal}, expected_temporal - set(rec.temporal)
        assert expected_static <= {e.lstrip("/") for e in rec.static}
    assert [e["episode"] for e in meta["episodes"]] == [0, 1]


def test_frame_timeline_covers_every_frame(saved):
    _, rec = saved
    assert rec.timelines == {paths.TIMELINE}  # one timeline, no wall clock
    for ep in (0, 1):
        p = EpisodePaths.of(SCENES[ep], ep)
        assert rec.times("/" + p.rgb) == list(range(FRAMES))
        assert rec.times("/" + p.camera) == list(range(FRAMES))
        assert rec.times("/" + p.score("u_max")) == list(range(FRAMES))


def test_one_annotation_context_with_every_category_colour(saved):
    _, rec = saved
    contexts = [e for e, t in rec.static.items() if "AnnotationContext:context" in t.column_names]
    assert contexts == ["/"]
    (ctx,) = rec.column("/", "AnnotationContext:context", static=True)
    by_id = {c["class_id"]: c["class_description"]["info"] for c in ctx[0]}
    assert sorted(by_id) == list(range(len(CATEGORIES) + 1))
    for cid, info in by_id.items():
        assert info["label"] == ("background" if cid == 0 else CATEGORIES[cid - 1])
        assert info["color"] == _rgba(CATEGORY_COLORS[cid])


def test_selected_frames_are_marked(run, saved):
    _, rec = saved
    sel = read_table(run, "select", "selections")
    for ep in (0, 1):
        p = EpisodePaths.of(SCENES[ep], ep)
        mine = sel.filter(pc.equal(sel["episode_index"], ep)).to_pylist()
        frames = sorted(r["frame_index"] for r in mine)
        marker = "/" + p.selected_by("select")
        if not frames:
            assert marker not in rec.temporal
            continue
        assert rec.times(marker) == frames
        by_frame = {r["frame_index"]: r for r in mine}
        assert rec.first(marker, "Scalars:scalars") == [pytest.approx(by_frame[f]["score"]) for f in frames]
        lines = rec.first("/" + p.selection_log, "TextLog:text")
        assert rec.times("/" + p.selection_log) == frames
        for f, line in zip(frames, lines):
            assert f"frame {f} " in line and f"rank {by_frame[f]['rank']}" in line and "u_max>0.25" in line
        threshold = "/" + p.threshold("select", "u_max")
        assert rec.first(threshold, "Scalars:scalars") == [0.25, 0.25]
        assert rec.times(threshold) == [0, FRAMES - 1]
        (points,) = rec.column("/" + p.selected_points, "Points3D:positions", static=True)
        assert len(points) == len(frames)
    assert sum(len(sel.filter(pc.equal(sel["episode_index"], ep))) > 0 for ep in (0, 1)) >= 1


def test_segmentation_and_detections_use_class_ids(run, saved):
    _, rec = saved
    p = EpisodePaths.of(SCENES[0], 0)
    det = read_table(run, "detect", "detections")
    det0 = det.filter(pc.equal(det["episode_index"], 0))
    with_dets = sorted(set(det0["frame_index"].to_pylist()))
    assert rec.times("/" + p.detections)[: len(with_dets)] == with_dets or set(with_dets) <= set(rec.times("/" + p.detections))
    labels = [lab for row in rec.column("/" + p.detections, "Boxes2D:labels") if row for lab in row]
    assert labels and all(" u=" in lab and " H=" in lab for lab in labels)
    assert any(lab.split()[0] in CATEGORIES for lab in labels)
    gt_ids = set()
    for buf in rec.column("/" + p.gt, "SegmentationImage:buffer"):
        gt_ids |= set(np.frombuffer(bytes(buf[0]), np.uint16).tolist())
    assert gt_ids <= {0, 1, 6} and 1 in gt_ids  # chair and tv: category ids, not instance ids


def test_map_voxels_coloured_by_class_and_disagreement(run, saved):
    _, rec = saved
    p = EpisodePaths.of(SCENES[0], 0)
    (cls,) = rec.column("/" + p.map_objects, "Boxes3D:class_ids", static=True)
    assert cls and set(cls) <= set(range(1, len(CATEGORIES) + 1))
    (hot,) = rec.column("/" + p.map_disagreement, "Points3D:positions", static=True)
    assert len(hot) > 0


def test_topdown_pixels_match_the_map():
    """World -> top-down pixel: a cell's centre lands inside that cell's pixel, north up, cropped."""
    from curator.viz.map_data import MapView, topdown_image

    L = W = 40
    explored = np.zeros((L, W), bool)
    explored[10:20, 25:30] = True  # x cells 10..19, y cells 25..29
    semantic = np.zeros((len(CATEGORIES), L, W), np.float32)
    semantic[0, 12, 28] = 1.0  # a chair cell
    m = MapView(0.1, np.array([-2.0, -2.0, -0.05], np.float32), np.zeros((0, 3), np.int32), np.zeros((0, 6), np.float32),
                explored, np.zeros_like(explored), semantic, None, "test")
    img = topdown_image(m, CATEGORY_COLORS, margin=2)
    assert img.shape == (5 + 4, 10 + 4, 3)
    col, row = m.world_to_pixel(np.array([[-2.0 + 12.5 * 0.1, -2.0 + 28.5 * 0.1]]), margin=2)[0]
    assert tuple(img[int(row), int(col)]) == CATEGORY_COLORS[1]
    col, row = m.world_to_pixel(np.array([[-2.0 + 10.5 * 0.1, -2.0 + 29.5 * 0.1]]), margin=2)[0]
    assert (int(row), int(col)) == (2, 2)  # north-west explored cell: top-left after the margin


def test_replayed_disagreement_sums_to_the_scores(run):
    """Per-voxel KL summed over the map equals the score stage's per-frame disagreement summed."""
    stages = find_stages(run)
    info = list_episodes(stages)[0]
    data = load_episode(stages, info)
    m = replay_map(data, ScoreSettings(**MAP_PARAMS))
    frames = read_table(run, "collect", "frames")
    dets = read_table(run, "detect", "detections")
    rows = score_episode(frames.filter(pc.equal(frames["episode_index"], 0)), dets.filter(pc.equal(dets["episode_index"], 0)),
                         ScoreSettings(**MAP_PARAMS), make_map(ScoreSettings(**MAP_PARAMS)))
    assert float(m.disagreement.sum()) == pytest.approx(sum(r["disagreement"] for r in rows), rel=1e-4, abs=1e-4)
    assert m.argmax_class.max() > 0  # objects made it into the map


def test_saved_map_file_is_used(tmp_path):
    run = write_synthetic_run(tmp_path / "work", episodes=1, frames=6, save_maps=True)
    stages = find_stages(run)
    data = load_episode(stages, list_episodes(stages)[0])
    m = episode_map(stages, data)
    assert m.source.startswith("file:") and "episode-00000.npz" in m.source and "replayed disagreement" in m.source
    assert m.disagreement is not None and len(m.disagreement) == len(m.voxel_index)


def test_episodes_are_keyed_by_scene_and_index(tmp_path):
    run = write_synthetic_run(tmp_path / "work", episodes=2, frames=4, index_per_scene=True, save_maps=True)
    meta = inspect_run(run, episodes=[0]).meta
    assert [(e["scene_id"], e["episode"]) for e in meta["episodes"]] == [("scene-000", 0), ("scene-001", 0)]
    assert all(e["frames"] == 4 and e["map_source"].startswith("file:") for e in meta["episodes"])
    rec = read_recording(meta["rrd"])
    for scene in ("scene-000", "scene-001"):
        assert rec.times("/" + EpisodePaths.of(scene, 0).rgb) == [0, 1, 2, 3]
    assert "/scene-001/episode-00000.npz" in meta["episodes"][1]["map_source"]  # each scene's own map


def test_no_replay_keeps_the_saved_map_only(tmp_path):
    run = write_synthetic_run(tmp_path / "work", episodes=1, frames=4, save_maps=True)
    res = CliRunner().invoke(app, ["inspect", str(run), "--no-replay"])
    assert res.exit_code == 0, res.output
    meta = json.loads((run / "inspect.rrd.json").read_text())
    assert meta["episodes"][0]["map_source"] == f"file:{run / 'score' / 'maps' / 'scene-000' / 'episode-00000.npz'}"
    rec = read_recording(run / "inspect.rrd")
    p = EpisodePaths.of("scene-000", 0)
    assert "/" + p.map_objects in rec.static and "/" + p.map_disagreement not in rec.static


def test_sidecar_records_the_sdk_version(saved):
    meta, _ = saved
    side = json.loads(sidecar_path(__import__("pathlib").Path(meta["rrd"])).read_text())
    assert side["rerun_sdk_version"] == rr.__version__ == "0.41.0"
    assert set(side["stages"]) == {"collect", "detect", "score", "select"}
    assert [e["episode"] for e in side["episodes"]] == [0, 1]


def test_cli_inspect_one_episode(run, tmp_path):
    out = tmp_path / "one.rrd"
    res = CliRunner().invoke(app, ["inspect", str(run), "--episode", "1", "--save", str(out)])
    assert res.exit_code == 0, res.output
    assert f"rerun {out}" in res.output
    rec = read_recording(out)
    roots = {"/".join(e.split("/")[1:3]) for e in rec.entities if e.startswith("/scene-")}
    assert roots == {"scene-001/episode-00001"}


def test_cli_rejects_unknown_episode_and_two_modes(run, tmp_path):
    res = CliRunner().invoke(app, ["inspect", str(run), "--episode", "9", "--save", str(tmp_path / "x.rrd")])
    assert res.exit_code == 1 and "episode(s) [9] not in" in _flat(res.output)
    res = CliRunner().invoke(app, ["inspect", str(run), "--spawn", "--serve"])
    assert res.exit_code == 2


def test_workdir_without_frames_is_a_clear_error(tmp_path):
    res = CliRunner().invoke(app, ["inspect", str(tmp_path)])
    assert res.exit_code == 1 and "no finished stage with a frames table" in _flat(res.output)


def test_map_labels_are_shown_beside_the_detections(tmp_path):
    from support.labeling import write_stage

    work = write_synthetic_run(tmp_path / "work", episodes=1, frames=4)
    det = read_table(work, "detect", "detections").to_pylist()
    rows = [{"scene_id": d["scene_id"], "episode_index": d["episode_index"], "frame_index": d["frame_index"],
             "annotation_index": i + 1, "category_id": 6, "box": d["box"], "mask_rle": d["mask_rle"], "area": 10.0,
             "label_source": "map"} for i, d in enumerate(det)]
    write_stage(work, "pseudo", "pseudo_label", {"labels": rows})
    result = inspect_run(work)
    rec = read_recording(result.meta["rrd"])
    p = EpisodePaths.of(SCENES[0], 0)
    ids = set()
    for buf in rec.column("/" + p.map_labels, "SegmentationImage:buffer"):
        ids |= set(np.frombuffer(bytes(buf[0]), np.uint16).tolist())
    assert ids == {0, 6} and result.meta["episodes"][0]["map_labels"] == len(rows)


def test_collect_picks_the_frames_stage_and_what_reads_it(tmp_path):
    """`inspect --collect NAME`: a run with two collect stages shows the one named, with only the stages that read it."""
    import shutil

    from curator.viz.run_data import InspectError

    run = write_synthetic_run(tmp_path / "work", episodes=1, frames=4)
    shutil.copytree(run / "collect", run / "recorded")  # a second collect stage that nothing reads
    default = find_stages(run)
    assert default.frames.name == "collect" and default.detect.name == "detect" and default.selects
    other = find_stages(run, collect="recorded")
    assert other.frames.name == "recorded" and other.detect is None and other.score is None and not other.selects
    with pytest.raises(InspectError, match="no finished stage 'nope' with a frames table; stages with frames: collect, recorded"):
        find_stages(run, collect="nope")
    res = CliRunner().invoke(app, ["inspect", str(run), "--collect", "nope"])
    assert res.exit_code == 1 and "--collect nope" in _flat(res.output)
    res = CliRunner().invoke(app, ["inspect", str(run), "--collect", "recorded", "--save", str(tmp_path / "r.rrd")])
    assert res.exit_code == 0, res.output
    assert "recorded" in json.loads(sidecar_path(tmp_path / "r.rrd").read_text())["stages"]


OWN = ["person", "mug", "door"]


def _with_own_categories(work):
    """The synthetic run as a team's own three categories would have made it: every manifest
    records them and the detections carry 4-entry distributions (background + 3)."""
    import shutil

    from support.labeling import write_stage

    from curator.pipeline.manifest import read_manifest, write_manifest

    dets = read_table(work, "detect", "detections").to_pylist()
    for d in dets:
        q = np.asarray(d["probs"][:4], np.float64)
        q /= q.sum()
        d["probs"], d["label"] = q.tolist(), int(np.argmax(q[1:]) + 1)
    shutil.rmtree(work / "detect")
    write_stage(work, "detect", "detect", {"detections": dets}, categories=OWN)
    for name in ("collect", "score", "select"):
        m = read_manifest(work / name)
        m.categories = list(OWN)
        write_manifest(work / name, m)
    return work


def test_a_run_with_its_own_categories_is_drawn_with_their_names_and_colours(tmp_path):
    from curator.categories import category_set

    work = _with_own_categories(write_synthetic_run(tmp_path / "work", episodes=1, frames=4))
    result = inspect_run(work)
    rec = read_recording(result.meta["rrd"])
    (ctx,) = rec.column("/", "AnnotationContext:context", static=True)
    by_id = {c["class_id"]: c["class_description"]["info"] for c in ctx[0]}
    assert {cid: info["label"] for cid, info in by_id.items()} == {0: "background", 1: "person", 2: "mug", 3: "door"}
    assert by_id[3]["color"] == _rgba(category_set(OWN).colors[3])
    p = EpisodePaths.of(SCENES[0], 0)
    labels = [text for row in rec.column("/" + p.detections, "Boxes2D:labels") for text in row]
    assert labels and all(text.split()[0] in OWN for text in labels), labels
    assert result.meta["categories"] == OWN and result.meta["episodes"][0]["map_voxels"] > 0  # the map replayed with 3 channels


def test_stages_of_other_categories_are_refused_by_name(tmp_path):
    from curator.pipeline.manifest import read_manifest, write_manifest
    from curator.viz.run_data import InspectError

    work = _with_own_categories(write_synthetic_run(tmp_path / "work", episodes=1, frames=4))
    m = read_manifest(work / "score")
    m.categories = None  # made with the paper's six
    write_manifest(work / "score", m)
    with pytest.raises(InspectError, match=r"stage 'score' ran with categories \[chair, .*, tv\] instead of \[person, mug, door\]"):
        find_stages(work)
