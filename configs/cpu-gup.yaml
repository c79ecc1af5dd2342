# The GUP recipe sized for a 2-core CPU (issue "A detector worth measuring"), on the multi-frame
# rendered data (`charm3r generate ... --frames-per-scene 10`, README "The recipe"):
# ImageNet tf_efficientnet_lite0 from the local package, GUP's training ROIs (the predicted 2D boxes
# at the GT centre cells), labels filtered before augmentation, heatmap at the projected 3D centre,
# alpha started from the training labels. CHARM3R with the paper's fusion.
# Source model: --set model.depth_mode=regress
# Task weighting: GUP's HTL waits a whole window of epochs (5 in the paper's 140) before any 3D task
# trains; with 3 epochs here it would idle the 3D heads for all of them, so it is off (loss.htl:
# false; `--set loss.htl=true --set loss.htl_window=3` runs GUP's rule).
data:
  root: data/recipe
  train_heights: [0]
  input_wh: [448, 192]
model:
  backbone: tf_efficientnet_lite0
  backbone_weights: imagenet
  neck_channels: 64
  depth_mode: charm3r
  alpha_mode: product
  alpha_init: labels
  ground_relu: true
augment:
  flip_prob: 0.5
  crop_prob: 0.5
targets:
  filter_on: original
  heatmap_centre: 3d
optim:
  epochs: 3
  batch_size: 8
  lr: 1.25e-3
  weight_decay: 1.0e-5
  warmup_epochs: 1
  lr_steps: [2]
loss:
  htl: false
train:
  seed: 0
  rois: predicted
  workers: 2
  log_every_steps: 25
  checkpoint_every_steps: 100
  snapshot_every_steps: 313
test:
  topk: 50
  score_threshold: 0.05
