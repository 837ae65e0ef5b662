# Progressive training (the paper's n = 1, 2, 3, Table III): the exploration policy is trained with
# the EITS reward, collects, and the detector is fine-tuned on the hard frames it found; then the
# policy is trained again with the latest fine-tuned detector (whose uncertainty it now chases),
# collects again, and so on.
#
#   curator run pipelines/progressive.yaml
#
# Round n (n = 1, 2, 3), with D_0 = pretrain and D_n = finetune_n:
#   train_policy_n  PPO on `train` houses, reward eits (r_d + r_u), detector D_{n-1} frozen
#   collect_n       the trained policy walks `train` houses (collect policy: learned)
#   detect_n        D_{n-1}'s instances and class distributions on every frame
#   score_n         3D semantic distribution map per episode, per-frame u (second-max)
#   select_n        frames with u > delta = 0.1, best first, a labeling budget
#   label_n         oracle labels for the selected frames
#   finetune_n      D_{n-1} fine-tuned on them -> D_n
# evaluate          AP50 of D_0 .. D_3 on frames from held-out `test` houses.
#
# Each finetune_n continues from the latest detector (progressive). To fine-tune every round from
# the pre-trained model instead (same label budget per round, as in the paper's comparison at 20k
# images), give finetune_2 / finetune_3 the input `pretrain` in place of finetune_1 / finetune_2.
#
# Budgets are CPU-sized: the paper trains each policy for 500k steps at lr 2.5e-5; here 20k steps
# per round at lr 1e-3 (the paper's rate barely moves the policy in 20k steps; see
# curator/exploration/ppo.py and tests/test_policy_learning.py). Everything else is the paper's PPO.
workdir: runs/progressive
seed: 0
settings: {device: auto, image_width: 160, image_height: 120}

stages:
  - name: pretrain
    type: pretrain
    params: {images: 1500, val_images: 100, epochs: 6}

  # ---------------------------------------------------------------- n = 1
  # (rounds 2 and 3 reuse these params through the YAML anchors &policy, &collect, ...)
  - name: train_policy_1
    type: train_policy
    params: &policy
      reward: eits
      w_d: 1.0
      w_u: 1.0
      delta: 0.1
      env_steps: 20000
      learning_rate: 0.001
      scenes: 16
      num_envs: 4
      width: 128
      height: 128
    inputs: [pretrain]
  - name: collect_1
    type: collect
    params: &collect {scene_set: train, scenes: 4, episodes_per_scene: 2, steps: 150, policy: learned}
    inputs: [train_policy_1]
  - {name: detect_1, type: detect, inputs: [collect_1, pretrain]}
  - {name: score_1, type: score, inputs: [collect_1, detect_1]}
  - name: select_1
    type: select
    params: &select {rules: [u], u_threshold: 0.1, budget: 150, min_frame_gap: 2}
    inputs: [score_1]
  - name: label_1
    type: label
    params: &label {source: simulator, min_area: 25}
    inputs: [collect_1, select_1]
  - name: finetune_1
    type: finetune
    params: &finetune {epochs: 30, batch_size: 16, lr: 0.001, holdout_fraction: 0.0}
    inputs: [pretrain, collect_1, label_1]

  # ---------------------------------------------------------------- n = 2
  - {name: train_policy_2, type: train_policy, params: *policy, inputs: [finetune_1]}
  - {name: collect_2, type: collect, params: *collect, inputs: [train_policy_2]}
  - {name: detect_2, type: detect, inputs: [collect_2, finetune_1]}
  - {name: score_2, type: score, inputs: [collect_2, detect_2]}
  - {name: select_2, type: select, params: *select, inputs: [score_2]}
  - {name: label_2, type: label, params: *label, inputs: [collect_2, select_2]}
  - {name: finetune_2, type: finetune, params: *finetune, inputs: [finetune_1, collect_2, label_2]}

  # ---------------------------------------------------------------- n = 3
  - {name: train_policy_3, type: train_policy, params: *policy, inputs: [finetune_2]}
  - {name: collect_3, type: collect, params: *collect, inputs: [train_policy_3]}
  - {name: detect_3, type: detect, inputs: [collect_3, finetune_2]}
  - {name: score_3, type: score, inputs: [collect_3, detect_3]}
  - {name: select_3, type: select, params: *select, inputs: [score_3]}
  - {name: label_3, type: label, params: *label, inputs: [collect_3, select_3]}
  - {name: finetune_3, type: finetune, params: *finetune, inputs: [finetune_2, collect_3, label_3]}

  # ---------------------------------------------------------------- evaluation
  - name: collect_test
    type: collect
    params: {scene_set: test, scenes: 3, episodes_per_scene: 2, steps: 100, policy: random_goal}

  - name: label_test
    type: label
    params: {source: simulator, min_area: 25, sample_frames: 200}
    inputs: [collect_test]

  - name: evaluate
    type: evaluate
    params:
      names: {pretrain: Pre-trained, finetune_1: EITS n=1, finetune_2: EITS n=2, finetune_3: EITS n=3}
    inputs: [pretrain, finetune_1, finetune_2, finetune_3, collect_test, label_test]
