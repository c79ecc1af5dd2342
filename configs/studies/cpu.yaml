# The main table on the cpu preset, sized for a 2-core CPU (issue 5: about two hours).
# Training heights -27 and +30 exist for the Oracle and Augmentation rows and UniDrive++'s calibration.
data: data/cpu
config: ../cpu.yaml
methods: [source, charm3r, charm3r_official, charm3r_aux, plucker, unidrive, unidrive_pp, oracle, augment, ground]
seeds: [0]
test_heights: all
set:
  - optim.epochs=40
  - optim.lr_steps=[30, 37]
generate:
  preset: cpu
  train_scenes: 200
  val_scenes: 60
  train_heights: [-27, 0, 30]
  seed: 1
