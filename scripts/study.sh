#!/usr/bin/env bash
# Issue 13: a height study in parts. `scripts/study.sh` is the study on the recipe
# (configs/studies/recipe.yaml, into runs/study); `scripts/study.sh --study humps015 ...` the one on
# the 0.15 m humps at 6 epochs (configs/studies/humps015.yaml, into runs/study-humps015, its report
# in docs/results/study-humps015/); `--study humps015-row` that one with the ground branch's own
# uncertainty (configs/studies/humps015-row.yaml, runs/study-humps015-row, docs/results/study-humps015-row/,
# the regressed-depth models reused from humps015). The README's sections on each list the parts and how long each
# took. Every step is resumable: run it again after an interruption and it goes on where it stopped
# (finished parts are skipped in seconds). After each part the report files are copied to DOCS
# (docs/results/study/), with each tested model's metrics.json under DOCS/tests/ (DOCS/ablation/tests/
# for the ablations). A fresh machine (runs/ gone) gets those metrics back, and part 1's two models
# from their shipped float16 copies in models/ (tested again first: every report holds them), so
# that a part already in git is not trained or tested again.
# `scripts/study.sh [--study NAME] N ...` runs only those parts.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
NAME=recipe
if [ "${1:-}" = --study ]; then NAME=${2:?--study needs a name: recipe, humps015 or humps015-row}; shift 2; fi
case $NAME in
  # STUDY, its ablations' study file, the run folders, the report folder, where unfinished trainings
  # are parked for git, and the name part 1's models ship under (models/<method>-<TAG>-s0.pt)
  recipe)   STUDY=configs/studies/recipe.yaml; ABL_STUDY=configs/studies/recipe-ablation.yaml
            OUT=runs/study; ABL_OUT=runs/study-ablation; DOCS=docs/results/study; PARKED=parked; TAG=cpu
            NPARTS=9; LONG_STUDY=; LONG_OUT=; LONG_DOCS= ;;
  humps015) STUDY=configs/studies/humps015.yaml; ABL_STUDY=configs/studies/humps015-ablation.yaml
            OUT=runs/study-humps015; ABL_OUT=runs/study-humps015-ablation; DOCS=docs/results/study-humps015
            PARKED=parked-humps015; TAG=humps015; NPARTS=13
            # part 13: the Oracle at -27 on Augment's step schedule (why it is not the upper bound there)
            LONG_STUDY=configs/studies/humps015-oracle-long.yaml; LONG_OUT=runs/study-humps015-oracle-long
            LONG_DOCS=$DOCS/oracle-long
            # parts 1 to 11 trained on machines without bfloat16 kernels: the rest stays in float32
            # on machines that have them (a resumed run keeps its checkpoint's precision anyway)
            export CHARM3R_PRECISION=float32 ;;
  # the humps with the ground branch's own uncertainty (model.ground_logvar: row): only the models
  # that read the ground branch train; the regressed-depth ones are humps015's (REUSE_DOCS: their
  # metrics, restored into OUT and not saved again; Source's seed 0 ships as humps015's)
  humps015-row) STUDY=configs/studies/humps015-row.yaml; ABL_STUDY=configs/studies/humps015-row-ablation.yaml
            OUT=runs/study-humps015-row; ABL_OUT=runs/study-humps015-row-ablation
            DOCS=docs/results/study-humps015-row; PARKED=parked-humps015-row; TAG=humps015row; NPARTS=8
            SOURCE_TAG=humps015; LONG_STUDY=; LONG_OUT=; LONG_DOCS=
            REUSE_DOCS=docs/results/study-humps015; REUSE_METHODS="source oracle plucker augment unidrive unidrive_pp deviant"
            export CHARM3R_PRECISION=float32 ;;
  *) echo "no study '$NAME' (recipe, humps015, humps015-row)" >&2; exit 2 ;;
esac
SOURCE_TAG=${SOURCE_TAG:-$TAG}; REUSE_DOCS=${REUSE_DOCS:-}; REUSE_METHODS=${REUSE_METHODS:-}
# the tested models of REUSE_DOCS/tests whose method is one of REUSE_METHODS
reused() {
  local d m
  [ -n "$REUSE_DOCS" ] || return 0
  for d in $REUSE_DOCS/tests/*/; do
    m=$(basename $d)
    [[ " $REUSE_METHODS " == *" ${m%-s[0-9]*} "* ]] && echo $m
  done
  return 0
}
RUNS="$OUT $ABL_OUT $LONG_OUT"  # every run folder of the study (the ablations train into OUT/models)
PART1="source-s0 charm3r-s0"  # part 1's models: shipped in models/, tested again on every new machine
shipped() {  # shipped METHOD: where part 1's model of METHOD ships
  if [ $1 = source ]; then echo models/$1-$SOURCE_TAG-s0.pt; else echo models/$1-$TAG-s0.pt; fi
}

report() {
  report_files $OUT $DOCS results.csv table.md by_height.md ablation.md error_analysis.md mde.png \
      ap3d_50.png ap3d_70.png ap_by_distance.png ap_by_iou.png qualitative_h30.png
  # the paper's Table 3 beside ours and the issue's targets, met or not, on the parts done so far
  $BIN/python scripts/study_claims.py --study $STUDY --runs $OUT --out $DOCS/claims.md > /dev/null
  report_files $ABL_OUT $DOCS/ablation results.csv ablation.md  # the ablations' own report files
  [ -z "$LONG_OUT" ] || report_files $LONG_OUT $LONG_DOCS results.csv table.md  # part 13's table
}
# report_files RUN DOCS FILE...: the run's report files that exist and its timings.json into DOCS
report_files() {
  local run=$1 docs=$2 f
  shift 2
  [ -d $run ] || return 0
  mkdir -p $docs
  for f in "$@"; do
    [ -f $run/$f ] && cp $run/$f $docs/$f
  done
  save_timings $run $docs
}

# save_timings RUN DOCS: the run's timings.json into git, but part 1's testing times as git has them:
# every new machine tests part 1's models again (restore), which says nothing of the part's own time
save_timings() {
  [ -f $1/timings.json ] || return 0
  $BIN/python - "$1/timings.json" "$2/timings.json" $PART1 <<'PY'
import json, os, sys
run = json.load(open(sys.argv[1]))
old = json.load(open(sys.argv[2])) if os.path.isfile(sys.argv[2]) else {}
for name in sys.argv[3:]:
    if "test_s" in old.get(name, {}):
        run.setdefault(name, {})["test_s"] = old[name]["test_s"]
open(sys.argv[2] + ".tmp", "w").write(json.dumps(dict(sorted(run.items())), indent=2) + "\n")
os.replace(sys.argv[2] + ".tmp", sys.argv[2])
PY
}

# each tested model's metrics.json between the run and docs/ (scripts/copy_metrics.sh); part 1's two
# models are not saved: restore() brings them back from models/ (their predictions are re-made for
# the qualitative figure)
. scripts/copy_metrics.sh

save_metrics() {  # the tested models' metrics.json into git, but part 1's (restored from models/)
  copy_metrics $OUT $DOCS save $PART1 $(reused)
  copy_metrics $ABL_OUT $DOCS/ablation save $PART1
  [ -z "$LONG_OUT" ] || copy_metrics $LONG_OUT $LONG_DOCS save
}

restore() {
  local m
  for m in source charm3r; do  # part 1's models, as shipped: float16 weights, loaded into float32
    if [ ! -f $OUT/models/$m-s0/model.pt ] && [ -f $(shipped $m) ]; then
      mkdir -p $OUT/models/$m-s0
      cp $(shipped $m) $OUT/models/$m-s0/model.pt
    fi
  done
  copy_metrics $DOCS $OUT restore
  # another study's models that this one trains the same way
  m=$(reused)
  [ -z "$m" ] || copy_metrics $REUSE_DOCS $OUT restore $m
  copy_metrics $DOCS/ablation $ABL_OUT restore
  restore_timings $OUT $DOCS
  restore_timings $ABL_OUT $DOCS/ablation
  if [ -n "$LONG_OUT" ]; then
    copy_metrics $LONG_DOCS $LONG_OUT restore
    restore_timings $LONG_OUT $LONG_DOCS
  fi
}

# restore_timings RUN DOCS: the times of the parts in git; a re-test of part 1's models adds nothing
restore_timings() {
  [ ! -f $1/timings.json ] && [ -f $2/timings.json ] || return 0
  mkdir -p $1
  $BIN/python - "$2/timings.json" "$1/timings.json" $PART1 <<'PY'
import json, sys
doc = json.load(open(sys.argv[1]))
keep = {name: {k: v for k, v in entry.items() if k != "test_s" or name not in sys.argv[3:]}
        for name, entry in doc.items()}
json.dump(dict(sorted((k, v) for k, v in keep.items() if v)), open(sys.argv[2], "w"))
PY
}

ship() {  # ship METHOD: the seed-0 model in half precision with its card, once
  local dst=$(shipped $1)
  [ -f $dst ] && return 0
  $BIN/charm3r ship $OUT/models/$1-s0/model.pt --out $dst --data $DATA --title "$2" --quiet \
      --command "charm3r sweep $STUDY --out $OUT --only $1 --seeds 0" > /dev/null
}

# one part fits one session's machine (a training killed with the machine is lost): at most about
# 2.5 h of training and testing (three trainings); the ablations' Source, ground-only, offline merge and CHARM3R tests
# run with part 2, while the seed-0 ground-only model is on the machine
SWEEP="$BIN/charm3r sweep $STUDY --out $OUT --quiet"
ABLATION="$BIN/charm3r sweep $ABL_STUDY --out $ABL_OUT --models $OUT/models --quiet"
LONG="$BIN/charm3r sweep $LONG_STUDY --out $LONG_OUT --quiet"
DATA=$($BIN/python -c "import sys, yaml; print(yaml.safe_load(open(sys.argv[1]))['data'])" $STUDY)

part() {
  part_${NAME//-/_} "$1"
  report
  save_metrics
  echo "part $1 done: $(date)"
}

part_recipe() {
  case $1 in
    1) $SWEEP --only source,charm3r --seeds 0 > /dev/null
       ship source "Source (regressed depth), rendered street scenes, seed 0"
       ship charm3r "CHARM3R, rendered street scenes, seed 0" ;;
    2) $SWEEP --only ground,oracle --seeds 0 > /dev/null
       $ABLATION --only source,ground,offline_merge,charm3r > /dev/null ;;
    3) $SWEEP --only charm3r_aux,plucker,unidrive,unidrive_pp > /dev/null
       $ABLATION --only charm3r_official > /dev/null ;;
    4) $SWEEP --only augment > /dev/null
       $ABLATION --only learned > /dev/null ;;
    5) $SWEEP --only deviant,deviant_charm3r > /dev/null ;;
    6) $SWEEP --only source,charm3r,ground --seeds 1 > /dev/null ;;
    7) $SWEEP --only oracle --seeds 1 > /dev/null
       $ABLATION --only no_relu > /dev/null ;;
    8) $SWEEP --only source,charm3r,ground --seeds 2 > /dev/null ;;
    9) $SWEEP --only oracle --seeds 2 > /dev/null
       $ABLATION --only sum > /dev/null ;;
    *) echo "no part $1 (1-9)" >&2; exit 2 ;;
  esac
}

# the 0.15 m humps at 6 epochs: a training takes about 1 h 15 min to 1 h 30 min here (float32), so a
# part holds one or two (one that a session's end stops is parked and goes on on the next machine)
part_humps015() {
  case $1 in
    1) $SWEEP --only source,charm3r --seeds 0 > /dev/null
       ship source "Source (regressed depth), rendered street scenes with 0.15 m humps, seed 0"
       ship charm3r "CHARM3R, rendered street scenes with 0.15 m humps, seed 0" ;;
    2) $SWEEP --only source,charm3r --seeds 2 > /dev/null ;;  # the README's tries of these humps
    3) $SWEEP --only ground --seeds 0 > /dev/null
       $ABLATION --only source,ground,offline_merge,charm3r > /dev/null ;;
    4) $SWEEP --only oracle --seeds 0 > /dev/null ;;
    5) $SWEEP --only source,charm3r --seeds 1 > /dev/null ;;
    6) $SWEEP --only ground --seeds 1,2 > /dev/null ;;
    7) $SWEEP --only oracle --seeds 1 > /dev/null ;;
    8) $SWEEP --only oracle --seeds 2 > /dev/null ;;
    9) $SWEEP --only charm3r_aux,plucker,unidrive,unidrive_pp > /dev/null ;;
    10) $SWEEP --only augment > /dev/null ;;
    11) $SWEEP --only deviant,deviant_charm3r > /dev/null ;;
    12) $ABLATION --only learned,no_relu,sum,charm3r_official > /dev/null ;;
    13) $LONG --only oracle > /dev/null ;;  # about 1 h 40 min here (7,500 steps)
    *) echo "no part $1 (1-13)" >&2; exit 2 ;;
  esac
}

# the humps with the ground branch's own uncertainty: a training takes about 45 min here (float32)
part_humps015_row() {
  case $1 in
    1) $SWEEP --only source,charm3r --seeds 0 > /dev/null
       ship charm3r "CHARM3R with the ground branch's own uncertainty, rendered street scenes with 0.15 m humps, seed 0" ;;
    2) $SWEEP --only ground --seeds 0 > /dev/null
       $ABLATION --only source,ground,offline_merge,charm3r > /dev/null ;;
    3) $SWEEP --only charm3r --seeds 1 > /dev/null ;;
    4) $SWEEP --only charm3r,ground --seeds 2 > /dev/null ;;
    5) $SWEEP --only ground --seeds 1 > /dev/null
       $SWEEP --only charm3r_aux > /dev/null ;;
    6) $SWEEP --only deviant_charm3r > /dev/null ;;  # longer than a session: parked between them
    7) $ABLATION --only learned,no_relu > /dev/null ;;
    8) $ABLATION --only sum,charm3r_official > /dev/null ;;
    *) echo "no part $1 (1-8)" >&2; exit 2 ;;
  esac
}

# park / unpark: a training in progress between machines. One DEVIANT model trains longer than a
# session here, and a new machine comes without runs/, so `scripts/study.sh park` (the sweep stopped
# first: SIGTERM to its main process, which adds the killed training's time to timings.json) copies each unfinished
# run's resume state (last.pt: weights, Adam's moments, sampler position; log.csv; config.yaml) and
# the run's timings.json to PARKED (parked/; parked-humps015/ for that study) for git, and the tested
# models' metrics to DOCS/tests/. The next machine's `scripts/study.sh` puts them back before anything
# else (`scripts/study.sh unpark` only that) and goes on from there.
park() {
  local run rel study
  for study in $STUDY $ABL_STUDY $LONG_STUDY; do  # a running one's last.pt and log.csv would not be one step's
    pgrep -f "charm3r sweep $study " > /dev/null || continue
    echo "park: a sweep of $study is running (pgrep -af 'charm3r sweep'); stop it first: pkill -TERM -f 'charm3r sweep'" >&2
    exit 1
  done
  rm -rf $PARKED
  for run in $(printf "%s/models/* " $RUNS); do
    [ -f $run/last.pt ] && [ ! -f $run/model.pt ] || continue
    rel=${run#runs/}
    mkdir -p $PARKED/$rel
    cp $run/last.pt $run/log.csv $run/config.yaml $PARKED/$rel/
    echo "parked $rel at step $(tail -1 $run/log.csv | cut -d, -f2)"
  done
  park_timings
  save_metrics
}
# park_timings: every run folder's timings.json (OUT's, ABL_OUT's, LONG_OUT's) to PARKED once
# anything is parked (the ablations train into OUT/models, --models, but add their training time to
# ABL_OUT's); they hold the parked runs' time so far, which the next machine's training adds to
park_timings() {
  local rel
  for rel in ${RUNS//runs\//}; do
    [ -d $PARKED ] && [ -f runs/$rel/timings.json ] && mkdir -p $PARKED/$rel && cp runs/$rel/timings.json $PARKED/$rel/
  done
  return 0
}
# save: what a running sweep has finished, into git without stopping it: the tested models'
# metrics to DOCS/tests/ and, while a training is parked, the timings.json files to PARKED (so a machine
# lost before the part's end trains and tests none of them again). The part's report files wait
# for its end (report).
save() {
  local last run
  save_metrics
  for last in $PARKED/*/models/*/last.pt; do  # a parked run finished here: its parked time is spent
    [ -f "$last" ] || continue
    run=runs/$(dirname "${last#$PARKED/}")
    if [ -f $run/model.pt ]; then
      echo "save: $run has finished, so $PARKED/ is out of date (its time is in runs/*/timings.json);" \
           "the part's end saves it, or remove $PARKED/ when nothing else is parked" >&2
      exit 1
    fi
  done
  park_timings
  echo "saved the metrics of $(ls -d $DOCS/tests/*/ $DOCS/ablation/tests/*/ ${LONG_DOCS:+$LONG_DOCS/tests/*/} 2>/dev/null | wc -l) tested models to $DOCS"
}
unpark() {
  local last run
  for last in $PARKED/*/models/*/last.pt; do
    [ -f "$last" ] || continue
    run=runs/$(dirname "${last#$PARKED/}")
    [ -f $run/last.pt ] || [ -f $run/model.pt ] && continue  # this machine's own run is newer
    mkdir -p $run
    cp $(dirname "$last")/* $run/
    echo "resuming $run from parked/ (step $(tail -1 $run/log.csv | cut -d, -f2))"
  done
  for run in ${RUNS//runs\//}; do
    [ -f $PARKED/$run/timings.json ] && [ ! -f runs/$run/timings.json ] && mkdir -p runs/$run && cp $PARKED/$run/timings.json runs/$run/
  done
  return 0
}
# the whole run is read before it starts (a function), so editing this file meanwhile is safe
main() {
  case ${1:-} in
    park|unpark|save) $1; exit 0 ;;
  esac

  unpark
  restore
  # every report holds part 1's two models, whose metrics are not saved (their predictions make the
  # qualitative figure): tested again here where missing (a few minutes; skipped in seconds when done),
  # once part 1 has shipped them (before that, part 1 trains them)
  if [ -f $(shipped source) ] && [ -f $(shipped charm3r) ]; then
    $SWEEP --only source,charm3r --seeds 0 > /dev/null
  fi
  [ -d $DOCS/ablation/tests ] && $ABLATION --only source,charm3r > /dev/null
  PARTS=($(seq 1 $NPARTS))
  [ $# -gt 0 ] && PARTS=("$@")
  for n in "${PARTS[@]}"; do
    part "$n"
  done
}
main "$@"; exit $?
