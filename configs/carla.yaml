# The paper's recipe (authors' GUP Net CARLA configs) for the `carla` preset or the authors' CARLA data:
# 512x512 input, batch 64, Adam 1.25e-3, weight decay 1e-5 (none on biases), 5-epoch cosine warm-up,
# x0.1 at epochs 90 and 120, 140 epochs, flip and crop/scale p=0.5, HTL. CHARM3R with the paper's fusion.
# Source model: --set model.depth_mode=regress ; the authors' fusion: --set model.depth_mode=charm3r_official
# Several GPUs: torchrun --nproc_per_node=N -m charm3r.cli train configs/carla.yaml (batch 64 is global).
data:
  root: data/carla
  train_heights: [0]
  input_wh: [512, 512]
  base_height_m: 1.511
model:
  backbone: dla34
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
