# A robot team's own loop, in two labeling rounds: a LeRobot dataset and your torchvision Mask R-CNN
# (or Faster R-CNN) checkpoint in; the frames worth labeling out to annotators; their labels back in;
# the same torchvision model fine-tuned; AP50 on a held-out, labeled dataset.
#
# Run it in steps, sending each export to your annotators (CVAT, Label Studio: data/README.md,
# "Annotator workflows") and saving their COCO file where the next import reads it:
#
#   curator run pipelines/lerobot_rounds.yaml --to export_r1     # + export_eval, once
#     -> annotate runs/lerobot_rounds/export_r1/coco/ -> data/annotations/round1.json
#     -> annotate runs/lerobot_rounds/export_eval/coco/ -> data/annotations/eval.json
#   curator run pipelines/lerobot_rounds.yaml --to export_r2     # round 2 never re-picks round 1's frames
#     -> annotate runs/lerobot_rounds/export_r2/coco/ -> data/annotations/round2.json
#   curator run pipelines/lerobot_rounds.yaml                    # fine-tune twice, evaluate
#
# Change the paths below, or set them: -s collect.lerobot.path=/data/my_dataset. What each source
# key and option means, and the errors you may meet: data/README.md, "LeRobot datasets".
workdir: runs/lerobot_rounds
seed: 0
stages:
  - name: collect
    type: collect
    params:
      source: lerobot
      lerobot:
        path: data/lerobot/my_dataset            # <- folder holding meta/info.json (layout v3.0 or v2.x)
        camera: observation.images.front         # python -m curator.sources data/lerobot/my_dataset lists the keys
        depth: null                              # a depth feature key, if the dataset has one
        pose: null                               # a camera-to-world pose feature (7 or 16 numbers), if any
        max_fps: 2.0                             # a 30 fps camera gives far more near-duplicates than labels are worth

  - name: collect_eval                           # held-out recordings, labeled once, to measure AP50 on
    type: collect
    params:
      source: lerobot
      lerobot:
        path: data/lerobot/my_eval_dataset
        camera: observation.images.front
        max_fps: 1.0

  # -- round 1 ---------------------------------------------------------------------------------
  - name: detect_r1
    type: detect
    params:
      checkpoint: data/models/my_maskrcnn.pt      # <- your torchvision state dict (COCO head or 7 curator classes)
      min_size: 480                              # the model's input size (torchvision's default 800 is slow on CPU)
    inputs: [collect]

  - name: score_r1
    type: score
    inputs: [collect, detect_r1]                 # without depth and pose: u, entropy and margin per frame, no 3D map

  - name: select_r1
    type: select
    params:
      budget: 100
      min_frame_gap: 3
      max_class_share: 0.4                       # no predicted class takes more than 40 of the 100 labels
    inputs: [score_r1]

  - name: export_r1
    type: export
    inputs: [collect, detect_r1, select_r1]      # images + COCO + the model's pre-annotations

  - name: import_r1
    type: import
    params:
      annotations: data/annotations/round1.json  # <- the annotators' COCO file for export_r1
      box_only: ignore                           # Label Studio adds a box per polygon
    inputs: [collect]

  - name: finetune_r1
    type: finetune
    params:
      checkpoint: data/models/my_maskrcnn.pt
      epochs: 20
      batch_size: 4
      torchvision: {optimizer: sgd, lr: 0.005, min_size: 480}
    inputs: [collect, import_r1]

  # -- round 2: the fine-tuned model picks again, never the frames round 1 labeled ------------
  - name: detect_r2
    type: detect
    inputs: [collect, finetune_r1]

  - name: score_r2
    type: score
    inputs: [collect, detect_r2]

  - name: select_r2
    type: select
    params:
      budget: 100
      min_frame_gap: 3
      max_class_share: 0.4
    inputs: [score_r2, import_r1]               # import_r1's frames are left out (and kept min_frame_gap away)

  - name: export_r2
    type: export
    inputs: [collect, detect_r2, select_r2]

  - name: import_r2
    type: import
    params:
      annotations: data/annotations/round2.json
      box_only: ignore
    inputs: [collect]

  - name: finetune_r2                           # from round 1's model, on both rounds' labels
    type: finetune
    params:
      epochs: 20
      batch_size: 4
      torchvision: {optimizer: sgd, lr: 0.005}
    inputs: [finetune_r1, collect, import_r1, import_r2]

  # -- evaluation on the held-out dataset ------------------------------------------------------
  - name: export_eval
    type: export
    inputs: [collect_eval]                      # every frame, for the annotators

  - name: import_eval
    type: import
    params:
      annotations: data/annotations/eval.json
      box_only: ignore
    inputs: [collect_eval]

  - name: evaluate
    type: evaluate
    params:
      checkpoints: {pretrained: data/models/my_maskrcnn.pt}
      min_size: 480                              # the fine-tuned models' cards say 480 too
      names: {pretrained: Your model, finetune_r1: Round 1, finetune_r2: Round 2}
      reference: pretrained                      # each round paired with your model (default: the first model input's)
    inputs: [collect_eval, import_eval, finetune_r1, finetune_r2]
