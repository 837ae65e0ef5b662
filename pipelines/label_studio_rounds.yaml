# Two labeling rounds with people in the loop, live, through a running Label Studio: each round
# pushes the frames worth labeling (with your model's pre-annotations) to a project, waits while
# the annotators label them, pulls their work back as labels and fine-tunes. No files to carry.
#
#   export LABEL_STUDIO_API_KEY=...        # Label Studio: Account & Settings > Legacy Token (or a
#                                          # Personal Access Token); never written into this file
#   curator run pipelines/label_studio_rounds.yaml
#     -> annotate_r1 prints the project URL; labels_r1 waits (progress bar) until 90% of its tasks
#        are done or skipped, pulls them, finetune_r1 trains; round 2 follows the same way.
#
# Stop at any point (Ctrl-C, or --to annotate_r1) and run again later: pushed frames are never
# pushed twice, and a pull with nothing new on the server is cached. The file workflow (export ->
# a COCO file -> import, pipelines/lerobot_rounds.yaml) stays the fallback for other tools.
# Everything about the server, the token and the checks: data/README.md, "Annotator workflows".
workdir: runs/label_studio_rounds
seed: 0
stages:
  - name: collect
    type: collect
    params:
      source: lerobot
      lerobot:
        path: data/lerobot/my_dataset            # <- folder holding meta/info.json (layout v3.0 or v2.x)
        camera: observation.images.front
        max_fps: 2.0

  - name: collect_eval                           # held-out recordings, labeled once, to measure AP50 on
    type: collect
    params:
      source: lerobot
      lerobot:
        path: data/lerobot/my_eval_dataset
        camera: observation.images.front
        max_fps: 1.0

  - name: annotate_eval                          # a project of its own, labeled once, while the rounds run
    type: annotate
    params: {url: http://127.0.0.1:8080, token_env: LABEL_STUDIO_API_KEY, project: my robot - evaluation}
    inputs: [collect_eval]                       # every frame

  # -- round 1 ---------------------------------------------------------------------------------
  - name: detect_r1
    type: detect
    params:
      checkpoint: data/models/my_maskrcnn.pt      # <- your torchvision state dict (COCO head or 7 curator classes)
      min_size: 480
    inputs: [collect]

  - name: score_r1
    type: score
    inputs: [collect, detect_r1]

  - name: select_r1
    type: select
    params: {budget: 100, min_frame_gap: 3, max_class_share: 0.4}
    inputs: [score_r1]

  - name: annotate_r1                            # push: one task per frame, the model's masks as predictions
    type: annotate
    params:
      url: http://127.0.0.1:8080                 # your Label Studio (https off this machine)
      token_env: LABEL_STUDIO_API_KEY            # the variable holding the token, not the token
      project: my robot - training               # found, or created with curator's six categories
    inputs: [collect, detect_r1, select_r1]

  - name: labels_r1                              # wait, then pull what is finished
    type: collect_annotations
    params:
      url: http://127.0.0.1:8080
      token_env: LABEL_STUDIO_API_KEY
      project: my robot - training
      min_completed: 0.9                         # 90 of the 100 tasks done or skipped (an integer is a count)
      wait_s: 86400                              # wait up to a day; the previous pull is kept if it runs out
      poll_s: 30
    inputs: [collect, annotate_r1]

  - name: finetune_r1
    type: finetune
    params:
      checkpoint: data/models/my_maskrcnn.pt
      epochs: 20
      batch_size: 4
      torchvision: {optimizer: sgd, lr: 0.005, min_size: 480}
    inputs: [collect, labels_r1]

  # -- round 2: the fine-tuned model picks again, never the frames round 1 labeled ------------
  - name: detect_r2
    type: detect
    inputs: [collect, finetune_r1]

  - name: score_r2
    type: score
    inputs: [collect, detect_r2]

  - name: select_r2
    type: select
    params: {budget: 100, min_frame_gap: 3, max_class_share: 0.4}
    inputs: [score_r2, labels_r1]               # labels_r1's frames are left out

  - name: annotate_r2                            # the same project: only the new frames are added
    type: annotate
    params: {url: http://127.0.0.1:8080, token_env: LABEL_STUDIO_API_KEY, project: my robot - training}
    inputs: [collect, detect_r2, select_r2]

  - name: labels_r2                              # annotate_r2's tasks only
    type: collect_annotations
    params:
      url: http://127.0.0.1:8080
      token_env: LABEL_STUDIO_API_KEY
      project: my robot - training
      min_completed: 0.9
      wait_s: 86400
      poll_s: 30
    inputs: [collect, annotate_r2]

  - name: finetune_r2                           # from round 1's model, on both rounds' labels
    type: finetune
    params:
      epochs: 20
      batch_size: 4
      torchvision: {optimizer: sgd, lr: 0.005}
    inputs: [finetune_r1, collect, labels_r1, labels_r2]

  # -- evaluation on the held-out dataset (pushed at the start, pulled at the end) ------------
  - name: labels_eval
    type: collect_annotations
    params:
      url: http://127.0.0.1:8080
      token_env: LABEL_STUDIO_API_KEY
      project: my robot - evaluation
      min_completed: 1.0                         # every task: AP50 on a partly labeled set would mislead
      wait_s: 86400
      poll_s: 30
    inputs: [collect_eval, annotate_eval]

  - name: evaluate
    type: evaluate
    params:
      checkpoints: {pretrained: data/models/my_maskrcnn.pt}
      min_size: 480
      names: {pretrained: Your model, finetune_r1: Round 1, finetune_r2: Round 2}
      reference: pretrained                      # each round paired with your model (default: the first input's)
    inputs: [collect_eval, labels_eval, finetune_r1, finetune_r2]
