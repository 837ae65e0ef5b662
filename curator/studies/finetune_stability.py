"""How much does one fine-tune's AP50 hang on its seed? One labeled set of the selection benchmark
fine-tuned with several stage seeds, with and without a moving average of the weights, on the
benchmark's evaluation set (pipelines/finetune_stability.yaml)."""

from __future__ import annotations

from typing import Any

from curator.studies.common import generated, stage
from curator.studies.selection import SELECTION, SelectionPreset, build_selection


def build_finetune_stability(preset: SelectionPreset = SELECTION, rule: str = "random", budget: int = 150,
                             seeds: tuple[int, ...] = (0, 100, 101),
                             ema_decays: tuple[float | None, ...] = (0.0, None)) -> dict[str, Any]:
    """How much one fine-tune's AP50 hangs on its seed: the selection benchmark's frames of seed 0
    (``rule`` at ``budget``) fine-tuned with several stage seeds (data order, augmentation) and each
    weight-averaging decay (0: the last weights; None: the finetune stage's default average), all on
    the benchmark's evaluation set (same workdir: the shared stages are cached)."""
    base = {s["name"]: s for s in build_selection(preset)["stages"]}
    tag = f"{rule}_{budget}_s0"
    keep = ["pretrain", "eval_collect", "eval_label", "pool_s0", "pool_s0_detect", "pool_s0_score", f"select_{tag}", f"label_{tag}"]
    stages = [base[n] for n in keep]
    names = {"pretrain": "Pre-trained"}
    for decay in ema_decays:
        label = "weight average (default)" if decay is None else "last weights" if decay == 0 else f"ema {decay:g}"
        for seed in seeds:
            if decay is None and seed == 0:  # the benchmark's own fine-tune
                name = f"finetune_{tag}"
            else:
                name = f"finetune_{tag}_{'average' if decay is None else f'ema{round(decay * 1000)}'}_seed{seed}"
            params = dict(base[f"finetune_{tag}"]["params"], **({} if decay is None else {"ema_decay": decay}))
            stages.append(stage(name, "finetune", params, ["pretrain", "pool_s0", f"label_{tag}"], seed))
            names[name] = f"{label}, seed {seed}"
    stages.append(stage("evaluate_stability", "evaluate", {"names": names, "resamples": preset.resamples},
                        ["pretrain", *[n for n in names if n != "pretrain"], "eval_collect", "eval_label"]))
    return {"workdir": preset.workdir, "seed": 0, "settings": dict(preset.settings), "stages": stages}


def render_finetune_stability() -> str:
    comment = (
        "# one labeled set of the selection benchmark (random frames, 150 labels, seed 0) fine-tuned with three seeds,\n"
        "# keeping the last weights (ema_decay 0) and the finetune stage's default weight average, scored on the benchmark's evaluation set;\n"
        "# it shares runs/selection with pipelines/selection.yaml, so the shared stages are cached. Two CPU cores: ~20 min.\n#\n"
        "#   curator run pipelines/finetune_stability.yaml\n#\n"
    )
    return generated(__name__, "build_finetune_stability", comment, build_finetune_stability())
