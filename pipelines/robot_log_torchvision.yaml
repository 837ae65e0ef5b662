# A robot recording with your own torchvision detector: ingest the recording at its native size,
# detect with your Mask R-CNN / Faster R-CNN state dict, score the frames through the 3D map, select
# the frames worth labeling and export them (COCO + your model's pre-annotations) for annotators.
#
#   curator run pipelines/robot_log_torchvision.yaml \
#       -s collect.rosbag.path=/data/my_run.bag -s detect.checkpoint=data/models/my_maskrcnn.pt
#
# The checkpoint is a state dict (`torch.save(model.state_dict(), path)`): data/README.md,
# "A torchvision detector", shows how to save torchvision's COCO Mask R-CNN as one, and which heads
# map onto curator's categories. Both paths are checked before anything runs.
workdir: runs/robot_log_torchvision
seed: 0
stages:
  - name: collect
    type: collect
    params:
      source: rosbag
      rosbag:
        path: data/recordings/my_robot_run.bag      # <- your recording (.bag, ROS 2 bag folder, .mcap, or a glob)
        topics:
          color: /camera/color/image_raw
          depth: /camera/aligned_depth_to_color/image_raw  # registered to colour
          camera_info: /camera/color/camera_info
          tf: /tf
          tf_static: /tf_static
        max_fps: 2.0         # a 30 Hz camera gives far more near-duplicates than labels are worth
        min_motion: {translation_m: 0.10, rotation_deg: 10.0}
        image_size: null     # keep the recorded size: your detector's own input

  - name: detect
    type: detect
    params:
      checkpoint: data/models/my_maskrcnn.pt      # <- your torchvision state dict (a COCO head maps by COCO id)
      min_size: 480                              # the shorter side your model sees (torchvision's default 800 is slow on CPU)
    inputs: [collect]

  - name: score
    type: score
    inputs: [collect, detect]

  - name: select
    type: select
    params:
      budget: 100          # frames to send to annotators
      min_frame_gap: 3
      max_class_share: 0.4 # no predicted class takes more than 40 of the 100 labels
    inputs: [score]

  - name: export
    type: export
    inputs: [collect, detect, select]
