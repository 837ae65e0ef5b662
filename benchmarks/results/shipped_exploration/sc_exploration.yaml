# pipelines/shipped_exploration.yaml built with policies=('semantic_curiosity',), without the random-goal
# walker: Random and Semantic Curiosity only, published as benchmarks/results/shipped_exploration/sc_exploration.*
# (it ran publishing to benchmarks/results with files_prefix shipped_sc_; only those two params have changed since).
# Its walk stages equal the full file's, so a full run reuses them.
workdir: runs/shipped_exploration
seed: 0
settings:
  device: auto
  image_width: 160
  image_height: 120
stages:
- name: pretrain
  type: pretrain
- name: policy_random
  type: train_policy
  params:
    learning_rate: 0.001
    gamma: 0.5
    scenes: 8
    num_envs: 8
    width: 128
    height: 128
    episode_steps: 250
    goal_grid: 7
    reward: random
    env_steps: 1
- name: collect_random_s0
  type: collect
  params:
    scene_set: test
    scenes: 12
    episodes_per_scene: 4
    steps: 150
    policy: learned
  inputs: &id001
  - policy_random
  seed: 0
- name: detect_random_s0
  type: detect
  inputs:
  - collect_random_s0
  - pretrain
  seed: 0
- name: score_random_s0
  type: score
  params:
    u_threshold: 0.1
  inputs:
  - collect_random_s0
  - detect_random_s0
  seed: 0
- name: collect_semantic_curiosity_s0
  type: collect
  params:
    scene_set: test
    scenes: 12
    episodes_per_scene: 4
    steps: 150
    policy: semantic_curiosity
  seed: 0
- name: detect_semantic_curiosity_s0
  type: detect
  inputs:
  - collect_semantic_curiosity_s0
  - pretrain
  seed: 0
- name: score_semantic_curiosity_s0
  type: score
  params:
    u_threshold: 0.1
  inputs:
  - collect_semantic_curiosity_s0
  - detect_semantic_curiosity_s0
  seed: 0
- name: collect_random_s1
  type: collect
  params:
    scene_set: test
    scenes: 12
    episodes_per_scene: 4
    steps: 150
    policy: learned
  inputs: *id001
  seed: 1
- name: detect_random_s1
  type: detect
  inputs:
  - collect_random_s1
  - pretrain
  seed: 1
- name: score_random_s1
  type: score
  params:
    u_threshold: 0.1
  inputs:
  - collect_random_s1
  - detect_random_s1
  seed: 1
- name: collect_semantic_curiosity_s1
  type: collect
  params:
    scene_set: test
    scenes: 12
    episodes_per_scene: 4
    steps: 150
    policy: semantic_curiosity
  seed: 1
- name: detect_semantic_curiosity_s1
  type: detect
  inputs:
  - collect_semantic_curiosity_s1
  - pretrain
  seed: 1
- name: score_semantic_curiosity_s1
  type: score
  params:
    u_threshold: 0.1
  inputs:
  - collect_semantic_curiosity_s1
  - detect_semantic_curiosity_s1
  seed: 1
- name: collect_random_s2
  type: collect
  params:
    scene_set: test
    scenes: 12
    episodes_per_scene: 4
    steps: 150
    policy: learned
  inputs: *id001
  seed: 2
- name: detect_random_s2
  type: detect
  inputs:
  - collect_random_s2
  - pretrain
  seed: 2
- name: score_random_s2
  type: score
  params:
    u_threshold: 0.1
  inputs:
  - collect_random_s2
  - detect_random_s2
  seed: 2
- name: collect_semantic_curiosity_s2
  type: collect
  params:
    scene_set: test
    scenes: 12
    episodes_per_scene: 4
    steps: 150
    policy: semantic_curiosity
  seed: 2
- name: detect_semantic_curiosity_s2
  type: detect
  inputs:
  - collect_semantic_curiosity_s2
  - pretrain
  seed: 2
- name: score_semantic_curiosity_s2
  type: score
  params:
    u_threshold: 0.1
  inputs:
  - collect_semantic_curiosity_s2
  - detect_semantic_curiosity_s2
  seed: 2
- name: compare_sc
  type: compare_exploration
  params:
    title: How the shipped Semantic Curiosity policy walks held-out houses
    policies:
      Random:
      - score_random_s0
      - score_random_s1
      - score_random_s2
      Semantic Curiosity (shipped):
      - score_semantic_curiosity_s0
      - score_semantic_curiosity_s1
      - score_semantic_curiosity_s2
    thresholds:
    - 0.1
    - 0.2
    - 0.3
    reference: Random
    collects:
      score_random_s0: collect_random_s0
      score_semantic_curiosity_s0: collect_semantic_curiosity_s0
      score_random_s1: collect_random_s1
      score_semantic_curiosity_s1: collect_semantic_curiosity_s1
      score_random_s2: collect_random_s2
      score_semantic_curiosity_s2: collect_semantic_curiosity_s2
    publish_dir: benchmarks/results/shipped_exploration
    files_prefix: sc_
  inputs:
  - score_random_s0
  - score_random_s1
  - score_random_s2
  - score_semantic_curiosity_s0
  - score_semantic_curiosity_s1
  - score_semantic_curiosity_s2
  - collect_random_s0
  - collect_semantic_curiosity_s0
  - collect_random_s1
  - collect_semantic_curiosity_s1
  - collect_random_s2
  - collect_semantic_curiosity_s2
