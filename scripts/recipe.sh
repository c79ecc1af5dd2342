#!/usr/bin/env bash
# The recipe measurements of docs/results/recipe (README "The recipe"): the multi-frame data, the
# final Source and CHARM3R of configs/cpu-gup.yaml and one run per fix, each at the same budget
# (3 epochs of 5,000 frames, batch 8: 15,000 images), then the table and Source's learning curve.
# Every step is resumable: run it again after an interruption and it goes on where it stopped.
# The table keeps the rows of models no longer here (`compare --keep-rows`), so trainings may land
# over several sessions; a row is replaced when its model is trained again.
# About 38 min a training on a 2-core CPU. `scripts/recipe.sh NAME ...` runs only those trainings.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
DATA=data/recipe
RUNS=runs/recipe
CFG=configs/cpu-gup.yaml

$BIN/charm3r generate --out $DATA --train-scenes 500 --val-scenes 200 --frames-per-scene 10 \
    --val-frames-per-scene 1 --train-heights 0 --val-heights all --workers 2 --seed 0 --quiet

# name: overrides of configs/cpu-gup.yaml. The final CHARM3R is the config plus the bottom-centre
# term (ours) with alpha learning from it alone and the ground depth kept off the 2D box; every
# other row adds or removes one thing from
# `source` or `charm3r`.
FINAL="--set loss.bottom_weight=1.0 --set model.alpha_grad=bottom --set model.ground_box_grad=false"
declare -A RUN=(
  [source]="--set model.depth_mode=regress"
  [charm3r]="$FINAL"
  [no_bottom_loss]=""
  [alpha_grad_depth]="--set loss.bottom_weight=1.0"
  [alpha_zero_init]="$FINAL --set model.alpha_init=zero"
  [ground_box_grad]="--set loss.bottom_weight=1.0 --set model.alpha_grad=bottom"
  [gt_rois]="--set model.depth_mode=regress --set train.rois=gt"
  [scratch]="--set model.depth_mode=regress --set model.backbone_weights=null"
  [htl_gup]="--set model.depth_mode=regress --set loss.htl=true --set loss.htl_window=3"
  [htl_old]="--set model.depth_mode=regress --set loss.htl=true --set loss.htl_window=3 --set loss.htl_rule=inverted"
  [filter_after]="--set model.depth_mode=regress --set targets.filter_on=augmented"
  [frames_320]="--set model.depth_mode=regress --set data.root=data/recipe-320 --set optim.epochs=47 --set optim.warmup_epochs=16 --set optim.lr_steps=[31] --set train.snapshot_every_steps=0"
)
NAMES=(source charm3r no_bottom_loss alpha_grad_depth ground_box_grad alpha_zero_init gt_rois scratch htl_old frames_320 htl_gup filter_after)
ORDER=("${NAMES[@]}")
[ $# -gt 0 ] && ORDER=("$@")

for name in "${ORDER[@]}"; do
  if [ "$name" = frames_320 ]; then  # the old data scale: 320 scenes, one frame each
    $BIN/charm3r generate --out data/recipe-320 --train-scenes 320 --val-scenes 0 --train-heights 0 \
        --workers 2 --seed 0 --quiet
  fi
  [ -f $RUNS/$name/model.pt ] && continue
  # shellcheck disable=SC2086
  $BIN/charm3r train $CFG ${RUN[$name]} --out $RUNS/$name --resume --quiet
done

models=()
for name in "${NAMES[@]}"; do
  [ -f $RUNS/$name/model.pt ] && models+=("$name=$RUNS/$name/model.pt")
done
$BIN/charm3r compare "${models[@]}" --data $DATA --height 0 --out docs/results/recipe/dh0.csv --work $RUNS/tests \
    --keep-rows --quiet
if [ -f $RUNS/source/model.pt ]; then
  $BIN/charm3r curve $RUNS/source --data $DATA --height 0 --out docs/results/recipe/curve_source.csv --quiet
fi
