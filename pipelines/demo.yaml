# The main job: the EITS labeling loop on the built-in simulator, on a CPU.
#
#   curator run pipelines/demo.yaml
#
# pretrain      the built-in RGB-D detector pre-trained on simulator "catalog" images (the paper's COCO stand-in):
#               these are the shipped model's params, so the stage copies it instead of training for 10 minutes
# collect       random-goal walks through `train` houses: a long-term goal at random every 25 steps, Fast Marching
#               between. The shipped EITS policy (policy: eits) finds more uncertain frames, but its walks' fine-tune
#               (spread, without propagation) scored -0.39 +- 0.95 AP50 bbox against these (pipelines/demo_walkers.yaml),
#               so the demo keeps them
# detect        the pre-trained detector's instances and class distributions on every frame
# score         3D semantic distribution map per episode; per-frame uncertainty u (second-max)
# select        frames with u > delta (0.1, as in the paper) spread over places (one view per uncertain object first),
#               a labeling budget: the best rule of pipelines/selection.yaml (+0.99 +- 0.22 AP50 over random frames, 5 seeds)
# label         oracle labels for the selected frames from the simulator's ground truth (the 150 human labels)
# propagate     each labeled object spread through the episode's 3D map to every other frame that sees it
#               (about 560 more frames, precision 0.90 and recall 0.76 against the ground truth)
# export        a COCO folder for annotators: the labeled frames with their labels, and the propagated frames with
#               the propagated masks as pre-annotations (to check, not to draw)
# finetune      the pre-trained detector on the human and propagated labels (stack: a person's label stands where
#               both exist) + as many replayed catalog images, 10 epochs at a fixed learning rate. Map labels of
#               unlabeled objects (pseudo_label) are left out: on these walks they reach precision 0.61 at recall 0.17
#               against the ground truth, under the 0.8 that pipelines/stacked.yaml asks of them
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

  - name: propagate
    type: propagate
    inputs: [collect, label]

  - name: export
    type: export
    inputs: [collect, label, propagate]

  - name: finetune
    type: finetune
    # 10 epochs of about 710 labeled frames (880 steps) at lr 1e-4, no held-out early stopping (see
    # curator.detectors.builtin.finetune); the labeled frames mixed with as many catalog images (replay 0.5, the
    # default). The default length for 710 frames (27 epochs) takes 3 times as long; 10 keeps the demo near 5 minutes.
    params: {epochs: 10, batch_size: 16, lr: 0.0001, stack: true}
    inputs: [pretrain, collect, label, propagate]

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
      names: {pretrain: Pre-trained, finetune: Fine-tuned (+ propagation)}
      reference: pretrain
    inputs: [pretrain, finetune, collect_test, label_test]
