# Issue 13: the height study on rendered streets with gentle humps (0.15 m, 20-40 m long), trained
# 6 epochs. On flat streets the image row alone gives depth, so Source's trend is 5x the paper's
# (README "Tried: ..."); the humps make the row an imperfect cue, as on real and CARLA roads
# (docs/results/study/humps015/row_cue.md). Training and validation frames carry the same humps.
# It runs in parts over several sessions, all into one folder:
#   charm3r sweep configs/studies/humps015.yaml --out runs/study-humps015 --only source,charm3r --seeds 0
# (README "The height study on humps" lists the parts and how long each took).
data: data/study-humps015
config: ../cpu-gup.yaml
methods: [source, charm3r, ground, oracle, charm3r_aux, plucker, augment, unidrive, unidrive_pp, deviant,
          deviant_charm3r]
seeds: [0, 1, 2]
first_seed_only: [charm3r_aux, plucker, augment, unidrive, unidrive_pp, deviant, deviant_charm3r]
test_heights: all
set:
  - loss.bottom_weight=1.0
  - model.alpha_grad=bottom
  - model.ground_box_grad=false
  - optim.epochs=6
  - optim.lr_steps=[4]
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
