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
