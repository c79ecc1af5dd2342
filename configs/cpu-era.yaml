# The training of 14 December (commit c84507b), which made docs/results/{cpu,ablation-cpu,seeds-cpu},
# frozen: configs/cpu.yaml as it was then, trained 35 epochs, with issue 12's six changes set back
# (README "Results: the cpu.yaml study"). The three cpu-era study files start every method from it.
# Keep it as it is: the rebuild of those tables, and the checkpoints of runs/cpu-era, rely on it.
data:
  root: data/cpu
  train_heights: [0]
  input_wh: [448, 192]
model:
  backbone: regnetx_002
  neck_channels: 64
  depth_mode: charm3r
  alpha_mode: product
  alpha_init: zero            # issue 12: labels
  ground_relu: true
augment:
  flip_prob: 0.5
  crop_prob: 0.5
targets:
  filter_on: augmented        # issue 12: original
  heatmap_centre: 2d          # issue 12: 3d
  off_map: clip               # issue 12: drop
optim:
  epochs: 35
  batch_size: 8
  lr: 1.25e-3
  weight_decay: 1.0e-5
  warmup_epochs: 2
  lr_steps: [28, 32]
loss:
  htl: true
  htl_window: 3
  htl_rule: inverted          # issue 12: gup
train:
  seed: 0
  workers: 2
  log_every_steps: 5
  rois: gt                    # issue 12: predicted
test:
  topk: 50
  score_threshold: 0.05
