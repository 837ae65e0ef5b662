# The demo's loop twice, from the same houses, start poses, budget and evaluation set: once with
# the demo's random-goal walks, once with the shipped EITS policy (curator/exploration/shipped/eits),
# and one evaluation that pairs the two fine-tunes. It decides which walker the demo uses.
# Shares runs/demo with pipelines/demo.yaml, so the demo's own stages are reused when cached.
#
#   curator run pipelines/demo_walkers.yaml
#
# About 12 minutes on two CPU cores (two fine-tunes of about 3.5 min, the EITS walks run the detector).
workdir: runs/demo
seed: 0
settings: {device: auto, image_width: 160, image_height: 120}
stages:
  - name: pretrain
    type: pretrain

  # the demo's branch, as in pipelines/demo.yaml
  - name: collect
    type: collect
    params: {scene_set: train, scenes: 4, episodes_per_scene: 2, steps: 150, policy: random_goal}
  - name: detect
    type: detect
    inputs: [collect, pretrain]
  - name: score
    type: score
    inputs: [collect, detect]
  - name: select
    type: select
    params: {rules: [u], u_threshold: 0.1, spread: true, budget: 150, min_frame_gap: 2}
    inputs: [score]
  - name: label
    type: label
    params: {source: simulator, min_area: 25}
    inputs: [collect, select]
  - name: propagate
    type: propagate
    inputs: [collect, label]
  - name: finetune
    type: finetune
    params: {epochs: 10, batch_size: 16, lr: 0.0001, stack: true}
    inputs: [pretrain, collect, label, propagate]

  # the same with the shipped EITS policy walking
  - name: collect_eits
    type: collect
    params: {scene_set: train, scenes: 4, episodes_per_scene: 2, steps: 150, policy: eits}
  - name: detect_eits
    type: detect
    inputs: [collect_eits, pretrain]
  - name: score_eits
    type: score
    inputs: [collect_eits, detect_eits]
  - name: select_eits
    type: select
    params: {rules: [u], u_threshold: 0.1, spread: true, budget: 150, min_frame_gap: 2}
    inputs: [score_eits]
  - name: label_eits
    type: label
    params: {source: simulator, min_area: 25}
    inputs: [collect_eits, select_eits]
  - name: propagate_eits
    type: propagate
    inputs: [collect_eits, label_eits]
  - name: finetune_eits
    type: finetune
    params: {epochs: 10, batch_size: 16, lr: 0.0001, stack: true}
    inputs: [pretrain, collect_eits, label_eits, propagate_eits]

  # the demo's evaluation set; both fine-tunes paired on it
  - name: collect_test
    type: collect
    params: {scene_set: test, scenes: 20, episodes_per_scene: 2, steps: 150, policy: random_goal}
  - name: label_test
    type: label
    params: {source: simulator, min_area: 25, sample_frames: 1000, min_instances_per_class: 60}
    inputs: [collect_test]
  - name: evaluate_walkers
    type: evaluate
    params:
      names: {pretrain: Pre-trained, finetune: Random-goal walks (the demo), finetune_eits: Shipped EITS walks}
      reference: finetune
    inputs: [pretrain, finetune, finetune_eits, collect_test, label_test]
