# DEVIANT (the paper's second base detector) with CHARM3R on the cpu preset: configs/cpu.yaml with the
# scale-equivariant version of its backbone (SES convolutions at DEVIANT's CARLA scales 0.83, 1.0).
# DEVIANT without CHARM3R: --set model.depth_mode=regress
data:
  root: data/demo
  train_heights: [0]
  input_wh: [448, 192]
model:
  backbone: regnetx_002_ses
  ses_scales: [0.83, 1.0]
  neck_channels: 64
  depth_mode: charm3r
  alpha_mode: product
  ground_relu: true
augment:
  flip_prob: 0.5
  crop_prob: 0.5
optim:
  epochs: 30
  batch_size: 8
  lr: 1.25e-3
  weight_decay: 1.0e-5
  warmup_epochs: 2
  lr_steps: [22, 27]
loss:
  htl: true
  htl_window: 3
train:
  seed: 0
  workers: 2
  log_every_steps: 5
test:
  topk: 50
  score_threshold: 0.05
