# The paper's Table 6 ablations on humps015-row.yaml's models (seed 0). Run it with
# --models runs/study-humps015-row/models: Source, ground-only and CHARM3R are then that study's
# models (the sweep checks that their training config is the one this file gives).
data: data/study-humps015
config: ../cpu-gup.yaml
methods: [source, ground, offline_merge, learned, no_relu, sum, charm3r, charm3r_official]
seeds: [0]
test_heights: [-27, 0, 30]
set:
  - loss.bottom_weight=1.0
  - model.alpha_grad=bottom
  - model.ground_box_grad=false
  - optim.epochs=6
  - optim.lr_steps=[4]
  - model.ground_logvar=row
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
