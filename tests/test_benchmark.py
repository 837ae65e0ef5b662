"""The paper-comparison pipelines are generated and valid; the report stage's tables and plots."""

from __future__ import annotations

import dataclasses
import sys

import pyarrow as pa
import pytest
from support.images import assert_figure
from support.pipelines import write_table_stage

from curator import studies
from curator.pipeline import load_pipeline
from curator.store.schemas import METRICS, SELECTIONS
from curator.studies import benchmark, table1
from curator.studies.__main__ import main as studies_main
from curator.studies.common import EXTRA_CLASSES_ROW, PIPELINES
from curator.studies.selection import build_selection


def test_generated_benchmark_pipelines_are_fresh_and_valid():
    presets = {"benchmark.yaml": benchmark.SMALL, "benchmark_paper.yaml": benchmark.PAPER}
    for path, text in studies.files().items():
        assert path.exists() and path.read_text() == text, f"{path} is stale: run python -m curator.studies"
        if path.name not in presets:  # exploration.yaml: tests/test_compare_exploration.py
            continue
        preset = presets[path.name]
        p = load_pipeline(path)
        assert p.stages[-1].name == "report"
        # every fine-tuning method except the delta rows (Table III) uses the same label budget
        selects = [s for s in p.stages if s.type.name == "select"]
        assert {s.params.budget for s in selects if "delta" not in s.name} == {preset.budget}  # (a set: no select, no pass)
        assert {s.params.budget for s in selects if "delta" in s.name} == {None}
        # one shared pretrain (and its extra-classes twin, evaluated only) and evaluation set; one evaluate per seed
        pretrains = {s.name: s.params for s in p.stages if s.type.name == "pretrain"}
        assert set(pretrains) == {"pretrain", "pretrain_extra"}
        assert pretrains["pretrain_extra"].extra_classes and not pretrains["pretrain"].extra_classes
        assert pretrains["pretrain_extra"].images == pretrains["pretrain"].images  # the same images, more labels
        assert not any("pretrain_extra" in s.inputs for s in p.stages if s.type.name not in ("evaluate",))
        evaluates = [s for s in p.stages if s.type.name == "evaluate"]
        assert len(evaluates) == len(preset.seeds) >= 3
        assert all("eval_label" in s.inputs and s.params.names["pretrain_extra"] == EXTRA_CLASSES_ROW for s in evaluates)
        report = p.stages[-1].params
        assert report.tables[0].methods[:2] == [EXTRA_CLASSES_ROW, "Pre-trained"]
        assert any("Re-trained" in n for n in report.notes) and any(f"{preset.policy['env_steps']:,}" in n for n in report.notes)


def test_each_generated_pipeline_publishes_to_its_own_study_folder(monkeypatch):
    """A study's reports land in benchmarks/results/<the file's stem>/, so no two studies overwrite
    each other's report.md (benchmark.yaml and table1.yaml both write one); `--check` passes."""
    folders = {}
    for path in studies.files():
        dirs = {s.params.publish_dir for s in load_pipeline(path).stages if getattr(s.params, "publish_dir", None)}
        assert dirs <= {f"benchmarks/results/{path.stem}"}, (path.name, dirs)
        folders.update(dict.fromkeys(dirs, path.name))
    assert set(folders.values()) == {"benchmark.yaml", "table1.yaml", "shipped_exploration.yaml", "label_efficiency.yaml",
                                     "selection.yaml", "self_training.yaml", "regime.yaml", "stacked.yaml"}
    monkeypatch.setattr(sys, "argv", ["python -m curator.studies", "--check"])
    with pytest.raises(SystemExit) as done:
        studies_main()
    assert done.value.code == 0


def _metrics_stage(workdir, name, rows):
    write_table_stage(workdir, name, "evaluate", METRICS, rows)


def test_report_means_stds_and_plots(tmp_path):
    from curator.evaluation import report as report_mod
    from curator.stages.report import ReportParams, report

    cats = [*report_mod.CATEGORIES, "average"]

    def rows(seed_shift):
        out = []
        for model, base in (("A", 30.0), ("B", 20.0)):
            for task in ("bbox", "segm"):
                for c in cats:
                    out.append({"model": model, "task": task, "category": c, "ap50": base + seed_shift, "n_images": 10})
        return out

    stats = report_mod.summarize(pa.Table.from_pylist(rows(0) + rows(2) + rows(4)).to_pandas())
    a = stats[(stats.model == "A") & (stats.task == "bbox") & (stats.category == "average")].iloc[0]
    assert a["mean"] == 32.0 and a["std"] == 2.0 and a["n"] == 3
    lines = report_mod.comparisons(stats, "A", ["A", "B"])
    assert lines == ["- B vs A: -10.00 AP50 (bbox average; spreads ±2.00 / ±2.00) — larger than the spread"]
    table = report_mod.markdown_table(stats, report_mod.ReportTable(title="T", methods=["A", "B"]), {"A": [5, 7, 9]})
    assert "| bbox | A | 7 | 32.00 ± 2.00 |" in table and "| segm | B | - |" in table
    # the real stage, from metrics tables of three 'evaluate' stages
    work = tmp_path / "work"
    for i, shift in enumerate((0, 2, 4)):
        _metrics_stage(work, f"ev{i}", rows(shift))
    images = {"A": [f"select_A{i}" for i in range(3)], "B": [f"select_B{i}" for i in range(3)]}
    for i in range(3):  # A labels 5, 7, 9 frames, B 3 every seed: the points of ap50_vs_images.png
        for m, n in (("A", 5 + 2 * i), ("B", 3)):
            write_table_stage(work, f"select_{m}{i}", "select", SELECTIONS, [
                {"scene_id": "s", "episode_index": 0, "frame_index": f, "rule": "r", "score": 1.0, "rank": f} for f in range(n)])
    from curator.pipeline.config import Settings
    from curator.pipeline.context import InputStage, StageContext
    from curator.pipeline.manifest import read_manifest

    ctx = StageContext(stage_name="report", stage_type="report", stage_dir=work / "report", workdir=work, seed=0,
                       settings=Settings(), outputs=(), cache_key="abc",
                       inputs={n: InputStage(n, work / n, read_manifest(work / n))
                               for n in [f"ev{i}" for i in range(3)] + [s for sels in images.values() for s in sels]})
    (work / "report").mkdir()
    params = ReportParams(tables=[{"title": "T", "methods": ["A", "B"]}], reference="A", images=images,
                          publish_dir=str(tmp_path / "pub"), notes=["Detector: A and B."])
    summary = report(ctx, params)
    assert summary["seeds"] == 3 and "32.00 ± 2.00" in summary["report"] and "config hash `abc`" in summary["report"]
    assert "\nDetector: A and B.\n" in summary["report"]
    assert "| bbox | A | 7 | 32.00 ± 2.00 |" in summary["report"] and "| bbox | B | 3 |" in summary["report"]
    pub = tmp_path / "pub"
    assert (pub / "report.md").read_text() == summary["report"]
    # figsize (6, 4) at 110 dpi; bars (and error bars) and points drawn in colour
    assert_figure(pub / "ap50_by_method.png", 660, 440, min_data_pixels=2000)
    assert_figure(pub / "ap50_vs_images.png", 660, 440)


def test_the_report_has_a_column_per_category_of_the_run(tmp_path):
    from curator.pipeline.config import Settings
    from curator.pipeline.context import InputStage, StageContext
    from curator.pipeline.manifest import read_manifest
    from curator.stages.report import ReportParams, report

    own = ["person", "mug", "door"]
    work = tmp_path / "work"
    _metrics_stage(work, "ev0", [{"model": m, "task": t, "category": c, "ap50": ap + k, "n_images": 10}
                                 for m, ap in (("A", 30.0), ("B", 20.0)) for t in ("bbox", "segm")
                                 for k, c in enumerate([*own, "average"])])
    ctx = StageContext(stage_name="report", stage_type="report", stage_dir=work / "report", workdir=work, seed=0,
                       settings=Settings(categories=own), outputs=(), cache_key="abc",
                       inputs={"ev0": InputStage("ev0", work / "ev0", read_manifest(work / "ev0"))})
    (work / "report").mkdir()
    text = report(ctx, ReportParams(tables=[{"title": "T", "methods": ["A", "B"]}]))["report"]
    assert "| Task | Method | Images | person | mug | door | average |" in text
    assert "| bbox | B | - | 20.00 ± 0.00 | 21.00 ± 0.00 | 22.00 ± 0.00 | 23.00 ± 0.00 |" in text and "chair" not in text


def test_report_includes_run_notes_and_names_the_measured_commits(tmp_path):
    """A hand-written note lives in its own file (the report is never edited); its text enters
    the report under '## Notes' and its content the cache key; the stamp names the commits the
    measured stages ran at ('unknown' for a manifest written before manifests carried one)."""
    import pytest
    from support.reports import set_commit, stage_key

    from curator.pipeline.config import Settings
    from curator.pipeline.context import InputStage, StageContext
    from curator.pipeline.manifest import read_manifest
    from curator.stages.report import ReportParams, report

    work = tmp_path / "work"
    rows = [{"model": m, "task": "bbox", "category": "average", "ap50": ap, "n_images": 10} for m, ap in (("A", 30.0), ("B", 20.0))]
    for name in ("ev0", "ev1", "ev2"):
        _metrics_stage(work, name, rows)
    set_commit(work / "ev0", "abc1234")
    set_commit(work / "ev1", "abc1234")  # ev2: written before manifests named their commit
    notes = tmp_path / "notes.md"
    notes.write_text("Seed 2 ran on another machine.\n")
    (work / "report").mkdir()
    ctx = StageContext(stage_name="report", stage_type="report", stage_dir=work / "report", workdir=work, seed=0,
                       settings=Settings(), outputs=(), cache_key="abc",
                       inputs={n: InputStage(n, work / n, read_manifest(work / n)) for n in ("ev0", "ev1", "ev2")})
    params = {"tables": [{"title": "T", "methods": ["A", "B"]}], "run_notes": str(notes)}
    text = report(ctx, ReportParams(**params))["report"]
    assert text.endswith("\n## Notes\n\nSeed 2 ran on another machine.\n")
    assert (work / "report" / "report.md").read_text() == text
    stamp = text.splitlines()[2]
    assert "config hash `abc`" in stamp and stamp.split(";")[1].startswith(" measured by stages run at commits `abc1234`, `unknown`,")

    inputs = ["ev0", "ev1", "ev2"]
    before = stage_key("report", params, inputs, work)
    notes.write_text("Seed 2 ran on another machine, with AVX-512.\n")
    assert stage_key("report", params, inputs, work) != before  # a changed note reruns the report
    without = {k: v for k, v in params.items() if k != "run_notes"}
    assert stage_key("report", {**without, "run_notes": None}, inputs, work) == stage_key("report", without, inputs, work)
    with pytest.raises(FileNotFoundError, match="run_notes: no notes file at '.*absent.md'"):
        report(ctx, ReportParams(**{**params, "run_notes": str(tmp_path / "absent.md")}))


def test_run_stamp_names_each_measured_commit_once():
    from curator.provenance import run_stamp

    assert "measured" not in run_stamp("k", "c0")  # callers that measured nothing (the shipped policies' table)
    assert run_stamp("k", "c0", measured=["a1", "a1"]).endswith("; measured by stages run at commit `a1`")
    assert run_stamp("k", "c0", measured=["a1", "", "b2"]).endswith("; measured by stages run at commits `a1`, `unknown`, `b2`")


CPUINFO = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 26
model\t\t: 2
model name\t: AMD EPYC
flags\t\t: fpu avx2 avx512f avx512_bf16

processor\t: 1
model name\t: another CPU
"""


def test_cpu_model_names_family_and_vector_units(monkeypatch, tmp_path):
    """A bare "AMD EPYC" says too little: the figures of two such CPUs differed 2x."""
    import curator.provenance as machine

    assert machine._cpuinfo_first_block(CPUINFO)["model name"] == "AMD EPYC"
    fake = tmp_path / "cpuinfo"
    fake.write_text(CPUINFO)
    real_path = machine.Path
    monkeypatch.setattr(machine, "Path", lambda p: real_path(fake) if p == "/proc/cpuinfo" else real_path(p))
    assert machine.cpu_model() == "AMD EPYC (family 26 model 2, AVX-512, no AMX)"
    fake.write_text(CPUINFO.replace("avx512f avx512_bf16", "avx2 amx_tile").replace("AuthenticAMD", "GenuineIntel"))
    assert machine.cpu_model() == "AMD EPYC (family 26 model 2, AVX2, AMX)"


def test_steal_share_between_two_proc_stat_readings():
    """Benchmarks report the hypervisor's steal share: a shared VM's figures swing with it."""
    from curator.benchmarks import cpu_times, steal_percent

    first = cpu_times("cpu  100 0 50 800 10 0 0 40 0 0\ncpu0 50 0 25 400 5 0 0 20 0 0\nintr 1 2\n")
    second = cpu_times("cpu  200 0 100 1500 20 0 0 180 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n")
    assert first == (40, 1000) and second == (180, 2000)
    assert steal_percent(first, second) == 14.0
    assert cpu_times("cpu  1 2 3 4\n") is None  # a kernel without a steal column
    assert steal_percent(None, second) is None and steal_percent(second, first) is None


def test_indomain_epochs_default_override_and_bad_value(monkeypatch):
    import pytest

    from curator.benchmarks.detect import indomain_epochs

    monkeypatch.delenv("CURATOR_BENCH_INDOMAIN_EPOCHS", raising=False)
    assert indomain_epochs(20) == 20
    monkeypatch.setenv("CURATOR_BENCH_INDOMAIN_EPOCHS", " 60 ")
    assert indomain_epochs(20) == 60
    for bad in ("0", "-5", "sixty", "2.5"):
        monkeypatch.setenv("CURATOR_BENCH_INDOMAIN_EPOCHS", bad)
        with pytest.raises(ValueError, match="CURATOR_BENCH_INDOMAIN_EPOCHS.*positive whole number"):
            indomain_epochs(20)


def test_detector_bench_fine_tunes_as_the_finetune_stage_does_at_150_frames():
    """`bench detect`'s "what 150 labels buy" must measure the finetune stage's own recipe for 150 frames."""
    from curator.benchmarks.detect import FINETUNE_150
    from curator.detectors.builtin.finetune import default_epochs
    from curator.stages.finetune import FinetuneParams

    params = FinetuneParams().model_copy(update={"epochs": default_epochs(150)})
    assert {k: getattr(params, k) for k in FINETUNE_150} == FINETUNE_150


def test_report_pairs_each_method_with_the_reference_over_seeds():
    import pandas as pd

    from curator.evaluation import report as report_mod

    def diff(model, task, d, se):
        return {"model": model, "reference": "Random", "task": task, "category": "average", "diff": d, "se": se}

    rows = pd.DataFrame([diff("EITS", "bbox", 1.0, 0.5), diff("EITS", "bbox", 2.0, 0.7), diff("EITS", "bbox", 3.0, 0.6),
                         diff("SC", "bbox", -1.0, 0.4), diff("Random", "bbox", 0.0, 0.0),
                         {**diff("EITS", "bbox", 9.0, 1.0), "category": "tv"},  # not the average: left out
                         {**diff("EITS", "bbox", 9.0, 1.0), "reference": "Pre-trained"}])  # another reference: left out
    paired = report_mod.paired_rows(rows, "Random", ["EITS", "SC"])
    eits = paired[paired.model == "EITS"].iloc[0]
    assert eits["n"] == 3 and eits["mean"] == 2.0 and abs(eits["se_seeds"] - 1.0 / 3 ** 0.5) < 1e-12
    assert abs(eits["se_bootstrap"] - 0.6) < 1e-12 and eits["per_seed"] == [1.0, 2.0, 3.0]
    text = report_mod.paired_markdown(paired, "Random", ["EITS", "SC"])
    assert "| bbox | EITS | 3 | +2.00 | 0.58 | 0.60 | +1.00, +2.00, +3.00 |" in text
    assert "| bbox | SC | 1 | -1.00 | - | 0.40 | -1.00 |" in text  # one seed: no SE over seeds


def test_table_one_walks_with_the_shipped_policies_and_reuses_the_selection_benchmark():
    p = load_pipeline(PIPELINES / "table1.yaml")
    by_name = {s.name: s for s in p.stages}
    selection = {s["name"]: s for s in build_selection()["stages"]}
    table_one = {s["name"]: s for s in table1.build_table_one()["stages"]}
    # the evaluation set is the selection benchmark's, unchanged; its random-goal rows are opt-in
    for name in ("pretrain", "eval_collect", "eval_label"):
        assert table_one[name] == selection[name]
    assert "finetune_random_150_s1" not in table_one
    with_goals = table1.build_table_one(dataclasses.replace(table1.TABLE_ONE, random_goals_row=True))
    with_goals_stages = {s["name"]: s for s in with_goals["stages"]}
    for name in ("pool_s1", "finetune_random_150_s1"):
        assert with_goals_stages[name] == selection[name]
    assert table1.RANDOM_GOALS_ROW in with_goals_stages["report_table1"]["params"]["tables"][0]["methods"]
    assert "finetune_random_150_s1" in with_goals_stages["evaluate_t1_s1"]["params"]["names"]
    for seed in (0, 1, 2):
        walks = {k: by_name[f"t1_{k}_s{seed}"].params for k in ("random", "coverage", "semantic_curiosity", "eits")}
        assert walks["random"].policy == "learned" and by_name[f"t1_random_s{seed}"].inputs == ["policy_random"]
        assert [walks[k].policy for k in ("coverage", "semantic_curiosity", "eits")] == ["coverage", "semantic_curiosity", "eits"]
        assert {w.first_scene for w in walks.values()} == {4 * seed} and {w.scene_set for w in walks.values()} == {"train"}
        assert by_name[f"select_t1_random_s{seed}"].params.rules == ("random",)
        assert by_name[f"select_t1_eits_s{seed}"].params.rules == ("u",)
        assert {by_name[f"select_t1_{k}_s{seed}"].params.budget for k, _, _ in table1.TABLE_ONE.methods} == {150}
        ev = by_name[f"evaluate_t1_s{seed}"].params
        assert ev.reference == f"finetune_t1_random_s{seed}" and ev.names[ev.reference] == "Random"
    report = by_name["report_table1"]
    assert report.params.reference == "Random"
    walks = by_name["compare_t1_walks"].params  # the walks paired with Random, read from the same score tables
    assert walks.reference == "Random" and walks.policies["Random"] == [f"t1_random_s{s}_score" for s in (0, 1, 2)]
    assert set(walks.policies) == {"Random", "Coverage (shipped)", "Semantic Curiosity (shipped)", "EITS (shipped)"}
    assert report.params.tables[0].methods[:2] == [EXTRA_CLASSES_ROW, "Pre-trained"]
