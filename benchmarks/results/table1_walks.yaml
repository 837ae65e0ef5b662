# Table I's walks (pipelines/table1.yaml, workdir runs/selection) compared the way the held-out exploration report
# compares them: per seed 4 `train` houses x 2 episodes x 150 steps, each policy from the same start poses as Random.
# Its walk stages are table1.yaml's, so after that file ran only the compare stage runs.
workdir: runs/selection
seed: 0
settings:
  device: auto
  precision: fp32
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
- name: t1_random_s0
  type: collect
  params:
    scene_set: train
    scenes: 4
    episodes_per_scene: 2
    steps: 150
    first_scene: 0
    policy: learned
  inputs:
  - policy_random
  seed: 0
- name: t1_random_s0_detect
  type: detect
  inputs:
  - t1_random_s0
  - pretrain
  seed: 0
- name: t1_random_s0_score
  type: score
  inputs:
  - t1_random_s0
  - t1_random_s0_detect
  seed: 0
- name: t1_coverage_s0
  type: collect
  params:
    scene_set: train
    scenes: 4
    episodes_per_scene: 2
    steps: 150
    first_scene: 0
    policy: coverage
  seed: 0
- name: t1_coverage_s0_detect
  type: detect
  inputs:
  - t1_coverage_s0
  - pretrain
  seed: 0
- name: t1_coverage_s0_score
  type: score
  inputs:
  - t1_coverage_s0
  - t1_coverage_s0_detect
  seed: 0
- name: t1_semantic_curiosity_s0
  type: collect
  params:
    scene_set: train
    scenes: 4
    episodes_per_scene: 2
    steps: 150
    first_scene: 0
    policy: semantic_curiosity
  seed: 0
- name: t1_semantic_curiosity_s0_detect
  type: detect
  inputs:
  - t1_semantic_curiosity_s0
  - pretrain
  seed: 0
- name: t1_semantic_curiosity_s0_score
  type: score
  inputs:
  - t1_semantic_curiosity_s0
  - t1_semantic_curiosity_s0_detect
  seed: 0
- name: t1_eits_s0
  type: collect
  params:
    scene_set: train
    scenes: 4
    episodes_per_scene: 2
    steps: 150
    first_scene: 0
    policy: eits
  seed: 0
- name: t1_eits_s0_detect
  type: detect
  inputs:
  - t1_eits_s0
  - pretrain
  seed: 0
- name: t1_eits_s0_score
  type: score
  inputs:
  - t1_eits_s0
  - t1_eits_s0_detect
  seed: 0
- name: t1_random_s1
  type: collect
  params:
    scene_set: train
    scenes: 4
    episodes_per_scene: 2
    steps: 150
    first_scene: 4
    policy: learned
  inputs:
  - policy_random
  seed: 1
- name: t1_random_s1_detect
  type: detect
  inputs:
  - t1_random_s1
  - pretrain
  seed: 1
- name: t1_random_s1_score
  type: score
  inputs:
  - t1_random_s1
  - t1_random_s1_detect
  seed: 1
- name: t1_coverage_s1
  type: collect
  params:
    scene_set: train
    scenes: 4
    episodes_per_scene: 2
    steps: 150
    first_scene: 4
    policy: coverage
  seed: 1
- name: t1_coverage_s1_detect
  type: detect
  inputs:
  - t1_coverage_s1
  - pretrain
  seed: 1
- name: t1_coverage_s1_score
  type: score
  inputs:
  - t1_coverage_s1
  - t1_coverage_s1_detect
  seed: 1
- name: t1_semantic_curiosity_s1
  type: collect
  params:
    scene_set: train
    scenes: 4
    episodes_per_scene: 2
    steps: 150
    first_scene: 4
    policy: semantic_curiosity
  seed: 1
- name: t1_semantic_curiosity_s1_detect
  type: detect
  inputs:
  - t1_semantic_curiosity_s1
  - pretrain
  seed: 1
- name: t1_semantic_curiosity_s1_score
  type: score
  inputs:
  - t1_semantic_curiosity_s1
  - t1_semantic_curiosity_s1_detect
  seed: 1
- name: t1_eits_s1
  type: collect
  params:
    scene_set: train
    scenes: 4
    episodes_per_scene: 2
    steps: 150
    first_scene: 4
    policy: eits
  seed: 1
- name: t1_eits_s1_detect
  type: detect
  inputs:
  - t1_eits_s1
  - pretrain
  seed: 1
- name: t1_eits_s1_score
  type: score
  inputs:
  - t1_eits_s1
  - t1_eits_s1_detect
  seed: 1
- name: t1_random_s2
  type: collect
  params:
    scene_set: train
    scenes: 4
    episodes_per_scene: 2
    steps: 150
    first_scene: 8
    policy: learned
  inputs:
  - policy_random
  seed: 2
- name: t1_random_s2_detect
  type: detect
  inputs:
  - t1_random_s2
  - pretrain
  seed: 2
- name: t1_random_s2_score
  type: score
  inputs:
  - t1_random_s2
  - t1_random_s2_detect
  seed: 2
- name: t1_coverage_s2
  type: collect
  params:
    scene_set: train
    scenes: 4
    episodes_per_scene: 2
    steps: 150
    first_scene: 8
    policy: coverage
  seed: 2
- name: t1_coverage_s2_detect
  type: detect
  inputs:
  - t1_coverage_s2
  - pretrain
  seed: 2
- name: t1_coverage_s2_score
  type: score
  inputs:
  - t1_coverage_s2
  - t1_coverage_s2_detect
  seed: 2
- name: t1_semantic_curiosity_s2
  type: collect
  params:
    scene_set: train
    scenes: 4
    episodes_per_scene: 2
    steps: 150
    first_scene: 8
    policy: semantic_curiosity
  seed: 2
- name: t1_semantic_curiosity_s2_detect
  type: detect
  inputs:
  - t1_semantic_curiosity_s2
  - pretrain
  seed: 2
- name: t1_semantic_curiosity_s2_score
  type: score
  inputs:
  - t1_semantic_curiosity_s2
  - t1_semantic_curiosity_s2_detect
  seed: 2
- name: t1_eits_s2
  type: collect
  params:
    scene_set: train
    scenes: 4
    episodes_per_scene: 2
    steps: 150
    first_scene: 8
    policy: eits
  seed: 2
- name: t1_eits_s2_detect
  type: detect
  inputs:
  - t1_eits_s2
  - pretrain
  seed: 2
- name: t1_eits_s2_score
  type: score
  inputs:
  - t1_eits_s2
  - t1_eits_s2_detect
  seed: 2
- name: compare_t1_walks
  type: compare_exploration
  params:
    title: How the shipped policies walked Table I's train houses
    policies:
      Random:
      - t1_random_s0_score
      - t1_random_s1_score
      - t1_random_s2_score
      Coverage (shipped):
      - t1_coverage_s0_score
      - t1_coverage_s1_score
      - t1_coverage_s2_score
      Semantic Curiosity (shipped):
      - t1_semantic_curiosity_s0_score
      - t1_semantic_curiosity_s1_score
      - t1_semantic_curiosity_s2_score
      EITS (shipped):
      - t1_eits_s0_score
      - t1_eits_s1_score
      - t1_eits_s2_score
    thresholds:
    - 0.1
    - 0.2
    - 0.3
    reference: Random
    collects:
      t1_random_s0_score: t1_random_s0
      t1_random_s1_score: t1_random_s1
      t1_random_s2_score: t1_random_s2
      t1_coverage_s0_score: t1_coverage_s0
      t1_coverage_s1_score: t1_coverage_s1
      t1_coverage_s2_score: t1_coverage_s2
      t1_semantic_curiosity_s0_score: t1_semantic_curiosity_s0
      t1_semantic_curiosity_s1_score: t1_semantic_curiosity_s1
      t1_semantic_curiosity_s2_score: t1_semantic_curiosity_s2
      t1_eits_s0_score: t1_eits_s0
      t1_eits_s1_score: t1_eits_s1
      t1_eits_s2_score: t1_eits_s2
    publish_dir: benchmarks/results
    files_prefix: table1_walks_
  inputs:
  - t1_random_s0_score
  - t1_random_s1_score
  - t1_random_s2_score
  - t1_coverage_s0_score
  - t1_coverage_s1_score
  - t1_coverage_s2_score
  - t1_semantic_curiosity_s0_score
  - t1_semantic_curiosity_s1_score
  - t1_semantic_curiosity_s2_score
  - t1_eits_s0_score
  - t1_eits_s1_score
  - t1_eits_s2_score
  - t1_random_s0
  - t1_random_s1
  - t1_random_s2
  - t1_coverage_s0
  - t1_coverage_s1
  - t1_coverage_s2
  - t1_semantic_curiosity_s0
  - t1_semantic_curiosity_s1
  - t1_semantic_curiosity_s2
  - t1_eits_s0
  - t1_eits_s1
  - t1_eits_s2
