"""Bad inputs through the CLI: each one exits non-zero with a message that names the file or the
place (``stages[0].params.steps``), never a traceback. One table of cases, one test per case."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml
from typer.testing import CliRunner

from curator import cli
from curator.cli import app
from curator.pipeline.manifest import MANIFEST
from curator.sources.synthetic import SyntheticLogSpec, write_rosbag

runner = CliRunner()

BASE = [
    {"name": "collect", "type": "collect", "params": {"scenes": 1, "steps": 3, "policy": "random"}},
    {"name": "label", "type": "label", "inputs": ["collect"], "params": {"min_area": 1}},
    {"name": "export", "type": "export", "inputs": ["collect", "label"]},
    {"name": "detect", "type": "detect", "inputs": ["collect"], "params": {"checkpoint": "MODEL"}},
    {"name": "score", "type": "score", "inputs": ["collect", "detect"], "params": {"map_size_m": 8.0, "voxel_m": 0.2}},
]
"""The finished run most cases add a stage to (tiny simulator frames, an untrained detector)."""


@dataclass(frozen=True)
class Base:
    """The finished base run: its folder, pipeline and exported COCO file."""

    tmp: Path
    stages: list[dict]

    @property
    def coco(self) -> dict:
        return json.loads((self.tmp / "work" / "export" / "coco" / "annotations.json").read_text())


def pipeline_file(path: Path, stages: list[dict], **top) -> Path:
    """A pipeline YAML file at ``path`` (workdir beside it, tiny images)."""
    spec = {"workdir": str(path.parent / "work"), "seed": 0,
            "settings": {"device": "cpu", "image_width": 32, "image_height": 32}, "stages": stages, **top}
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def invoke(args: list[str]):
    return runner.invoke(app, args)


@pytest.fixture(autouse=True)
def wide_output(wide_cli_output):
    """Whole messages on one line (tests/conftest.py)."""


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Base:
    import torch

    from curator.detectors.builtin.detector import BuiltinDetector

    tmp = tmp_path_factory.mktemp("bad_inputs")
    torch.manual_seed(0)
    BuiltinDetector().save(tmp / "model")
    stages = json.loads(json.dumps(BASE).replace('"MODEL"', json.dumps(str(tmp / "model"))))
    before = [c._width for c in (cli.out, cli.console)]
    r = invoke(["run", "--quiet", str(pipeline_file(tmp / "base.yaml", stages))])
    assert r.exit_code == 0, r.output
    for c, w in zip((cli.out, cli.console), before):
        c._width = w
    return Base(tmp, stages)


# ---- the cases: each writes its input under the base folder and returns (CLI args, what the message names)

Case = Callable[[Base], tuple[list[str], list[str]]]


def _text(name: str, text: str) -> Case:
    def case(b: Base):
        path = b.tmp / name
        path.write_text(text)
        return ["run", str(path)], [str(path)]
    return case


def _stage(name: str, stage: dict, place: str, *also: str, **top) -> Case:
    """The base run plus ``stage``; the message must name ``place`` (and ``also``)."""
    def case(b: Base):
        path = pipeline_file(b.tmp / f"{name}.yaml", [*b.stages, stage], **top)
        return ["run", "--quiet", str(path)], [place, *also]
    return case


def _top(name: str, place: str, **top) -> Case:
    def case(b: Base):
        path = pipeline_file(b.tmp / f"{name}.yaml", b.stages, **top)
        return ["run", "--quiet", str(path)], [str(path), place]
    return case


def _settings(name: str, place: str, **settings) -> Case:
    def case(b: Base):
        path = pipeline_file(b.tmp / f"{name}.yaml", b.stages)
        spec = yaml.safe_load(path.read_text())
        spec["settings"].update(settings)
        path.write_text(yaml.safe_dump(spec))
        return ["run", "--quiet", str(path)], [str(path), place]
    return case


def _recording(name: str, write: Callable[[Path], None], rosbag: dict, *names: str) -> Case:
    """A collect stage on the recording ``write`` makes; the message names the recording (and ``names``)."""
    def case(b: Base):
        rec = b.tmp / f"{name}.bag"
        write(rec)
        stage = {"name": "rec", "type": "collect", "params": {"source": "rosbag", "rosbag": {"path": str(rec), **rosbag}}}
        path = pipeline_file(b.tmp / f"{name}.yaml", [stage])
        spec = yaml.safe_load(path.read_text())
        spec["workdir"] = str(b.tmp / f"work-{name}")
        path.write_text(yaml.safe_dump(spec))
        return ["run", "--quiet", str(path)], [rec.name, *names]
    return case


def _coco(name: str, damage: Callable[[dict], None], *names: str) -> Case:
    """An import stage on the base run's own COCO export with ``damage`` done to it."""
    def case(b: Base):
        data = b.coco
        damage(data)
        coco = b.tmp / f"{name}.json"
        coco.write_text(json.dumps(data))
        stage = {"name": "imp", "type": "import", "inputs": ["collect"], "params": {"annotations": str(coco)}}
        path = pipeline_file(b.tmp / f"{name}.yaml", [*b.stages, stage])
        return ["run", "--quiet", str(path)], [str(coco), *names]
    return case


def _wrong_image_types(data: dict) -> None:
    data["images"][0]["id"] = "0"
    data["images"][1]["width"] = "32"


def _wrong_annotation_types(data: dict) -> None:
    a, b, c, d = (data["annotations"] * 4)[:4]
    data["annotations"] = [dict(a, id=1, bbox=["1", "2", "3", "4"]), dict(b, id=2, category_id=1.5),
                           dict(c, id=3, segmentation=7), dict(d, id=4, iscrowd="no")]


def _wrong_category_types(data: dict) -> None:
    data["categories"][0]["id"] = "1"
    data["categories"][1]["name"] = 5


def _schema_mismatch(b: Base):
    """A frames shard rewritten with a column of another type (its manifest updated to match)."""
    import shutil

    work = b.tmp / "work-schema"
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(b.tmp / "work", work)
    manifest_path = work / "collect" / MANIFEST
    manifest = json.loads(manifest_path.read_text())
    shard = manifest["tables"]["frames"]["shards"][0]
    path = work / "collect" / shard["file"]
    table = pq.read_table(path)
    i = table.schema.get_field_index("timestamp")
    pq.write_table(table.set_column(i, "timestamp", pa.array([str(t) for t in table.column(i).to_pylist()])), path)
    from curator.store.digests import sha256_file

    shard.update(bytes=path.stat().st_size, sha256=sha256_file(path))
    manifest["output_digest"] = "0" * 64
    manifest_path.write_text(json.dumps(manifest))
    p = pipeline_file(b.tmp / "schema.yaml", b.stages)
    spec = yaml.safe_load(p.read_text())
    spec["workdir"] = str(work)
    p.write_text(yaml.safe_dump(spec))
    return ["run", "--quiet", str(p)], [str(path), "timestamp"]


def _override(b: Base):
    path = pipeline_file(b.tmp / "override.yaml", b.stages)
    return ["run", "--quiet", str(path), "-s", "nosuch.steps=3"], [str(path), "nosuch"]


def _missing_recording(b: Base):
    rec = b.tmp / "absent.bag"
    stage = {"name": "rec", "type": "collect", "params": {"source": "rosbag", "rosbag": {"path": str(rec)}}}
    path = pipeline_file(b.tmp / "missing_rec.yaml", [stage])
    return ["run", "--quiet", str(path)], [str(rec)]


def _missing_coco(b: Base):
    coco = b.tmp / "absent.json"
    stage = {"name": "imp", "type": "import", "inputs": ["collect"], "params": {"annotations": str(coco)}}
    path = pipeline_file(b.tmp / "missing_coco.yaml", [*b.stages, stage])
    return ["run", "--quiet", str(path)], [str(coco)]


def _coco_not_json(b: Base):
    coco = b.tmp / "not_json.json"
    coco.write_text('{"images": [')
    stage = {"name": "imp", "type": "import", "inputs": ["collect"], "params": {"annotations": str(coco)}}
    path = pipeline_file(b.tmp / "not_json.yaml", [*b.stages, stage])
    return ["run", "--quiet", str(path)], [str(coco)]


def _cycle(b: Base):
    stages = [{"name": "x", "type": "label", "inputs": ["collect", "y"]},
              {"name": "y", "type": "export", "inputs": ["collect", "x"]}]
    path = pipeline_file(b.tmp / "cycle.yaml", [*b.stages, *stages])
    return ["run", "--quiet", str(path)], [str(path), "cycle", "x -> y"]


def _good_bag(path: Path) -> None:
    write_rosbag(path, SyntheticLogSpec(n_frames=3), fmt="ros1")


COLLECT = {"name": "c2", "type": "collect"}
CASES: dict[str, Case] = {
    "malformed YAML": _text("malformed.yaml", "workdir: w\nstages: [\n  {name: a, type: collect\n"),
    "empty file": _text("empty.yaml", ""),
    "not a mapping": _text("list.yaml", "- a\n- b\n"),
    "unknown stage type": _stage("unknown_type", {"name": "x", "type": "colect"}, "stages[5].type", "colect"),
    "unknown param": _stage("unknown_param", COLLECT | {"params": {"stpes": 3}}, "stages[5].params.stpes"),
    "bool for a count": _stage("bool_count", COLLECT | {"params": {"steps": True}}, "stages[5].params.steps",
                                "expected a number, got true"),
    "bool for a float": _stage("bool_float", {"name": "s", "type": "select", "inputs": ["score"], "params": {"u_threshold": False}},
                               "stages[5].params.u_threshold"),
    "bool in a list of numbers": _stage("bool_list", {"name": "a", "type": "audit_uncertainty", "inputs": ["collect", "detect"],
                                                      "params": {"thresholds": [0.1, True]}}, "stages[5].params.thresholds"),
    "NaN": _stage("nan", {"name": "s", "type": "select", "inputs": ["score"], "params": {"u_threshold": float("nan")}},
                  "stages[5].params.u_threshold", "finite"),
    "infinity": _stage("inf", {"name": "s2", "type": "score", "inputs": ["collect", "detect"], "params": {"voxel_m": float("inf")}},
                       "stages[5].params.voxel_m", "finite"),
    "NaN in a list": _stage("nan_list", {"name": "a", "type": "audit_uncertainty", "inputs": ["collect", "detect"],
                                         "params": {"thresholds": [float("nan")]}}, "stages[5].params.thresholds"),
    "zero count": _stage("zero", COLLECT | {"params": {"scenes": 0}}, "stages[5].params.scenes"),
    "negative count": _stage("negative", {"name": "d", "type": "detect", "inputs": ["collect"], "params": {"batch_size": -1}},
                             "stages[5].params.batch_size"),
    "zero budget": _stage("budget", {"name": "r", "type": "report", "inputs": ["score"], "params": {"budget": 0}},
                          "stages[5].params.budget"),
    "tiny image": _stage("tiny", COLLECT | {"params": {"width": 8}}, "stages[5].params.width"),
    "image_size [0, 0]": _stage("image_size", {"name": "rec", "type": "collect", "params": {
        "source": "rosbag", "rosbag": {"path": "x.bag", "image_size": [0, 0]}}}, "stages[5].params.rosbag.image_size"),
    "impossible calibration size": _stage("calib", {"name": "rec", "type": "collect", "params": {
        "source": "tum", "tum": {"path": "x", "intrinsics": {"fx": 1.0, "fy": 1.0, "cx": 0.0, "cy": 0.0, "width": 0, "height": 4}}}},
        "stages[5].params.tum.intrinsics.width", "stages[5].params.tum.intrinsics.height"),
    "negative learning rate": _stage("lr", {"name": "f", "type": "finetune", "inputs": ["collect", "label"], "params": {"lr": -1e-3}},
                                     "stages[5].params.lr"),
    "bool for image_width": _settings("width_bool", "settings.image_width", image_width=True),
    "bool for the seed": _top("seed_bool", "seed", seed=True),
    "missing input stage": _stage("no_input", {"name": "d", "type": "detect", "inputs": ["nope"]}, "stages[5].inputs[0]", "nope"),
    "input cycle": _cycle,
    "override of no stage": _override,
    "corrupt recording file": _recording("corrupt", lambda p: p.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 8), {}),
    "recording that is not there": _missing_recording,
    "missing topic": _recording("no_topic", _good_bag, {"topics": {"color": "/nope/image"}}, "/nope/image"),
    "COCO images with wrong types": _coco("coco_images", _wrong_image_types, "images[0]", "id must be an integer",
                                            "width and height must be integers"),
    "COCO annotations with wrong types": _coco("coco_annotations", _wrong_annotation_types, "bbox must be", "category_id 1.5",
                                                "segmentation must be", "iscrowd must be"),
    "COCO categories with wrong types": _coco("coco_categories", _wrong_category_types, "categories[0]: id must be an integer",
                                               "categories[1]: name must be a string"),
    "COCO file that is not JSON": _coco_not_json,
    "COCO file that is not there": _missing_coco,
    "checkpoint that is not there": _stage("no_checkpoint", {"name": "d2", "type": "detect", "inputs": ["collect"],
                                                             "params": {"checkpoint": "absent/model.pt"}},
                                           "stages[5].params.checkpoint", "no such file or folder: absent/model.pt"),
    "source block without its source": _stage("block_without_source", COLLECT | {"params": {"rosbag": {"path": "x.bag"}}},
                                              "stages[5].params.rosbag", "add `source: rosbag`"),
    "schema-mismatched shard": _schema_mismatch,
    "empty selection": _stage("empty_selection", {"name": "s", "type": "select", "inputs": ["score"], "params": {"u_threshold": 1.0}},
                              "'s'", "allow_empty"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_a_bad_input_fails_with_a_message_naming_its_place(base, name):
    args, names = CASES[name](base)
    r = invoke(args)
    print(f"\n[{name}] " + r.output[r.output.find("error:"):][:600])  # the message, for `pytest -s`
    assert r.exit_code != 0, f"{name}: accepted\n{r.output}"
    assert r.exception is None or isinstance(r.exception, SystemExit), f"{name}: uncaught {r.exception!r}"
    assert "Traceback" not in r.output
    missing = [n for n in names if n not in r.output]
    assert not missing, f"{name}: the message does not name {missing}:\n{r.output}"
