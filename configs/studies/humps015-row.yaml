# Issue 13: the humps study (humps015.yaml) with the ground branch's own uncertainty,
# `model.ground_logvar: row` (README "Tried: the box's height detached ..."): the ground branch's
# log-variance head reads the bottom row's, carried through Lemma 2. It changes only the models
# whose depth reads the ground branch (charm3r, ground, charm3r_aux, deviant_charm3r and the
# ablations); the regressed-depth ones (source, oracle, plucker, augment, deviant and the test-time
# UniDrive methods) train exactly as in humps015.yaml, so their tests are humps015's
# (`scripts/study.sh --study humps015-row` brings them over) and their checkpoints load here.
# It runs in parts over several sessions, all into one folder:
#   charm3r sweep configs/studies/humps015-row.yaml --out runs/study-humps015-row --only charm3r --seeds 0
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
  - model.ground_logvar=row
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
