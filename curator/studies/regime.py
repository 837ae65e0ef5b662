"""What does a label buy where the paper worked? AP50 against labels from 50 to 2,400 for random
frames, u > 0.1 best first (the paper's hard samples under a budget) and u > 0.1 spread over
places, on pools of random-goal walks four times the largest budget; the paper's no-budget row
(every frame with u > 0.1); the shipped EITS policy's walks at 2,400 labels; and the fine-tune's
own checks: two-thirds of the steps, and no replay, at 150 and 2,400 (pipelines/regime.yaml).

Every fine-tune leaves ``epochs`` unset, so each budget trains the length the finetune stage gives
it by default (curator.detectors.builtin.finetune.default_epochs). Each (budget, seed) cell has its
own evaluate stage: ``curator run pipelines/regime.yaml --to evaluate_b2400_s0`` runs one cell.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from curator.detectors.builtin.finetune import default_epochs
from curator.studies.common import RESULTS, curves_stage, generated, label_rules, stage
from curator.studies.selection import SELECTION


@dataclass(frozen=True)
class RegimePreset:
    """The regime map: per seed one pool of random-goal walks in that seed's own `train` houses
    (``houses_per_seed`` from house ``houses_per_seed * seed``), scored once; per rule and budget a
    selection, oracle labels and a fine-tune from the shipped pre-trained detector, scored on the
    selection benchmark's class-balanced evaluation set."""

    name: str
    workdir: str
    settings: dict[str, Any]
    pool: dict[str, Any]
    """collect params of one seed's walks (first_scene is set per seed): 16 houses x 4 episodes x
    150 steps = 9,600 frames, 4 times the largest budget."""
    houses_per_seed: int
    eval_collect: dict[str, Any]
    eval_frames: int
    eval_min_per_class: int
    finetune: dict[str, Any]
    """finetune params of every cell; ``epochs`` left out on purpose (the stage's default rule)."""
    seeds: tuple[int, ...] = (0, 1, 2)
    budgets: tuple[int, ...] = (50, 150, 600, 2400)
    rules: tuple[str, ...] = ("random", "u", "spread")
    delta: float = 0.1
    min_frame_gap: int = 2
    check_budgets: tuple[int, ...] = (150, 2400)
    """Budgets of the fine-tune checks: random frames at two-thirds of the steps, and without replay."""
    repeats: int = 2
    """Extra fine-tunes of random frames at each check budget, same labels, other fine-tune seeds
    (stage seed + 1000 k): the fine-tune seed's share of the variance, apart from the pool's."""
    repeat_seeds: tuple[int, ...] = (0,)
    """The seeds whose checks repeat the fine-tune (one pool tells the fine-tune seed's spread; at
    2,400 labels each repeat costs a 10-minute fine-tune)."""
    walker: str = "eits"
    """The shipped policy whose walks (same houses, same size) give the EITS arm at the largest budget."""
    all_pass: bool = True
    """The no-budget row (every frame with u > delta)."""
    eits: bool = True
    """The EITS arm: the walker's pools and u best first at the largest budget."""
    resamples: int = 1000
    publish_dir: str | None = None
    comment: str = ""
    arm_names: dict[str, str] = field(default_factory=lambda: {
        "eits_u": "EITS walks, u > 0.1 best first",
        "two_thirds": "Random frames, 2/3 of the steps",
        "no_replay": "Random frames, no replay",
        "repeat": "Random frames, the same labels, another fine-tune seed",
    })


REGIME = RegimePreset(
    name="default",
    workdir="runs/regime",
    settings={"device": "auto", "precision": "fp32", "image_width": 160, "image_height": 120},
    pool={"scene_set": "train", "scenes": 16, "episodes_per_scene": 4, "steps": 150, "policy": "random_goal"},
    houses_per_seed=16,
    eval_collect=SELECTION.eval_collect,
    eval_frames=SELECTION.eval_frames,
    eval_min_per_class=SELECTION.eval_min_per_class,
    finetune={"batch_size": 16, "lr": 0.0001},
    publish_dir=f"{RESULTS}/regime",
    comment="two CPU cores: about 2.5 hours per seed (the 2,400-label fine-tunes take about 13 min each; seed 0 runs the checks and repeats, about 1.5 hours more), resumable; "
            "each (budget, seed) evaluates on its own, so `--to evaluate_b2400_s0` runs one cell",
)

ALL_PASS = "u > 0.1, all"
"""The no-budget row's model name: every frame of the pool with u > 0.1 (the paper's Table III)."""


def partial(done: set[str], preset: RegimePreset = REGIME) -> RegimePreset:
    """The preset cut to the cells whose evaluate stages are in ``done`` (stage names): the seeds
    and budgets every one of whose cells finished, the checks, no-budget row and EITS arm where
    every kept seed has them. Its report (``regime_report``) reads what has finished so far."""
    from dataclasses import replace

    seeds = tuple(s for s in preset.seeds if any(f"evaluate_b{b}_s{s}" in done for b in preset.budgets))
    budgets = tuple(b for b in preset.budgets if seeds and all(f"evaluate_b{b}_s{s}" in done for s in seeds))
    if not budgets:
        raise ValueError(f"regime: no budget has finished for every seed begun ({', '.join(map(str, seeds)) or 'none'})")
    checks = tuple(b for b in preset.check_budgets if b in budgets and all(f"evaluate_checks_b{b}_s{s}" in done for s in seeds))
    return replace(preset, name="partial", seeds=seeds, budgets=budgets, check_budgets=checks,
                   all_pass=all(f"evaluate_all_s{s}" in done for s in seeds),
                   eits=max(preset.budgets) in budgets and all(f"evaluate_eits_s{s}" in done for s in seeds))


def check_epochs(budget: int) -> int:
    """Epochs of the two-thirds check at ``budget``: two-thirds of the default, rounded."""
    return max(1, round(default_epochs(budget) * 2 / 3))


def build_regime(preset: RegimePreset = REGIME) -> dict[str, Any]:
    """pretrain and the evaluation set; per seed a pool (collect -> detect -> score), per budget and
    rule select -> label -> finetune and one evaluate per budget; the no-budget row; the fine-tune
    checks; the EITS walks at the largest budget; then the regime report over seeds."""
    label = {"source": "simulator", "min_area": 25}
    rules = label_rules(preset.delta)
    top = max(preset.budgets)
    stages: list[dict] = [
        stage("pretrain", "pretrain", {}),
        stage("eval_collect", "collect", preset.eval_collect),
        stage("eval_label", "label", {**label, "sample_frames": preset.eval_frames,
                                      "min_instances_per_class": preset.eval_min_per_class}, ["eval_collect"]),
    ]
    evaluations: list[str] = []
    evaluation_seeds: list[int] = []
    frames: dict[str, list[str]] = {}
    finetunes: dict[str, list[str]] = {}

    def cell(tag: str, pool: str, select: dict, finetune: dict, model: str, seed: int, labels: str | None = None) -> str:
        """select -> label -> finetune (the label stage reused when ``labels`` names one); the finetune's name."""
        sel, lab, ft = f"select_{tag}_s{seed}", labels or f"label_{tag}_s{seed}", f"finetune_{tag}_s{seed}"
        if labels is None:
            stages.append(stage(sel, "select", select, [f"{pool}_score"], seed))
            stages.append(stage(lab, "label", label, [pool, sel], seed))
            frames.setdefault(model, []).append(sel)
        else:  # the same frames as the cell whose labels it trains on
            frames.setdefault(model, []).append(labels.replace("label_", "select_", 1))
        stages.append(stage(ft, "finetune", dict(finetune), ["pretrain", pool, lab], seed))
        finetunes.setdefault(model, []).append(ft)
        return ft

    def evaluate(name: str, names: dict[str, str], reference: str | None, seed: int) -> None:
        params: dict[str, Any] = {"names": names, "resamples": preset.resamples}
        if reference:
            params["reference"] = reference
        stages.append(stage(name, "evaluate", params, [*names, "eval_collect", "eval_label"], seed))
        evaluations.append(name)
        evaluation_seeds.append(seed)

    for seed in preset.seeds:
        pool = f"pool_s{seed}"
        walks = {**preset.pool, "first_scene": preset.houses_per_seed * seed}
        stages.append(stage(pool, "collect", walks, None, seed))
        stages.append(stage(f"{pool}_detect", "detect", None, [pool, "pretrain"], seed))
        stages.append(stage(f"{pool}_score", "score", None, [pool, f"{pool}_detect"], seed))
        for budget in preset.budgets:
            names = {"pretrain": "Pre-trained"}
            for rule in preset.rules:
                select = {**rules[rule][1], "budget": budget, "min_frame_gap": preset.min_frame_gap}
                names[cell(f"{rule}_{budget}", pool, select, preset.finetune, f"{rule}@{budget}", seed)] = f"{rule}@{budget}"
            evaluate(f"evaluate_b{budget}_s{seed}", names, f"random@{budget}", seed)
        if preset.all_pass:
            everything = {"rules": ["u"], "u_threshold": preset.delta, "min_frame_gap": preset.min_frame_gap}
            # paired with random frames at the largest budget, the budgeted row nearest its count
            evaluate(f"evaluate_all_s{seed}", {cell("all", pool, everything, preset.finetune, ALL_PASS, seed): ALL_PASS,
                                              f"finetune_random_{top}_s{seed}": f"random@{top}"}, f"random@{top}", seed)
        for budget in preset.check_budgets:
            random_labels = f"label_random_{budget}_s{seed}"
            names = {f"finetune_random_{budget}_s{seed}": f"random@{budget}"}
            names[cell(f"two_thirds_{budget}", pool, {}, {**preset.finetune, "epochs": check_epochs(budget)},
                       f"two_thirds@{budget}", seed, random_labels)] = f"two_thirds@{budget}"
            names[cell(f"no_replay_{budget}", pool, {}, {**preset.finetune, "replay": 0.0}, f"no_replay@{budget}", seed,
                       random_labels)] = f"no_replay@{budget}"
            for k in range(1, preset.repeats + 1 if seed in preset.repeat_seeds else 1):
                ft = cell(f"random_{budget}_r{k}", pool, {}, preset.finetune, f"repeat{k}@{budget}", seed, random_labels)
                stages[-1]["seed"] = seed + 1000 * k
                names[ft] = f"repeat{k}@{budget}"
            evaluate(f"evaluate_checks_b{budget}_s{seed}", names, f"random@{budget}", seed)
        if not preset.eits:
            continue
        walked = f"{preset.walker}_pool_s{seed}"
        stages.append(stage(walked, "collect", {**walks, "policy": preset.walker}, None, seed))
        stages.append(stage(f"{walked}_detect", "detect", None, [walked, "pretrain"], seed))
        stages.append(stage(f"{walked}_score", "score", None, [walked, f"{walked}_detect"], seed))
        u_select = {**rules["u"][1], "budget": top, "min_frame_gap": preset.min_frame_gap}
        eits = cell(f"eits_u_{top}", walked, u_select, preset.finetune, f"eits_u@{top}", seed)
        evaluate(f"evaluate_eits_s{seed}", {f"finetune_random_{top}_s{seed}": f"random@{top}",
                                           f"finetune_u_{top}_s{seed}": f"u@{top}", eits: f"eits_u@{top}"},
                 f"random@{top}", seed)
    arms = {k: v for k, v in preset.arm_names.items() if k != "repeat"}
    arms |= {f"repeat{k}": f"{preset.arm_names['repeat']} ({k})" for k in range(1, preset.repeats + 1)}
    shown = {k: rules[k][0] for k in preset.rules} | arms
    report: dict[str, Any] = {
        "title": f"The paper's regime: what a label buys from {min(preset.budgets)} to {top:,} labels (preset {preset.name}: "
                 f"seeds {', '.join(map(str, preset.seeds))}; budgets {', '.join(f'{b:,}' for b in preset.budgets)})",
        "evaluations": evaluations, "evaluation_seeds": evaluation_seeds, "rules": shown,
        "budgets": list(preset.budgets), "no_budget": [ALL_PASS] if preset.all_pass else [], "frames": frames, "finetunes": finetunes,
        "targets": "regime", "files_prefix": "regime",
    }
    out = curves_stage("regime_report", report, evaluations, frames, preset.publish_dir)
    out["inputs"] = [*out["inputs"], *[s for fts in finetunes.values() for s in fts]]
    stages.append(out)
    return {"workdir": preset.workdir, "seed": 0, "settings": dict(preset.settings), "stages": stages}


def render_regime(preset: RegimePreset = REGIME) -> str:
    rules = "".join(f"#   {k:<17} {label_rules(preset.delta)[k][0]}\n" for k in preset.rules)
    top = max(preset.budgets)
    comment = (
        f"# {preset.comment}. Edit the preset there, not this file.\n#\n#   curator run pipelines/regime.yaml\n#\n"
        f"# Per seed ({', '.join(map(str, preset.seeds))}) random-goal walks in {preset.houses_per_seed} `train` houses of its own "
        f"({preset.pool['scenes'] * preset.pool['episodes_per_scene'] * preset.pool['steps']:,} frames), detected and scored;\n"
        f"# per label budget ({', '.join(map(str, preset.budgets))} frames) and rule: select, oracle labels, fine-tune the shipped\n"
        "# detector for the finetune stage's default length (epochs unset: 6,000 x (n / 150) ** 0.75 presentations), and\n"
        f"# evaluate on {preset.eval_frames} frames of held-out `test` houses with at least {preset.eval_min_per_class} objects "
        f"of every class. Rules:\n{rules}"
        f"# plus every frame with u > {preset.delta:g} (no budget); random frames at two-thirds of the steps and without replay at\n"
        f"# {', '.join(map(str, preset.check_budgets))} labels; and the shipped {preset.walker} policy's walks in the same houses with "
        f"u > {preset.delta:g} best first at {top:,}.\n"
    )
    return generated(__name__, f"RegimePreset {preset.name!r}", comment, build_regime(preset))


def finished_evaluations(workdir: str | Path) -> set[str]:
    """The evaluate stages of ``workdir`` that finished (their manifest is written last)."""
    from curator.pipeline.manifest import read_manifest

    return {d.name for d in Path(workdir).glob("evaluate_*") if read_manifest(d) is not None}


def current_evaluations(workdir: str | Path) -> set[str]:
    """The evaluate stages of ``workdir`` that are finished and current: pipelines/regime.yaml's
    plan would skip them (a cell whose code or params changed since it ran is not among them)."""
    from curator.pipeline.config import load_pipeline
    from curator.pipeline.runner import plan
    from curator.studies.common import PIPELINES

    pipeline = load_pipeline(PIPELINES / "regime.yaml", workdir=workdir, check_paths=False)
    return {i.stage.name for i in plan(pipeline) if i.action == "skip" and i.stage.spec.type == "evaluate"}


def render_partial(workdir: str | Path, done: set[str] | None = None) -> str:
    """A run file of the cells finished in ``workdir`` so far (``done``; default: the current ones,
    so that no stale cell is trained again): every stage of those cells is cached there, so running
    it renders the regime report over what has finished, marked partial."""
    preset = partial(current_evaluations(workdir) if done is None else done)
    spec = {**build_regime(preset), "workdir": str(workdir)}
    comment = (f"# pipelines/regime.yaml cut to the cells finished in {workdir}: seeds {', '.join(map(str, preset.seeds))}, "
               f"budgets {', '.join(map(str, preset.budgets))}.\n# Rendered by `python -m curator.studies --regime-partial "
               f"{workdir}`; run it with `curator run FILE --to regime_report`.\n")
    return generated(__name__, "partial", comment, spec)

