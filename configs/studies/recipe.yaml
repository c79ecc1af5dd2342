# Issue 13: the height study on the recipe of issue 12 (configs/cpu-gup.yaml; CHARM3R with the final
# bottom-centre settings of docs/results/recipe, which a regress-only model ignores). Its own data:
# other scenes than data/recipe, whose validation split chose the recipe. Three seeds for the main
# methods, one for the rest. It runs in parts over several sessions, all into one folder:
#   charm3r sweep configs/studies/recipe.yaml --out runs/study --only source,charm3r --seeds 0
# (README "The height study on the recipe" lists the parts and how long each took).
data: data/study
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
generate:
  preset: cpu
  train_scenes: 500
  val_scenes: 150
  train_frames_per_scene: 10
  val_frames_per_scene: 1
  train_heights: [-27, 0, 30]
  seed: 1
