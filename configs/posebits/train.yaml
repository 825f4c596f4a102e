# Posebit classifier training: python -m trainers.posebits fit --config configs/posebits/train.yaml
# (data produced by `posenet-hybrid render-posebits`, or labels exported by `posenet-hybrid annotate export`)
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 1
  default_root_dir: runs/posebits
model:
  C: 10.0
  rescaling: slack
  pairwise: true
  max_iter: 1000
  tol: 0.01
  seed: 0
data:
  train_dir: runs/posebit_images/train
  val_dir: runs/posebit_images/test
  image_height: 128
  image_width: 64
  cells: [8, 16, 32]
  cache_dir: .cache/posebits
