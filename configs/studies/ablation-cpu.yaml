# The paper's Table 6 ablations on the cpu preset, on cpu.yaml's data. Source, ground-only and CHARM3R
# are cpu.yaml's models when run with --models runs/cpu/models (the README's command); the sweep checks
# that their training config is the one this file gives.
data: data/cpu
config: ../cpu-era.yaml  # 35 epochs, issue 12's six changes set back
methods: [source, ground, offline_merge, learned, no_relu, sum, charm3r, charm3r_official]
seeds: [0]
test_heights: [-27, 0, 30]
generate:
  preset: cpu
  train_scenes: 320
  val_scenes: 60
  train_heights: [-27, 0, 30]
  seed: 1
