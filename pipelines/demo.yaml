# The main job: the EITS labeling loop on the built-in simulator, on a CPU.
#
#   curator run pipelines/demo.yaml
#
# pretrain      the built-in RGB-D detector pre-trained on simulator "catalog" images (the paper's COCO stand-in):
#               these are the shipped model's params, so the stage copies it instead of training for 10 minutes
# collect       random-goal walks through `train` houses: a long-term goal at random every 25 steps, Fast Marching
#               between. The shipped EITS policy (policy: eits) finds more uncertain frames, but its walks' fine-tune
#               scored -0.39 +- 0.95 AP50 bbox against these (pipelines/demo_walkers.yaml), so the demo keeps them
# detect        the pre-trained detector's instances and class distributions on every frame
# score         3D semantic distribution map per episode; per-frame uncertainty u (second-max)
# select        frames with u > delta (0.1, as in the paper) spread over places (one view per uncertain object first),
#               a labeling budget: the best rule of pipelines/selection.yaml (+0.99 +- 0.22 AP50 over random frames, 5 seeds)
# label         oracle labels for the selected frames from the simulator's ground truth
# export        the same frames as a COCO folder (+ the detector's pre-annotations) for annotators
# finetune      the pre-trained detector on the labeled frames + as many replayed catalog images (fixed learning rate)
# collect_test / label_test   the evaluation set: 1,000 frames of 20 `test` houses (never seen in training) with at
#               least 60 objects of every class, fixed by the seed, shared by every method
# evaluate      AP50 bbox and segm per category, pre-trained vs fine-tuned (the paper's Table I), each mean with its
#               95 % bootstrap interval over episodes, and the paired difference fine-tuned - pre-trained with its own
#
# A second run with nothing changed is all cached; change a param (-s select.budget=60) and only
# the stages downstream of it rerun.
workdir: runs/demo
seed: 0
settings: {device: auto, image_width: 160, image_height: 120}
stages:
  - name: pretrain
    type: pretrain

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

  - name: export
    type: export
    inputs: [collect, label, detect]

  - name: finetune
    type: finetune
    # all 40 epochs at lr 1e-4, no held-out early stopping (see curator.detectors.builtin.finetune); the labeled frames
    # mixed with as many catalog images (replay 0.5, the default).
    params: {epochs: 40, batch_size: 16, lr: 0.0001}
    inputs: [pretrain, collect, label]

  - name: collect_test
    type: collect
    params: {scene_set: test, scenes: 20, episodes_per_scene: 2, steps: 150, policy: random_goal}

  - name: label_test
    type: label
    params: {source: simulator, min_area: 25, sample_frames: 1000, min_instances_per_class: 60}
    inputs: [collect_test]

  - name: evaluate
    type: evaluate
    params:
      names: {pretrain: Pre-trained, finetune: Fine-tuned (u > 0.1 spread)}
      reference: pretrain
    inputs: [pretrain, finetune, collect_test, label_test]
