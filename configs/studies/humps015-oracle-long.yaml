# Why the Oracle is not the upper bound at -27 on the humps (issue 13): humps015.yaml's Oracle at
# -27 on Augment's step schedule. Augment trains 6 epochs on the -27 and 0 frames (10,000 frames,
# 7,500 steps, warm-up 1,250, the learning rate stepped at 5,000); this Oracle sees the -27 frames
# alone (5,000) 12 times over on the same steps. Seed 0, tested at -27 only. Part 13 of
# `scripts/study.sh --study humps015`, into runs/study-humps015-oracle-long.
data: data/study-humps015
config: ../cpu-gup.yaml
methods: [oracle]
seeds: [0]
test_heights: [-27]
set:
  - loss.bottom_weight=1.0
  - model.alpha_grad=bottom
  - model.ground_box_grad=false
  - optim.epochs=12
  - optim.warmup_epochs=2
  - optim.lr_steps=[8]
generate:
  preset: cpu
  train_scenes: 500
  val_scenes: 150
  train_frames_per_scene: 10
  val_frames_per_scene: 1
  train_heights: [-27, 0, 30]
  seed: 1
  terrain_m: 0.15
  terrain_wavelength_m: [20, 40]
