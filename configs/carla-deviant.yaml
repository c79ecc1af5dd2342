# DEVIANT with CHARM3R, the paper's recipe: configs/carla.yaml with DLA-34's 3x3 (and 7x7 stem)
# convolutions made scale-equivariant (SES) at DEVIANT's CARLA scales 0.83 and 1.0 (its KITTI config: 0.83, 0.9, 1.0).
# DEVIANT without CHARM3R: --set model.depth_mode=regress
data:
  root: data/carla
  train_heights: [0]
  input_wh: [512, 512]
  base_height_m: 1.511
model:
  backbone: dla34_ses
  ses_scales: [0.83, 1.0]
  neck_channels: 64
  depth_mode: charm3r
  alpha_mode: product
  ground_relu: true
  far_depth_m: 200.0
augment:
  flip_prob: 0.5
  crop_prob: 0.5
  scale_range: 0.4
  shift_range: 0.1
targets:
  min_height_px: 25.0
  max_truncation: 0.5
  max_occlusion: 2
  min_depth_m: 2.0
  max_objects: 50
optim:
  epochs: 140
  batch_size: 64
  lr: 1.25e-3
  weight_decay: 1.0e-5
  warmup_epochs: 5
  warmup_start_lr: 1.0e-5
  lr_steps: [90, 120]
  lr_gamma: 0.1
loss:
  htl: true
  htl_window: 5
train:
  seed: 0
  workers: 8
  amp: true
  log_every_steps: 50
  checkpoint_every_steps: 500
test:
  topk: 50
  score_threshold: 0.05
  batch_size: 32
