# The paper's Table 6 ablations on the cpu preset (same data as cpu.yaml; shared models are not retrained
# only when both studies use the same --out).
data: data/cpu
config: ../cpu.yaml
methods: [source, ground, offline_merge, learned, no_relu, sum, charm3r, charm3r_official]
seeds: [0]
test_heights: [-27, 0, 30]
set:
  - optim.epochs=35
  - optim.lr_steps=[28, 32]
generate:
  preset: cpu
  train_scenes: 320
  val_scenes: 60
  train_heights: [-27, 0, 30]
  seed: 1
