"""``train_policy``: train the exploration policy with PPO on ``train`` houses (or write ``random``).

The reward (``reward``) picks the method: ``eits`` (the paper, r_d + r_u), its ablations
``eits_no_rd`` / ``eits_no_ru``, ``coverage`` (Active Neural SLAM), ``semantic_curiosity``, or
``random`` (nothing is trained; collect then draws uniformly random long-term goals). Defaults
are the paper's PPO settings; ``env_steps`` is the budget (the paper trains 500k steps).

The frozen detector comes from the one input stage of type ``pretrain`` or ``finetune`` (needed
by ``eits*`` and ``semantic_curiosity``; ``coverage`` trains without one unless
``use_detector: always``). Progressive training (the paper's n = 2, 3) is this stage again with
the latest ``finetune`` stage as its input.

Training longer without starting over: give the stage a shorter ``train_policy`` run of the same
settings (only ``env_steps`` larger) as an input; it starts from that run's last checkpoint and
ends with the weights a run of the whole budget would have (nothing depends on the budget).

Starting from a shipped policy (curator.exploration.shipped) instead of a random network:
``init_policy: eits``; its map and network settings must equal the stage's.

Stage folder (``collect`` loads a policy from it: give collect this stage as an input)::

    train_policy/
        policy.pt             the policy (weights + network / loop / reward config)
        detector/             copy of the detector it was trained with (model.safetensors, card)
        checkpoint.pt         training state; a killed run resumes from the last update
        curves.png            reward terms, explored area, episode return, PPO losses
        policy_curves/        table policy_curves, one row per update
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from curator.exploration.ppo import PPOSettings
from curator.exploration.rewards import SEMANTIC_REWARDS, RewardConfig, RewardName, RewardWeights, check_reward
from curator.exploration.rollout import LoopSettings
from curator.pipeline import StageContext, StageInputError, StageParams, stage
from curator.stages.models import MODEL_STAGE_TYPES


class TrainPolicyParams(StageParams, RewardWeights, PPOSettings, LoopSettings):
    # The reward weights, PPO hyper-parameters (the paper's values) and map/episode settings are
    # the library configs' fields (RewardWeights, PPOSettings, LoopSettings); the rest is the stage's.
    reward: RewardName = Field("eits", description=RewardConfig.model_fields["name"].description)
    env_steps: int = Field(500_000, ge=1, description="Training budget in environment steps (all envs together), rounded up to whole updates.")
    scene_set: Literal["train", "val", "test"] = Field("train", description="Houses to train on.")
    scenes: int = Field(16, ge=1, description="Number of houses, from index first_scene; envs cycle through them.")
    first_scene: int = Field(0, ge=0, description="Index of the first house.")
    num_envs: int = Field(4, ge=1, le=64, description="Environments stepped together.")
    width: int | None = Field(128, ge=16, le=640, description="Camera width (None: settings.image_width).")
    height: int | None = Field(128, ge=16, le=480, description="Camera height (None: settings.image_height).")
    goal_grid: int = Field(15, ge=2, description="Long-term goals form a goal_grid x goal_grid grid over the map.")
    uncertainty_channel: bool = Field(
        True, description="Give the policy the map's per-column uncertainty u (max over height of each voxel's second-largest "
                          "class probability) as an input channel; false: the paper's map channels only.",
    )
    goal_inputs: bool = Field(
        True, description="The actor head also reads each goal block's own input channels (mean and max over the block).",
    )
    use_detector: Literal["auto", "always", "never"] = Field(
        "auto", description="auto: run the detector when the reward needs it (eits*, semantic_curiosity)."
    )
    init_policy: str | None = Field(
        None, description="Start from a shipped policy's weights (eits, coverage, semantic_curiosity; see curator.exploration.shipped) "
                          "instead of a random network; its map and network settings must equal this stage's.",
        json_schema_extra={"cache": "when_set"},
    )
    torch_threads: int | None = Field(
        None, ge=1,
        description="torch threads while training; None leaves torch's default (one per core), which was fastest on an "
                    "idle 2-core machine (full loop 106 vs 72 steps/s); 1 can win when other jobs share the cores.",
    )

    @model_validator(mode="after")
    def _check(self):
        if self.reward in SEMANTIC_REWARDS and self.use_detector == "never":
            raise ValueError(f"reward {self.reward!r} needs the detector; use_detector cannot be 'never'")
        check_reward(self.reward, self.w_d, self.w_u)
        per_episode = self.episode_steps // self.local_steps
        if self.episode_steps % self.local_steps or self.num_steps % per_episode:
            raise ValueError(
                f"episode_steps ({self.episode_steps}) must be a multiple of local_steps ({self.local_steps}) and num_steps "
                f"({self.num_steps}) a multiple of the {per_episode} global steps per episode"
            )
        return self


@stage("train_policy", params=TrainPolicyParams, outputs=("policy_curves",), version="3",
       categories=lambda params: "it walks the simulator's houses with the built-in detector")
def train_policy(ctx: StageContext, params: TrainPolicyParams) -> dict:
    """Train the exploration policy with PPO (eits, ablations, coverage, semantic_curiosity) or write 'random'."""
    import torch

    from curator.exploration.curves import curve_table, plot_curves
    from curator.exploration.network import GlobalPolicyNet
    from curator.exploration.shipped import shipped_weights
    from curator.exploration.train import (
        CHECKPOINT_FILE,
        PLOT_FILE,
        POLICY_FILE,
        PolicyLoadError,
        continue_from,
        copy_detector,
        curve_ends,
        save_policy,
        train,
        train_config,
        trained_with,
        updates_done,
    )
    from curator.sim.env import VectorEnv

    cfg = train_config(params, ctx.seed, params.width or ctx.settings.image_width, params.height or ctx.settings.image_height)
    if params.reward == "random":  # nothing to learn: the file says "random goals"
        save_policy(ctx.stage_dir / POLICY_FILE, GlobalPolicyNet(cfg.network), cfg)
        ctx.declare_output("policy", POLICY_FILE)
        ctx.write("policy_curves", curve_table([]))
        return {"reward": "random", "updates": 0, "env_steps": 0}

    detector = None
    source = ctx.input_of_types(*MODEL_STAGE_TYPES)
    wants = params.use_detector == "always" or (params.use_detector == "auto" and params.reward in SEMANTIC_REWARDS)
    if wants:
        if source is None:
            raise StageInputError(
                f"stage {ctx.stage_name!r} (reward {params.reward!r}) needs a detector: add a pretrain or finetune stage to its inputs"
            )
        from curator.detectors.loading import load_detector

        model = source.artifact("model")
        detector = load_detector(model, device=ctx.device, precision=ctx.precision)
        copy_detector(model.parent if model.is_file() else model, ctx.stage_dir / "detector")

    previous = ctx.input_of_types("train_policy")
    if previous is not None:
        theirs, ours = trained_with(previous.dir), getattr(detector, "model_id", None)
        if theirs != ours:
            raise StageInputError(
                f"stage {ctx.stage_name!r} cannot continue from {previous.name!r}: that policy was trained with detector {theirs}, "
                f"this stage's is {ours}; give both the same pretrain/finetune input"
            )
        if not (ctx.stage_dir / CHECKPOINT_FILE).exists():  # not a resume of this stage
            try:
                continue_from(previous.dir, ctx.stage_dir, cfg)
            except ValueError as e:
                raise StageInputError(f"stage {ctx.stage_name!r} cannot continue from {previous.name!r}: {e}") from e

    init_weights = None
    if params.init_policy is not None:
        try:
            init_weights = shipped_weights(params.init_policy, cfg)
        except PolicyLoadError as e:
            raise StageInputError(f"stage {ctx.stage_name!r} params.init_policy: {e}") from e

    def make_env(ids, seed):
        return VectorEnv(ids, cfg.width, cfg.height, seed, max_steps=cfg.loop.episode_steps)

    threads = torch.get_num_threads()
    if params.torch_threads:
        torch.set_num_threads(params.torch_threads)
    try:
        with ctx.progress_task("PPO updates", total=cfg.num_updates) as update:
            update(updates_done(ctx.stage_dir))  # resumed or continued: those are done

            def after_update(row: dict) -> None:
                # checkpoint.pt is saved; record the update so that the runner resumes this
                # folder after a kill instead of emptying it and starting over
                with ctx.unit(f"update-{int(row['update']):05d}"):
                    pass
                update(1, explored=row["explored_m2"], ret=row["episode_return"])

            rows = train(cfg, make_env, detector, ctx.stage_dir, progress=after_update, init_weights=init_weights)
    finally:
        torch.set_num_threads(threads)
    ctx.write("policy_curves", curve_table(rows))
    plot_curves(rows, ctx.stage_dir / PLOT_FILE, f"{ctx.stage_name}: reward {params.reward}")
    ctx.declare_output("policy", POLICY_FILE)
    last = rows[-1]
    speed = last["env_steps"] / max(last["wall_s"], 1e-9)
    return {
        "report": f"{ctx.stage_name}: {params.reward} policy trained for {int(last['env_steps']):,} env steps "
                  f"({len(rows)} PPO updates, {speed:.1f} steps/s)",
        "reward": params.reward,
        "updates": len(rows),
        "env_steps": int(last["env_steps"]),
        **curve_ends(rows, ("explored_m2", "episode_return", "r_u_per_episode")),
        "steps_per_s": round(last["env_steps"] / max(last["wall_s"], 1e-9), 1),
        "detector": None if detector is None else getattr(detector, "model_id", None),
        **({"continued_from": previous.name} if previous is not None else {}),
        **({"init_policy": params.init_policy} if params.init_policy else {}),
    }
