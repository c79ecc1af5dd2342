#!/usr/bin/env bash
# Issue 15: rebuild docs/results/{cpu,ablation-cpu,seeds-cpu}/results.csv end to end with today's code
# (configs/cpu-era.yaml: the training of commit c84507b), into runs/cpu-era, runs/ablation-cpu-era and
# runs/seeds-cpu-era, in parts that each fit a session. Every tested model's metrics.json is copied
# under docs/results/cpu-era/<study>/tests/ as its part lands, and copied back into a fresh run folder
# first, so that a part already in git is not trained again when the machine lost runs/ (the sweep
# skips a model tested at all its heights). With every part done, each rebuilt results.csv is
# compared with the committed one:
#   scripts/cpu_era.sh          # every part not yet done, then the comparison
#   scripts/cpu_era.sh 1 2      # those parts only
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
DOCS=docs/results/cpu-era
STUDIES=(cpu ablation-cpu seeds-cpu)

# The cpu-era tables were trained with train.amp's bfloat16 backbone and neck, on a CPU with AMX (Intel;
# README "Results: the cpu.yaml study"). Elsewhere the same code gives other weights and cannot give
# them byte for byte: an AVX2 CPU trains in float32 (Source's AP3D@0.5 at dH = 0 8.3 AP off), and an
# AVX512-BF16 CPU without AMX (an AMD EPYC, 21 December) trains in bfloat16 through other oneDNN
# kernels (0.5 AP off there, and its AP3D@0.7 1.52 against 4.90).
if ! grep -qw amx_bf16 /proc/cpuinfo 2>/dev/null; then
  echo "cpu_era.sh: this CPU has no AMX (amx_bf16 in /proc/cpuinfo), the bfloat16 kernels that made" \
       "docs/results/{cpu,ablation-cpu,seeds-cpu}; its training gives other weights, so no rebuild here" >&2
  exit 3
fi

run_of() { [ $1 = cpu ] && echo runs/cpu-era || echo runs/$1-era; }

. scripts/copy_metrics.sh  # copy_metrics FROM TO save|restore

sweep() {  # sweep STUDY --only ... : one part of one study file, its metrics saved to git's folder
  local study=$1; shift
  local models=()
  [ $study = cpu ] || models=(--models runs/cpu-era/models)
  $BIN/charm3r sweep configs/studies/$study.yaml --out $(run_of $study) "${models[@]}" --quiet "$@" > /dev/null
  copy_metrics $(run_of $study) $DOCS/$study save
}

part() {
  case $1 in
    # the seed-0 models that the ablations and the second seed reuse, trained and tested by them in
    # one part (a new machine then needs them no more); then the part's own trainings, one by one
    1) sweep cpu --only source,unidrive,unidrive_pp,charm3r,ground
       sweep ablation-cpu --only source,ground,offline_merge,charm3r
       sweep seeds-cpu --seeds 0
       for m in learned no_relu sum charm3r_official; do sweep ablation-cpu --only $m; done
       for m in source charm3r; do sweep seeds-cpu --seeds 1 --only $m; done ;;
    2) sweep cpu --only oracle,charm3r_aux,plucker,augment ;;
    3) sweep cpu --only deviant,deviant_charm3r ;;
    *) echo "no part $1 (1-3)" >&2; exit 2 ;;
  esac
  echo "part $1 done: $(date)"
}

for s in "${STUDIES[@]}"; do copy_metrics $DOCS/$s $(run_of $s) restore; done
PARTS=(1 2 3)
[ $# -gt 0 ] && PARTS=("$@")
for n in "${PARTS[@]}"; do part "$n"; done
# the comparison, once a study's every model is tested (its run folder then holds a full results.csv)
for s in "${STUDIES[@]}"; do
  run=$(run_of $s)
  if [ -f $run/results.csv ] && [ $(wc -l < $run/results.csv) = $(wc -l < docs/results/$s/results.csv) ]; then
    cmp $run/results.csv docs/results/$s/results.csv && echo "$s: results.csv rebuilt byte for byte"
  else
    echo "$s: not every model tested yet"
  fi
done
