"""The train_policy stage: every reward from YAML, tiny real runs, checkpoint resume, policy files."""

from __future__ import annotations

import copy

import pytest
import torch

from curator.pipeline import PipelineError
from curator.exploration.rewards import REWARD_NAMES, RewardConfig
from curator.exploration.rollout import LoopConfig, RandomGoals
from curator.exploration.train import CHECKPOINT_FILE, LearnedGoals, TrainConfig, load_policy, train
from curator.exploration.ppo import PPOConfig
from support.images import assert_figure, coloured_pixels
from support.pipelines import load_dict, read_table, run_pipeline

TINY = {"env_steps": 100, "num_envs": 2, "width": 48, "height": 48, "episode_steps": 50, "num_steps": 2, "num_minibatches": 2,
        "scenes": 2, "learning_rate": 1e-3}
TINY_PRETRAIN = {"name": "pretrain", "type": "pretrain", "params": {"images": 8, "val_images": 0, "epochs": 1, "batch_size": 8}}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _spec(reward: str, **params) -> dict:
    return {
        "seed": 3,
        "settings": {"image_width": 48, "image_height": 48},
        "stages": [TINY_PRETRAIN, {"name": "policy", "type": "train_policy", "inputs": ["pretrain"], "params": {**TINY, "reward": reward, **params}}],
    }


@pytest.mark.parametrize("reward", REWARD_NAMES)
def test_every_reward_is_selectable_from_yaml(tmp_path, reward):
    pipeline = load_dict(_spec(reward, w_d=0.5), tmp_path)
    params = pipeline.stage("policy").params
    assert params.reward == reward and params.w_d == 0.5
    cfg = RewardConfig(name=reward, w_d=params.w_d)
    assert cfg.trains == (reward != "random")


def test_unknown_reward_and_bad_horizon_are_rejected_with_their_place(tmp_path):
    with pytest.raises(PipelineError) as err:
        load_dict(_spec("curiosity"), tmp_path)
    assert "stages[1].params.reward" in str(err.value)
    with pytest.raises(PipelineError, match="multiple"):
        load_dict(_spec("coverage", num_steps=3), tmp_path)
    with pytest.raises(PipelineError, match="random"):
        load_dict(_spec("eits", w_d=0, w_u=0), tmp_path)


def test_reward_weights_and_ablations():
    assert RewardConfig(name="eits", w_d=2, w_u=3).weights() == {"r_d": 2, "r_u": 3, "coverage_m2": 0, "inconsistency": 0}
    assert RewardConfig(name="eits_no_rd").weights()["r_d"] == 0
    assert RewardConfig(name="eits_no_ru").weights()["r_u"] == 0
    assert RewardConfig(name="coverage").weights()["coverage_m2"] == 1
    assert RewardConfig(name="semantic_curiosity").weights()["inconsistency"] == 1
    assert not any(RewardConfig(name="random").weights().values())


def test_every_reward_term_has_its_policy_curves_column():
    from curator.exploration.rewards import TERMS
    from curator.store.schemas import POLICY_CURVES

    assert {f"{k}_per_episode" for k in TERMS} <= set(POLICY_CURVES.schema.names)


def test_uncertainty_reward_counts_frames_with_a_confused_object():
    from curator.exploration.rewards import uncertainty_reward

    sure = torch.tensor([[0.05, 0.9, 0.01, 0.01, 0.01, 0.01, 0.01]])  # u = 0.01
    confused = torch.tensor([[0.1, 0.5, 0.3, 0.05, 0.05, 0.0, 0.0]])  # u = 0.3
    background_heavy = torch.tensor([[0.8, 0.15, 0.0, 0.0, 0.05, 0.0, 0.0]])  # u = 0.05 (background dropped)
    r = uncertainty_reward([sure, torch.cat([sure, confused]), background_heavy, torch.zeros(0, 7)], delta=0.1)
    assert r.tolist() == [0.0, 1.0, 0.0, 0.0]


def test_coverage_and_random_stages_run_and_collect_loads_them(tmp_path):
    spec = _spec("coverage")
    spec["stages"] = [spec["stages"][1] | {"inputs": []}, {"name": "rand", "type": "train_policy", "params": {**TINY, "reward": "random"}}]
    run_pipeline(spec, tmp_path)
    work = tmp_path / "work"
    curves = read_table(work, "policy", "policy_curves").to_pylist()
    assert [r["update"] for r in curves] == [1] and curves[0]["env_steps"] == 100
    assert curves[0]["explored_m2"] > 0 and curves[0]["coverage_m2_per_episode"] > 0
    image = assert_figure(work / "policy" / "curves.png", 1440, 288)  # figsize (18, 3.6) at 80 dpi: four panels
    # the update's point in the return and the explored-area panels, the first two quarters (no legend in either)
    assert coloured_pixels(image[:, :360]) > 0 and coloured_pixels(image[:, 360:720]) > 0
    learned = load_policy(work / "policy")
    assert learned.kind == "learned" and learned.reward.name == "coverage"
    assert isinstance(learned.goal_policy(), LearnedGoals)
    rand = load_policy(work / "rand")
    assert rand.kind == "random" and isinstance(rand.goal_policy(), RandomGoals)
    assert read_table(work, "rand", "policy_curves").num_rows == 0


def test_eits_stage_trains_with_the_frozen_detector_and_collect_follows_it(tmp_path):
    spec = _spec("eits")
    spec["stages"].append({"name": "collect", "type": "collect", "inputs": ["policy"],
                           "params": {"scenes": 1, "steps": 30, "policy": "learned", "width": 48, "height": 48}})
    run_pipeline(spec, tmp_path)
    work = tmp_path / "work"
    row = read_table(work, "policy", "policy_curves").to_pylist()[0]
    assert row["r_d_per_episode"] >= 0 and 0 <= row["r_u_per_episode"] <= 50
    assert (work / "policy" / "detector" / "model.safetensors").exists()
    frames = read_table(work, "collect", "frames").to_pylist()
    assert len(frames) == 31 and {f["action"] for f in frames[:-1]} <= {"move_forward", "turn_left", "turn_right"}
    assert len({(round(f["pose_x"], 2), round(f["pose_y"], 2)) for f in frames}) > 3  # it went somewhere


def test_killed_stage_resumes_from_its_checkpoint_through_the_runner(tmp_path, monkeypatch):
    """A kill mid-training must not empty the stage folder: the next `curator run` goes on."""
    from curator.exploration import train as train_module

    spec = _spec("coverage", env_steps=300)  # 3 updates
    spec["stages"] = [spec["stages"][1] | {"inputs": []}]
    for d in ("whole", "killed"):
        (tmp_path / d).mkdir()
    run_pipeline(copy.deepcopy(spec), tmp_path / "whole")

    original, calls = train_module.ppo_update, []

    def killed_in_update_3(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("killed")
        return original(*args, **kwargs)

    monkeypatch.setattr(train_module, "ppo_update", killed_in_update_3)
    with pytest.raises(RuntimeError, match="killed"):
        run_pipeline(copy.deepcopy(spec), tmp_path / "killed")
    monkeypatch.setattr(train_module, "ppo_update", original)
    [result] = run_pipeline(copy.deepcopy(spec), tmp_path / "killed")
    assert result.status == "resumed"
    whole, killed = (read_table(tmp_path / d / "work", "policy", "policy_curves").to_pylist() for d in ("whole", "killed"))
    assert [r["update"] for r in killed] == [1, 2, 3]
    assert [r["explored_m2"] for r in killed] == [r["explored_m2"] for r in whole]
    a = load_policy(tmp_path / "whole" / "work" / "policy").net.state_dict()
    b = load_policy(tmp_path / "killed" / "work" / "policy").net.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_longer_run_continues_from_a_shorter_one_to_the_same_weights(tmp_path):
    short = {"name": "short", "type": "train_policy", "params": {**TINY, "reward": "coverage", "env_steps": 200}}
    longer = {"name": "longer", "type": "train_policy", "inputs": ["short"], "params": {**TINY, "reward": "coverage", "env_steps": 300}}
    fresh = {"name": "fresh", "type": "train_policy", "params": {**TINY, "reward": "coverage", "env_steps": 300}}
    results = run_pipeline({"seed": 3, "stages": [short, longer, fresh]}, tmp_path)
    assert results[1].summary["continued_from"] == "short"
    work = tmp_path / "work"
    longer_rows, fresh_rows = (read_table(work, s, "policy_curves").to_pylist() for s in ("longer", "fresh"))
    assert [r["update"] for r in longer_rows] == [1, 2, 3]
    assert [r["explored_m2"] for r in longer_rows] == [r["explored_m2"] for r in fresh_rows]
    a, b = load_policy(work / "longer").net.state_dict(), load_policy(work / "fresh").net.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_continuing_with_other_settings_or_a_smaller_budget_is_refused(tmp_path):
    short = {"name": "short", "type": "train_policy", "params": {**TINY, "reward": "coverage", "env_steps": 200}}
    other_lr = {"name": "other", "type": "train_policy", "inputs": ["short"],
                "params": {**TINY, "reward": "coverage", "env_steps": 300, "learning_rate": 1e-4}}
    with pytest.raises(RuntimeError, match=r"cannot continue from 'short'.*ppo.learning_rate differ"):
        run_pipeline({"seed": 3, "stages": [short, other_lr]}, tmp_path)
    smaller = other_lr | {"name": "smaller", "params": {**TINY, "reward": "coverage", "env_steps": 100}}
    (tmp_path / "b").mkdir()
    with pytest.raises(RuntimeError, match="raise env_steps"):
        run_pipeline({"seed": 3, "stages": [short, smaller]}, tmp_path / "b")


def test_continuing_with_another_detector_is_refused(tmp_path):
    other_pretrain = TINY_PRETRAIN | {"name": "pretrain_b", "seed": 4}
    short = {"name": "short", "type": "train_policy", "inputs": ["pretrain"], "params": {**TINY, "reward": "eits", "env_steps": 100}}
    longer = {"name": "longer", "type": "train_policy", "inputs": ["short", "pretrain_b"],
              "params": {**TINY, "reward": "eits", "env_steps": 200}}
    with pytest.raises(RuntimeError, match="cannot continue from 'short'.*trained with detector curator-fcn-"):
        run_pipeline({"seed": 3, "settings": {"image_width": 48, "image_height": 48},
                      "stages": [TINY_PRETRAIN, other_pretrain, short, longer]}, tmp_path)


def test_collect_can_take_the_learned_policys_most_likely_goals(tmp_path, monkeypatch):
    from curator.exploration import collect as collect_module

    made = []
    original = collect_module.LearnedExplorationPolicy.__init__

    def spy(self, *args, **kwargs):
        original(self, *args, **kwargs)
        made.append(self)

    monkeypatch.setattr(collect_module.LearnedExplorationPolicy, "__init__", spy)
    spec = _spec("coverage")
    spec["stages"] = [spec["stages"][1] | {"inputs": []}] + [
        {"name": f"collect_{g}", "type": "collect", "inputs": ["policy"],
         "params": {"scenes": 1, "steps": 30, "policy": "learned", "width": 48, "height": 48, "goals": g}} for g in ("sample", "argmax")
    ]
    run_pipeline(spec, tmp_path)
    assert [p.deterministic for p in made] == [False, True]
    obs = made[1].agent.policy_obs()
    with torch.no_grad():
        logits, _ = made[1].loaded.net(obs["maps"], obs["state"])
    best = logits.argmax(dim=1)
    assert all(torch.equal(made[1].agent.goal_policy(obs), best) for _ in range(3))
    sampled = made[0].loaded.goal_policy(torch.Generator().manual_seed(0))
    assert any(not torch.equal(sampled(obs), best) for _ in range(5))  # near-uniform after 1 update


def test_collect_learned_needs_a_train_policy_input(tmp_path):
    spec = {"stages": [{"name": "collect", "type": "collect", "params": {"scenes": 1, "steps": 5, "policy": "learned"}}]}
    with pytest.raises(RuntimeError, match="train_policy"):
        run_pipeline(spec, tmp_path)


def test_training_resumes_from_its_checkpoint_to_the_same_weights(tmp_path):
    from curator.sim import VectorEnv, scene_ids

    cfg = TrainConfig(
        total_env_steps=300, scenes=tuple(scene_ids("train", 2)), num_envs=2, seed=1, width=48, height=48,
        ppo=PPOConfig(num_steps=2, num_minibatches=2, learning_rate=1e-3), loop=LoopConfig(episode_steps=50),
        reward=RewardConfig(name="coverage"),
    )

    def make_env(ids, seed):
        return VectorEnv(ids, 48, 48, seed, max_steps=50)

    whole = train(cfg, make_env, None, tmp_path / "whole")
    first = train(cfg, make_env, None, tmp_path / "killed", max_updates=1)  # as if killed after update 1
    assert len(first) == 1 and (tmp_path / "killed" / CHECKPOINT_FILE).exists()
    resumed = train(cfg, make_env, None, tmp_path / "killed")
    assert [r["update"] for r in resumed] == [1, 2, 3]
    assert [r["explored_m2"] for r in resumed] == [r["explored_m2"] for r in whole]
    a, b = load_policy(tmp_path / "whole").net.state_dict(), load_policy(tmp_path / "killed").net.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    other = TrainConfig(**{**cfg.__dict__, "seed": 2})
    with pytest.raises(ValueError, match="another training config"):
        train(other, make_env, None, tmp_path / "killed")


def test_eits_terms_are_balanced_by_their_running_means():
    from curator.exploration.rewards import TermBalance, combine

    cfg = RewardConfig(name="eits")
    balance = TermBalance()
    terms = {"r_d": torch.tensor([30.0, 10.0]), "r_u": torch.tensor([1.0, 0.0]), "coverage_m2": torch.tensor([2.0, 2.0]),
             "inconsistency": torch.zeros(2)}
    r = combine(terms, cfg, balance)  # means so far: r_d 20, r_u 0.5
    assert r.tolist() == pytest.approx([30 / 20 + 1 / 0.5, 10 / 20 + 0.0])
    assert combine(terms, RewardConfig(name="eits", balance=False)).tolist() == [31.0, 10.0]
    assert combine(terms, RewardConfig(name="coverage"), balance).tolist() == [2.0, 2.0]  # one term: raw


def test_summary_reports_curve_means_over_the_first_and_last_updates_not_one_update():
    from curator.exploration.train import curve_ends

    rows = [{"r_u_per_episode": float(v)} for v in [1, 2, 3, 4, 100]]
    ends = curve_ends(rows, ("r_u_per_episode",), window=2)
    assert ends == {"r_u_per_episode_first2": 1.5, "r_u_per_episode_last2": 52.0}
    assert curve_ends(rows[:1], ("r_u_per_episode",)) == {"r_u_per_episode_first10": 1.0, "r_u_per_episode_last10": 1.0}
