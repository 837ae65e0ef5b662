"""Validation errors name their place (and YAML line), overrides, workdir replacement."""

from __future__ import annotations

from pathlib import Path

import pytest

from curator.pipeline import PipelineError, load_pipeline

GOOD = """\
workdir: work
seed: 1
stages:
  - name: make
    type: make_rows
    params:
      rows: 10
  - name: scale
    type: transform_rows
    inputs: [make]
    params:
      scale: 2.0
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "p.yaml"
    p.write_text(text)
    return p


def _problems(tmp_path: Path, text: str, overrides=()) -> str:
    with pytest.raises(PipelineError) as e:
        load_pipeline(_write(tmp_path, text), overrides)
    return str(e.value)


def test_good_file_loads_in_dependency_order(tmp_path):
    p = load_pipeline(_write(tmp_path, GOOD.replace("  - name: make", "  - name: make").replace(
        "stages:\n", "stages:\n")))
    assert [s.name for s in p.stages] == ["make", "scale"]
    assert p.stage("scale").params.scale == 2.0


def test_wrong_stage_type_lists_known_ones(tmp_path):
    msg = _problems(tmp_path, GOOD.replace("type: transform_rows", "type: transfrom_rows"))
    assert "stages[1].type (line 9)" in msg
    assert "unknown stage type 'transfrom_rows'" in msg
    assert "make_rows" in msg and "transform_rows" in msg


def test_unknown_param_names_path_and_line(tmp_path):
    msg = _problems(tmp_path, GOOD.replace("      scale: 2.0", "      scael: 2.0"))
    assert "stages[1].params.scael (line 12)" in msg
    assert "unknown key" in msg


def test_ill_typed_param_names_path_and_line(tmp_path):
    msg = _problems(tmp_path, GOOD.replace("rows: 10", "rows: many"))
    assert "stages[0].params.rows (line 7)" in msg
    assert "'many'" in msg


def test_bools_and_non_finite_numbers_are_not_numbers(tmp_path):
    msg = _problems(tmp_path, GOOD.replace("rows: 10", "rows: true").replace("scale: 2.0", "scale: .nan"))
    assert "stages[0].params.rows (line 7)" in msg and "expected a number, got true" in msg
    assert "stages[1].params.scale (line 12)" in msg and "finite number" in msg
    msg = _problems(tmp_path, GOOD.replace("scale: 2.0", "scale: .inf"))
    assert "stages[1].params.scale (line 12)" in msg and "finite number" in msg


def test_missing_input_names_the_stage_that_should_produce_it(tmp_path):
    msg = _problems(tmp_path, GOOD.replace("inputs: [make]", "inputs: [maker]"))
    assert "stages[1].inputs[0]" in msg
    assert "input 'maker' of stage 'scale' is not a stage in this file" in msg
    assert "make_rows" in msg  # the type that would produce the needed table


def test_input_lacking_needed_table(tmp_path):
    text = GOOD.replace("inputs: [make]", "inputs: []")
    msg = _problems(tmp_path, text)
    assert "needs table 'rows'" in msg and "make_rows" in msg


def test_cycle_is_named(tmp_path):
    text = GOOD.replace("    type: make_rows\n", "    type: transform_rows\n    inputs: [scale]\n").replace(
        "      rows: 10\n", "      scale: 1.0\n")
    msg = _problems(tmp_path, text)
    assert "cycle" in msg and ("make -> scale -> make" in msg or "scale -> make -> scale" in msg), msg


def test_duplicate_names_and_bad_top_level_key(tmp_path):
    msg = _problems(tmp_path, GOOD.replace("name: scale", "name: make").replace("seed: 1", "sed: 1"))
    assert "sed (line 2)" in msg


def test_malformed_yaml_names_line(tmp_path):
    msg = _problems(tmp_path, GOOD + "  - name: [unclosed\n")
    assert "malformed YAML" in msg and "line" in msg


def test_nothing_runs_before_validation(tmp_path):
    # an error in the last stage must stop the whole file: no workdir is created
    _problems(tmp_path, GOOD.replace("scale: 2.0", "scale: nope"))
    assert not (tmp_path / "work").exists()


def test_overrides_and_workdir(tmp_path):
    p = load_pipeline(_write(tmp_path, GOOD), ["scale.scale=0.5", "make.rows=3", "seed=9"], workdir=tmp_path / "other")
    assert p.stage("scale").params.scale == 0.5
    assert p.stage("make").params.rows == 3
    assert p.seed == 9
    assert p.workdir == tmp_path / "other"


def test_override_of_unknown_stage_or_param(tmp_path):
    assert "no stage named 'nope'" in _problems(tmp_path, GOOD, ["nope.x=1"])
    assert "stages[1].params.bogus" in _problems(tmp_path, GOOD, ["scale.bogus=1"])


def test_unknown_precision_lists_the_choices(tmp_path):
    msg = _problems(tmp_path, "settings:\n  precision: fp16\n" + GOOD)
    assert "settings.precision (line 2)" in msg and "'auto', 'fp32' or 'bf16'" in msg


def test_impossible_image_size_of_a_recording_is_refused():
    from pydantic import ValidationError

    from curator.sources.common import RecordedSourceParams

    with pytest.raises(ValidationError, match="image_size must be"):
        RecordedSourceParams(path="x.bag", image_size=(0, 0))
    with pytest.raises(ValidationError, match="expected a number, got true"):
        RecordedSourceParams(path="x.bag", max_frames=True)
    assert RecordedSourceParams(path="x.bag", image_size=(32, 24)).image_size == (32, 24)


# ---- the 12 mistakes of issue 54, on curator's own stage types: each refused before anything runs,
# its message naming the place and the YAML line, with the fix

REAL = """\
workdir: work
stages:
  - name: collect
    type: collect
    params:
      steps: 3
  - name: detect
    type: detect
    inputs: [collect]
    params:
      checkpoint: model.pt
  - name: score
    type: score
    inputs: [collect, detect]
  - name: select
    type: select
    inputs: [score]
    params:
      budget: 10
  - name: import
    type: import
    inputs: [collect]
    params:
      annotations: coco.json
  - name: finetune
    type: finetune
    inputs: [collect, import]
    params:
      checkpoint: model.pt
"""
"""Every outside file it names (model.pt, coco.json) is in the current directory (see ``real``)."""

ROSBAG = "      source: rosbag\n      rosbag:\n        path: run.bag\n"

MISTAKES = {
    "unknown stage type": (("type: score", "type: scroe"), "stages[2].type (line 13)",
                           "unknown stage type 'scroe'; did you mean 'score'?"),
    "unknown param key": (("budget: 10", "budgte: 10"), "stages[3].params.budgte (line 19)",
                          "unknown key 'budgte'; did you mean 'budget'? valid keys: rules,"),
    "unknown nested key": (("      steps: 3\n", ROSBAG + "        max_fsp: 2\n"), "stages[0].params.rosbag.max_fsp (line 9)",
                           "unknown key 'max_fsp'; did you mean 'max_fps'? valid keys of rosbag: path, scene_id,"),
    "input typo": (("inputs: [score]", "inputs: [scoer]"), "stages[3].inputs[0] (line 17)",
                   "input 'scoer' of stage 'select' is not a stage in this file; did you mean 'score'?"),
    "wrong value type": (("budget: 10", "budget: many"), "stages[3].params.budget (line 19)",
                         "Input should be a valid integer, unable to parse string as an integer (got 'many')"),
    "missing recording": (("      steps: 3\n", ROSBAG.replace("run.bag", "data/absent.bag")), "stages[0].params.rosbag.path (line 8)",
                          "no such file or folder: data/absent.bag (relative paths are relative to the current directory"),
    "missing checkpoint": (("checkpoint: model.pt\n  - name: score", "checkpoint: models/absent.pt\n  - name: score"),
                           "stages[1].params.checkpoint (line 11)", "no such file or folder: models/absent.pt"),
    "missing annotations file": (("coco.json", "round1.json"), "stages[4].params.annotations (line 24)",
                                 "no such file or folder: round1.json"),
    "source/block mismatch": (("      steps: 3\n", "      steps: 3\n      rosbag:\n        path: run.bag\n"),
                              "stages[0].params.rosbag (line 7)",
                              ("`rosbag:` is set but source is 'sim', so collect would ignore it and run the simulator; "
                               "add `source: rosbag`")),
    "duplicate stage name": (("name: select", "name: score"), "stages[3].name (line 15)",
                             "duplicate stage name 'score' (also stages[2].name (line 12))"),
    "cycle": (("inputs: [collect, detect]", "inputs: [collect, detect, select]"), "stages[3].inputs[0] (line 17)",
              "stages form a cycle: score -> select -> score"),
    "budget of 0": (("budget: 10", "budget: 0"), "stages[3].params.budget (line 19)",
                    "Input should be greater than or equal to 1 (got 0)"),
}


@pytest.fixture
def real(tmp_path, monkeypatch):
    """A folder holding the outside files REAL names, as the current directory (where relative paths resolve)."""
    for name in ("model.pt", "coco.json", "run.bag"):
        (tmp_path / name).write_bytes(b"")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_the_real_pipeline_is_valid(real):
    assert [s.name for s in load_pipeline(_write(real, REAL)).stages][:3] == ["collect", "detect", "score"]


@pytest.mark.parametrize("mistake", list(MISTAKES))
def test_each_mistake_is_named_with_its_place_line_and_fix(real, mistake):
    (old, new), place, text = MISTAKES[mistake]
    assert old in REAL
    msg = _problems(real, REAL.replace(old, new, 1))
    assert f"{place}: {text}" in msg, msg
    assert "1 problem(s)" in msg, msg  # nothing else is blamed
    assert not (real / "work").exists()  # refused before any stage ran


def test_every_problem_is_reported_at_once(real):
    text = "sed: 1\n" + REAL.replace("budget: 10", "budget: 0").replace("coco.json", "absent.json").replace(
        "type: score", "type: scroe")
    msg = _problems(real, text)
    for place in ("sed (line 1)", "stages[2].type (line 14)", "stages[3].params.budget (line 20)", "stages[4].params.annotations (line 25)"):
        assert place in msg, msg


def test_paths_resolve_from_the_current_directory_not_the_files_folder(real):
    sub = real / "pipelines"
    sub.mkdir()
    (sub / "p.yaml").write_text(REAL)
    assert load_pipeline(sub / "p.yaml").stage("detect").params.checkpoint == "model.pt"  # found in the current directory
    (sub / "beside.pt").write_bytes(b"")  # beside the file, not in the current directory: refused, as detect would fail
    with pytest.raises(PipelineError, match=r"stages\[1\]\.params\.checkpoint \(line 11\): no such file or folder: beside.pt"):
        load_pipeline(sub / "p.yaml", ["detect.checkpoint=beside.pt"])


def test_a_run_up_to_a_stage_needs_only_its_own_files(real):
    """`--to select` runs before the annotators' file exists (the labeling-rounds workflow); `--to finetune` does not."""
    text = REAL.replace("coco.json", "round1.json")
    p = _write(real, text)
    assert load_pipeline(p, to=["select"]).stage("import").params.annotations == "round1.json"
    with pytest.raises(PipelineError, match=r"stages\[4\]\.params\.annotations \(line 24\)"):
        load_pipeline(p, to=["select", "finetune"])
    assert load_pipeline(p, check_paths=False).stage("import")


def test_lists_globs_and_dicts_of_paths_name_each_missing_one(real):
    text = REAL.replace("      steps: 3\n", "      source: tum\n      tum:\n        path: [run.bag, absent, 'nothing*']\n")
    msg = _problems(real, text)
    assert "stages[0].params.tum.path[1] (line 8): no such file or folder: absent" in msg
    assert "stages[0].params.tum.path[2] (line 8): no file or folder matches the pattern: nothing*" in msg
    assert "-s collect.tum.path=PATH" in msg
    evaluate = ("  - name: evaluate\n    type: evaluate\n    inputs: [collect, import]\n"
                "    params:\n      checkpoints: {pretrained: model.pt, team: absent.pt}\n")
    msg = _problems(real, REAL + evaluate)
    assert "stages[6].params.checkpoints.team (line 34): no such file or folder: absent.pt" in msg
    assert "pretrained" not in msg


def test_unknown_keys_deep_in_a_block_list_that_blocks_keys(real):
    text = REAL.replace("      steps: 3\n", ROSBAG + "        static_transforms: [{parent: a, child: b, translation: [0, 0, 0], rotaton: 1}]\n")
    msg = _problems(real, text)
    assert ("stages[0].params.rosbag.static_transforms[0].rotaton (line 9): unknown key 'rotaton'; did you mean 'rotation'? "
            "valid keys of rosbag.static_transforms[0]: parent, child, translation, rotation") in msg
    msg = _problems(real, REAL.replace("    inputs: [score]", "    input: [score]"))
    assert "stages[3].input (line 17): unknown key 'input'; did you mean 'inputs'?" in msg
