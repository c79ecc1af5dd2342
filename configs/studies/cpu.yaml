# The main table on the cpu preset, sized for this 2-core CPU (issue 5: about two hours, measured in
# the README). Training heights -27 and +30 exist for the Oracle and Augmentation rows and for
# UniDrive++'s calibration of D (on training frames only).
data: data/cpu
config: ../cpu-era.yaml  # 35 epochs, issue 12's six changes set back
methods: [source, charm3r, ground, oracle, charm3r_aux, plucker, augment, unidrive, unidrive_pp, deviant, deviant_charm3r]
seeds: [0]
test_heights: all
generate:
  preset: cpu
  train_scenes: 320
  val_scenes: 60
  train_heights: [-27, 0, 30]
  seed: 1
