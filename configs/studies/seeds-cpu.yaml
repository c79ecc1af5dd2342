# Seed noise on the cpu preset: Source and CHARM3R of cpu.yaml with a second seed. Run it with
# --models runs/cpu/models so seed 0 is cpu.yaml's models (the sweep checks their config matches).
data: data/cpu
config: ../cpu.yaml
methods: [source, charm3r]
seeds: [0, 1]
test_heights: all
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
