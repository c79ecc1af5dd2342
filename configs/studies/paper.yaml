# The paper's scale: carla preset (or the authors' CARLA data at data/carla), paper recipe, 3 seeds.
# For GPUs: each training is configs/carla.yaml (140 epochs, batch 64); run on the authors' data by
# removing `generate` and pointing `data` at it.
data: data/carla
config: ../carla.yaml
methods: [source, charm3r, charm3r_official, charm3r_aux, plucker, unidrive, unidrive_pp, oracle, augment,
          ground, offline_merge, learned, no_relu, sum]
seeds: [0, 1, 2]
test_heights: all
generate:
  preset: carla
  train_scenes: 25000
  val_scenes: 5000
  train_heights: [-27, 0, 30]
