# Re-creates the pre-trained built-in detector that ships with curator (curator/detectors/builtin/bundled/).
#
#   curator run pipelines/pretrain.yaml -s settings.precision=fp32
#
# The pretrain stage with its default params, seed 0, 160x120: 2,000 catalog images (80 % home
# photos, 20 % lifestyle shots), 20 epochs, 300 held-out catalog images for the model card's AP50.
# Every pipeline whose pretrain stage has these params, seed and size reuses the shipped weights
# instead of training; `curator bundle runs/pretrain/pretrain` writes a new
# bundle from this run's output.
workdir: runs/pretrain
seed: 0
settings: {device: auto, image_width: 160, image_height: 120, precision: fp32}
stages:
  - name: pretrain
    type: pretrain
    params: {bundled: false}   # train, even where the shipped weights match
