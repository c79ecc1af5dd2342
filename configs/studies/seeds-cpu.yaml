# Seed noise on the cpu preset: Source and CHARM3R of cpu.yaml with a second seed. Run it with
# --models runs/cpu/models so seed 0 is cpu.yaml's models (the sweep checks their config matches).
data: data/cpu
config: ../cpu-era.yaml  # 35 epochs, issue 12's six changes set back
methods: [source, charm3r]
seeds: [0, 1]
test_heights: all
generate:
  preset: cpu
  train_scenes: 320
  val_scenes: 60
  train_heights: [-27, 0, 30]
  seed: 1
