# The main job: the whole EITS loop on the built-in simulator, on a CPU.
#
#   curator run pipelines/demo.yaml
#
# pretrain      the built-in RGB-D detector pre-trained on simulator "catalog" images (the paper's COCO stand-in):
#               these are the shipped model's params, so the stage copies it instead of training for 10 minutes
# train_policy  a short PPO run of the EITS exploration policy (reward r_d + r_u from that detector's 3D semantic map)
# collect       the agent explores `train` houses with that policy (long-term goals every 25 steps, Fast Marching between)
# detect     the pre-trained detector's instances and class distributions on every frame
# score      3D semantic distribution map per episode; per-frame uncertainty u (second-max)
# select     frames with u > delta (0.1, as in the paper), best first, a labeling budget
# label      oracle labels for the selected frames from the simulator's ground truth
# export     the same frames as a COCO folder (+ the detector's pre-annotations) for annotators
# finetune   the pre-trained detector on the labeled frames + as many replayed catalog images (fixed learning rate)
# collect_test / label_test   the evaluation set: frames sampled at random across episodes in
#            `test` houses (never seen in training), fixed by the seed, shared by every method
# evaluate   AP50 bbox and segm per category, pre-trained vs fine-tuned (the paper's Table I)
#
# A second run with nothing changed is all cached; change a param (-s select.budget=60) and only
# the stages downstream of it rerun.
workdir: runs/demo
seed: 0
settings: {device: auto, image_width: 160, image_height: 120}
stages:
  - name: pretrain
    type: pretrain

  - name: train_policy
    type: train_policy
    # 4,000 env steps (2 PPO updates of 4 envs): enough to run the stage, far too few to differ from random goals
    # (pipelines/exploration.yaml trains to 300k)
    params: {reward: eits, env_steps: 4000, scenes: 4, num_envs: 4, episode_steps: 250, learning_rate: 0.001}
    inputs: [pretrain]

  - name: collect
    type: collect
    params: {scene_set: train, scenes: 4, episodes_per_scene: 2, steps: 150, policy: learned}
    inputs: [train_policy]

  - name: detect
    type: detect
    inputs: [collect, pretrain]

  - name: score
    type: score
    inputs: [collect, detect]

  - name: select
    type: select
    params: {rules: [u], u_threshold: 0.1, budget: 150, min_frame_gap: 2}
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
    # all 40 epochs at lr 1e-4, no held-out early stopping (see curator.training.finetune); the labeled frames
    # mixed with as many catalog images (replay 0.5, the default).
    params: {epochs: 40, batch_size: 16, lr: 0.0001}
    inputs: [pretrain, collect, label]

  - name: collect_test
    type: collect
    params: {scene_set: test, scenes: 6, episodes_per_scene: 2, steps: 150, policy: random_goal}

  - name: label_test
    type: label
    params: {source: simulator, min_area: 25, sample_frames: 300}
    inputs: [collect_test]

  - name: evaluate
    type: evaluate
    params:
      names: {pretrain: Pre-trained, finetune: Fine-tuned (EITS)}
    inputs: [pretrain, finetune, collect_test, label_test]
