# The paper's Table 6 ablations on the cpu preset, on cpu.yaml's data. Source, ground-only and CHARM3R
# are cpu.yaml's models when run with --models runs/cpu/models (the README's command); the sweep checks
# that their training config is the one this file gives.
data: data/cpu
config: ../cpu.yaml
methods: [source, ground, offline_merge, learned, no_relu, sum, charm3r, charm3r_official]
seeds: [0]
test_heights: [-27, 0, 30]
set:
  - optim.epochs=35
  - optim.lr_steps=[28, 32]
  # the training of 14 December (commit c84507b), which made docs/results/{cpu,ablation-cpu,seeds-cpu}:
  # issue 12's six changes set back (README "Results: the cpu.yaml study")
  - loss.htl_rule=inverted
  - train.rois=gt
  - targets.filter_on=augmented
  - targets.heatmap_centre=2d
  - targets.off_map=clip
  - model.alpha_init=zero
generate:
  preset: cpu
  train_scenes: 320
  val_scenes: 60
  train_heights: [-27, 0, 30]
  seed: 1
