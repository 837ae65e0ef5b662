# Your own categories on your own robot: a recording and a torchvision COCO Mask R-CNN (or Faster
# R-CNN) in; the frames worth labeling out to annotators, labeled with *your* categories; their labels
# back in; the model fine-tuned with a head for your categories; AP50 per category on a held-out,
# labeled recording.
#
# settings.categories names the classes (ids 1..C in this order): a name that is a COCO class (person)
# maps onto the model's COCO output; {name, coco} maps a name of yours onto one (mug -> COCO's cup); a
# name COCO lacks (door) is never predicted until the fine-tune gives the model a head for it. The
# model's other COCO classes count as background. data/README.md, "Your own categories", says more.
#
#   curator run pipelines/robot_log_categories.yaml --to export --to export_eval
#     -> annotate runs/robot_log_categories/export/coco/      -> data/annotations/categories_round1.json
#     -> annotate runs/robot_log_categories/export_eval/coco/ -> data/annotations/categories_eval.json
#   curator run pipelines/robot_log_categories.yaml          # import, fine-tune, evaluate
#
# Change the paths below, or set them: -s collect.rosbag.path=/data/my_run.bag. Every path is checked
# before anything runs (only those the stages up to --to need).
workdir: runs/robot_log_categories
seed: 0
settings:
  categories:
    - person
    - {name: mug, coco: cup}
    - door
stages:
  - name: collect
    type: collect
    params:
      source: rosbag
      rosbag:
        path: data/recordings/my_robot_run.bag      # <- your recording (.bag, ROS 2 bag folder, .mcap, or a glob)
        topics:
          color: /camera/color/image_raw
          depth: /camera/aligned_depth_to_color/image_raw
          camera_info: /camera/color/camera_info
          tf: /tf
          tf_static: /tf_static
        max_fps: 2.0
        image_size: null     # keep the recorded size: your detector's own input

  - name: collect_eval       # a held-out recording, labeled once, to measure AP50 on
    type: collect
    params:
      source: rosbag
      rosbag:
        path: data/recordings/my_eval_run.bag
        topics:
          color: /camera/color/image_raw
          depth: /camera/aligned_depth_to_color/image_raw
          camera_info: /camera/color/camera_info
          tf: /tf
          tf_static: /tf_static
        max_fps: 1.0
        image_size: null

  - name: detect
    type: detect
    params:
      checkpoint: data/models/my_maskrcnn.pt      # <- your torchvision state dict (a COCO head: 91 classes)
      min_size: 480
    inputs: [collect]

  - name: score
    type: score
    inputs: [collect, detect]

  - name: select
    type: select
    params:
      budget: 100
      min_frame_gap: 3
    inputs: [score]

  - name: export
    type: export
    inputs: [collect, detect, select]            # COCO categories and the Label Studio config are yours

  - name: import
    type: import
    params:
      annotations: data/annotations/categories_round1.json   # <- the annotators' COCO file for export
      box_only: ignore                                       # Label Studio adds a box per polygon
    inputs: [collect]

  - name: finetune
    type: finetune
    params:
      checkpoint: data/models/my_maskrcnn.pt
      epochs: 20
      batch_size: 4
      torchvision: {optimizer: sgd, lr: 0.005, min_size: 480}
    inputs: [collect, import]                    # a head of 4 classes: background, person, mug, door

  - name: export_eval
    type: export
    inputs: [collect_eval]                       # every frame, for the annotators

  - name: import_eval
    type: import
    params:
      annotations: data/annotations/categories_eval.json
      box_only: ignore
    inputs: [collect_eval]

  - name: evaluate
    type: evaluate
    params:
      checkpoints: {coco: data/models/my_maskrcnn.pt}
      min_size: 480
      names: {coco: COCO model, finetune: Fine-tuned}
    inputs: [collect_eval, import_eval, finetune]
