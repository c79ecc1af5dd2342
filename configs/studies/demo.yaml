# make demo: Source and CHARM3R trained on the demo dataset (140 scenes at dH = 0), tested at all 11 heights.
data: data/demo
config: ../cpu.yaml
methods: [source, charm3r]
seeds: [0]
test_heights: all
set:
  - optim.epochs=15
  - optim.lr_steps=[11, 14]
