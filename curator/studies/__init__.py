"""The studies: presets that generate the pipeline files of curator's benchmarks and comparisons.

One module per study, each with the question it answers in its docstring and a ``render_*``
function that writes its generated file(s) in pipelines/: benchmark (the paper's comparison,
benchmark.yaml and benchmark_paper.yaml), exploration, policies, shipped_exploration, table1,
selection, finetune_stability, self_training, stacked (the levers at 150 labels together), regime (the paper's
label regime) and label_efficiency (label_efficiency.yaml and
label_efficiency_tiny.yaml); common holds what several share. ``python -m curator.studies``
(re)writes every generated file, ``--check`` fails when one is stale (a test does too). The
studies that publish reports write them to benchmarks/results/<study>/ (benchmarks/results/README.md).
"""

from __future__ import annotations

from pathlib import Path

from curator.studies import (
    benchmark,
    exploration,
    finetune_stability,
    label_efficiency,
    policies,
    regime,
    selection,
    self_training,
    stacked,
    shipped_exploration,
    table1,
)
from curator.studies.common import PIPELINES


def files() -> dict[Path, str]:
    """Every generated pipeline file and its text."""
    return {PIPELINES / "benchmark.yaml": benchmark.render(benchmark.SMALL),
            PIPELINES / "benchmark_paper.yaml": benchmark.render(benchmark.PAPER),
            PIPELINES / "exploration.yaml": exploration.render_exploration(),
            PIPELINES / "policies.yaml": policies.render_policies(),
            PIPELINES / "shipped_exploration.yaml": shipped_exploration.render_shipped_exploration(),
            PIPELINES / "table1.yaml": table1.render_table_one(),
            PIPELINES / "label_efficiency.yaml": label_efficiency.render_label_efficiency(label_efficiency.LABEL_EFFICIENCY),
            PIPELINES / "label_efficiency_tiny.yaml": label_efficiency.render_label_efficiency(label_efficiency.LABEL_EFFICIENCY_TINY),
            PIPELINES / "selection.yaml": selection.render_selection(selection.SELECTION),
            PIPELINES / "finetune_stability.yaml": finetune_stability.render_finetune_stability(),
            PIPELINES / "self_training.yaml": self_training.render_self_training(),
            PIPELINES / "regime.yaml": regime.render_regime(),
            PIPELINES / "stacked.yaml": stacked.render_stacked()}
