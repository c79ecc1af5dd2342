#!/usr/bin/env bash
# Issue 13: the height study on the recipe (configs/studies/recipe.yaml), in parts, into runs/study;
# README "The height study on the recipe" lists the parts and how long each took. Every step is
# resumable: run it again after an interruption and it goes on where it stopped (finished parts are
# skipped in seconds). After each part the report files are copied to docs/results/study/.
# `scripts/study.sh N ...` runs only those parts.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
STUDY=configs/studies/recipe.yaml
OUT=runs/study
DOCS=docs/results/study

report() {
  mkdir -p $DOCS
  for f in results.csv table.md by_height.md ablation.md error_analysis.md timings.json mde.png ap3d_50.png \
           ap3d_70.png ap_by_distance.png ap_by_iou.png qualitative_h30.png; do
    [ -f $OUT/$f ] && cp $OUT/$f $DOCS/$f
  done
  return 0
}

ship() {  # ship METHOD: the seed-0 model in half precision with its card, once
  local dst=models/$1-cpu-s0.pt
  [ -f $dst ] && return 0
  $BIN/charm3r ship $OUT/models/$1-s0/model.pt --out $dst --data data/study --title "$2" --quiet \
      --command "charm3r sweep $STUDY --out $OUT --only $1 --seeds 0" > /dev/null
}

part() {
  case $1 in
    1) $BIN/charm3r sweep $STUDY --out $OUT --only source,charm3r --seeds 0 --quiet > /dev/null
       ship source "Source (regressed depth), rendered street scenes, seed 0"
       ship charm3r "CHARM3R, rendered street scenes, seed 0" ;;
    2) $BIN/charm3r sweep $STUDY --out $OUT --only ground,oracle --seeds 0 --quiet > /dev/null ;;
    3) $BIN/charm3r sweep $STUDY --out $OUT --only charm3r_aux,plucker,augment,unidrive,unidrive_pp --quiet > /dev/null ;;
    4) $BIN/charm3r sweep $STUDY --out $OUT --only deviant,deviant_charm3r --quiet > /dev/null ;;
    5) $BIN/charm3r sweep $STUDY --out $OUT --seeds 1 --quiet > /dev/null ;;
    6) $BIN/charm3r sweep $STUDY --out $OUT --seeds 2 --quiet > /dev/null ;;
    7) $BIN/charm3r sweep configs/studies/recipe-ablation.yaml --out runs/study-ablation --models $OUT/models \
           --quiet > /dev/null
       mkdir -p $DOCS/ablation
       for f in results.csv ablation.md timings.json; do
         [ -f runs/study-ablation/$f ] && cp runs/study-ablation/$f $DOCS/ablation/$f
       done ;;
    *) echo "no part $1 (1-7)" >&2; exit 2 ;;
  esac
  report
  echo "part $1 done: $(date)"
}

PARTS=(1 2 3 4 5 6 7)
[ $# -gt 0 ] && PARTS=("$@")
for n in "${PARTS[@]}"; do
  part "$n"
done
