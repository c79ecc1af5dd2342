data:
  root: data/study-humps015
  train_heights:
  - 0
  split: train
  input_wh:
  - 448
  - 192
  base_height_m: 1.511
  max_frames: null
  image_set: null
model:
  backbone: tf_efficientnet_lite0
  backbone_weights: imagenet
  neck_channels: 64
  depth_mode: charm3r
  alpha_mode: product
  ground_relu: true
  far_depth_m: 200.0
  plucker: false
  ground_stop_grad: true
  ses_scales:
  - 0.83
  - 1.0
  ses_init: projected
  alpha_init: labels
  alpha_grad: bottom
  ground_box_grad: false
  geo_box_grad: true
  ground_logvar: row
  ground_pitch: false
  roi_rays: uv
augment:
  flip_prob: 0.5
  crop_prob: 0.5
  scale_range: 0.4
  shift_range: 0.1
targets:
  stride: 4
  max_objects: 50
  min_height_px: 25.0
  max_truncation: 0.5
  max_occlusion: 2
  min_depth_m: 2.0
  filter_on: original
  heatmap_centre: 3d
  off_map: drop
optim:
  epochs: 6
  batch_size: 8
  lr: 0.00125
  weight_decay: 1.0e-05
  warmup_epochs: 1
  warmup_start_lr: 1.0e-05
  lr_steps:
  - 4
  lr_gamma: 0.1
  grad_clip_norm: null
loss:
  htl: false
  htl_window: 5
  htl_rule: gup
  branch_weight: 0.0
  bottom_weight: 1.0
train:
  seed: 0
  rois: predicted
  workers: 2
  amp: true
  log_every_steps: 25
  checkpoint_every_steps: 100
  snapshot_every_steps: 313
test:
  topk: 50
  score_threshold: 0.05
  batch_size: 8
