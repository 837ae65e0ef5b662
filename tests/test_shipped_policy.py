"""Shipped exploration policies: export from a train_policy stage, the card, loading by name in
collect and as the start of train_policy, and the errors for a damaged or mismatched policy."""

from __future__ import annotations

import json
import os
import shutil

import pytest
import torch

from curator.exploration.shipped import (
    CARD_FILE, MAX_POLICY_BYTES, SHIPPED_DIR, SHIPPED_NAMES, WEIGHTS_FILE, PolicyMismatchError, available, export, load_shipped,
)
from curator.exploration.train import PolicyLoadError, load_policy
from support.pipelines import read_table, run_pipeline

TINY = {"env_steps": 200, "num_envs": 2, "width": 48, "height": 48, "episode_steps": 50, "num_steps": 2, "num_minibatches": 2,
        "scenes": 2, "learning_rate": 1e-3}
TINY_PRETRAIN = {"name": "pretrain", "type": "pretrain", "params": {"images": 8, "val_images": 0, "epochs": 1, "batch_size": 8}}

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny coverage and a tiny EITS train_policy stage (2 PPO updates each)."""
    import torch as _torch

    threads = _torch.get_num_threads()
    _torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("trained")
    run_pipeline({"seed": 3, "settings": {"image_width": 48, "image_height": 48}, "stages": [
        TINY_PRETRAIN,
        {"name": "policy_coverage", "type": "train_policy", "params": {**TINY, "reward": "coverage"}},
        {"name": "policy_eits", "type": "train_policy", "inputs": ["pretrain"], "params": {**TINY, "reward": "eits"}},
    ]}, tmp)
    _torch.set_num_threads(threads)
    return tmp / "work"


@pytest.fixture
def shipped(trained, tmp_path, monkeypatch):
    """Both tiny policies exported into a policy folder that curator reads instead of the package's."""
    dest = tmp_path / "policies"
    monkeypatch.setenv("CURATOR_POLICY_DIR", str(dest))
    for name in ("coverage", "eits"):
        export(trained / f"policy_{name}", name)
    return dest


def test_export_writes_weights_and_a_card_that_load_back_to_the_same_network(trained, shipped):
    card = json.loads((shipped / "coverage" / CARD_FILE).read_text())
    assert card["reward"]["name"] == "coverage" and card["env_steps"] == 200 and card["updates"] == 2 and card["seed"] == 3
    assert card["categories"] == ["chair", "couch", "potted_plant", "bed", "toilet", "tv"]
    assert card["map"]["goal_grid"] == 15 and card["map"]["voxel_m"] > 0
    assert [row["update"] for row in card["training_curve"]] == [1, 2]
    [run] = card["training"]["runs"]  # trained in one run, from update 0
    assert run["first_update"] == 0 and run["commit"] and not card["training"]["resumed"]
    assert card["bytes"] == (shipped / "coverage" / WEIGHTS_FILE).stat().st_size <= MAX_POLICY_BYTES
    eits = json.loads((shipped / "eits" / CARD_FILE).read_text())
    assert eits["detector"]["model_id"].startswith("curator-fcn-") and len(eits["detector"]["sha256"]) == 64
    assert available() == ["coverage", "eits"]
    loaded, original = load_shipped("coverage"), load_policy(trained / "policy_coverage")
    a, b = loaded.net.state_dict(), original.net.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert loaded.network == original.network and loaded.loop == original.loop and loaded.reward == original.reward


def test_a_damaged_file_a_foreign_class_set_or_an_absent_name_is_refused(shipped):
    weights = shipped / "coverage" / WEIGHTS_FILE
    weights.write_bytes(weights.read_bytes()[:-8] + b"\0" * 8)
    with pytest.raises(PolicyLoadError, match=r"SHA-256 .* does not match its card's"):
        load_shipped("coverage")
    card_path = shipped / "eits" / CARD_FILE
    card = json.loads(card_path.read_text())
    card["categories"] = ["chair", "couch", "bed"]
    card_path.write_text(json.dumps(card))
    with pytest.raises(PolicyMismatchError, match=r"trained for classes \['chair', 'couch', 'bed'\]; this curator's are \['chair'"):
        load_shipped("eits")
    with pytest.raises(PolicyLoadError, match=r"no shipped policy 'semantic_curiosity' .*present: coverage, eits"):
        load_shipped("semantic_curiosity")


def test_an_unfinished_run_is_not_exported(tmp_path):
    spec = {"seed": 3, "stages": [{"name": "policy", "type": "train_policy", "params": {**TINY, "reward": "coverage", "env_steps": 100}}]}
    run_pipeline(spec, tmp_path)
    stage = tmp_path / "work" / "policy"
    saved = torch.load(stage / "checkpoint.pt", weights_only=True)
    saved["config"]["total_env_steps"] = 400  # as if the run had been killed halfway through a 400-step budget
    torch.save(saved, stage / "checkpoint.pt")
    with pytest.raises(PolicyLoadError, match="1 of 4 PPO updates done; finish the run first"):
        export(stage, "coverage", tmp_path / "out")
    assert not (tmp_path / "out" / "coverage" / CARD_FILE).exists()


def test_collect_walks_with_a_shipped_policy_by_name(shipped, tmp_path):
    stages = [{"name": f"collect_{name}", "type": "collect",
               "params": {"scenes": 1, "steps": 30, "policy": name, "width": 48, "height": 48}} for name in ("coverage", "eits")]
    results = run_pipeline({"seed": 1, "stages": stages}, tmp_path)
    work = tmp_path / "work"
    frames = read_table(work, "collect_coverage", "frames").to_pylist()
    assert len(frames) == 31 and len({(round(f["pose_x"], 2), round(f["pose_y"], 2)) for f in frames}) > 3
    assert "warning" not in results[0].summary  # coverage reads no detector
    # the tiny EITS policy was trained with the tiny detector, not the bundled one collect runs
    assert "was trained with detector" in results[1].summary["warning"]
    assert read_table(work, "collect_eits", "frames").num_rows == 31


def test_collect_refuses_a_damaged_shipped_policy_before_any_episode(shipped, tmp_path):
    (shipped / "coverage" / WEIGHTS_FILE).write_bytes(b"not weights")
    stage = {"name": "collect", "type": "collect", "params": {"scenes": 1, "steps": 5, "policy": "coverage", "width": 48, "height": 48}}
    with pytest.raises(RuntimeError, match=r"stage 'collect' params.policy 'coverage': .*SHA-256"):
        run_pipeline({"seed": 1, "stages": [stage]}, tmp_path)
    assert not (tmp_path / "work" / "collect" / "frames").exists()


def test_train_policy_starts_from_a_shipped_policy_and_refuses_one_of_another_map(shipped, tmp_path):
    from curator.exploration.train import CHECKPOINT_FILE

    start = {"name": "start", "type": "train_policy", "params": {**TINY, "reward": "coverage", "init_policy": "coverage"}}
    [result] = run_pipeline({"seed": 5, "stages": [start]}, tmp_path)
    assert result.summary["init_policy"] == "coverage"
    fresh = {"name": "fresh", "type": "train_policy", "params": {**TINY, "reward": "coverage"}}
    (tmp_path / "b").mkdir()
    run_pipeline({"seed": 5, "stages": [fresh]}, tmp_path / "b")
    started, scratch = (torch.load(d / CHECKPOINT_FILE, weights_only=True)["net"]
                        for d in (tmp_path / "work" / "start", tmp_path / "b" / "work" / "fresh"))
    assert any(not torch.equal(started[k], scratch[k]) for k in started)  # the start is not seed 5's random network

    other_grid = {"name": "other", "type": "train_policy", "params": {**TINY, "reward": "coverage", "init_policy": "coverage",
                                                                        "goal_grid": 5}}
    (tmp_path / "c").mkdir()
    with pytest.raises(RuntimeError, match=r"params.init_policy: shipped policy 'coverage' does not fit this run "
                                           r"\(network.map_size: policy 60, this run 20; network.goal_grid: policy 15, this run 5\)"):
        run_pipeline({"seed": 5, "stages": [other_grid]}, tmp_path / "c")


def test_train_with_init_weights_and_no_update_saves_those_weights(shipped, tmp_path):
    from curator.exploration.train import train

    loaded = load_shipped("coverage")
    cfg_dir = tmp_path / "run"
    from curator.exploration.train import train_config
    from curator.stages.train_policy import TrainPolicyParams

    params = TrainPolicyParams(**TINY, reward="coverage")
    cfg = train_config(params, 3, params.width or 48, params.height or 48)
    train(cfg, lambda ids, seed: _NoEnv(), None, cfg_dir, max_updates=0, init_weights=loaded.net.state_dict())
    saved = load_policy(cfg_dir).net.state_dict()
    assert all(torch.equal(saved[k], v) for k, v in loaded.net.state_dict().items())


class _NoEnv:
    """train() builds its env before the first update; with max_updates=0 it never steps it."""

    scene_ids: list[str] = []


@pytest.mark.parametrize("name", SHIPPED_NAMES)
def test_each_policy_in_the_package_loads_and_matches_its_card(name, monkeypatch):
    monkeypatch.delenv("CURATOR_POLICY_DIR", raising=False)
    assert (SHIPPED_DIR / name / CARD_FILE).is_file(), f"shipped policy {name!r} is missing from {SHIPPED_DIR}"
    assert (SHIPPED_DIR / name / WEIGHTS_FILE).is_file(), f"shipped policy {name!r} has a card but no weights"
    card = json.loads((SHIPPED_DIR / name / CARD_FILE).read_text())
    assert card["env_steps"] >= 300_000 and card["reward"]["name"] == name
    assert card["bytes"] <= MAX_POLICY_BYTES
    load_shipped(name)


def test_shipping_copies_a_workdirs_policies_with_the_module_command(trained, tmp_path, capsys):
    from curator.exploration.shipped import main

    work = tmp_path / "work"
    shutil.copytree(trained / "policy_coverage", work / "policy_coverage")
    env_before = os.environ.get("CURATOR_POLICY_DIR")
    main([str(work), "--dest", str(tmp_path / "out"), "--report", str(tmp_path / "policies.md")])
    assert os.environ.get("CURATOR_POLICY_DIR") == env_before  # --dest is read, not set for the rest of the process
    out = capsys.readouterr().out
    table = (tmp_path / "policies.md").read_text()
    assert "| coverage | coverage | 200 | 2 | 0 @ " in table and "config hash `-`" in table
    assert "wrote" in out and "coverage" in out and "skip eits" in out and "skip semantic_curiosity" in out
    assert (tmp_path / "out" / "coverage" / CARD_FILE).is_file()
