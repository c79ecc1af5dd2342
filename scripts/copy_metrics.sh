# Sourced by scripts/study.sh and scripts/cpu_era.sh: the tested models' metrics.json between a run
# folder and its copy in git, so that a new machine (runs/ gone) does not train a part again.
#
# copy_metrics FROM TO save|restore [MODEL...]: each FROM/tests/<model>/height<dh>/metrics.json to
# the same place under TO/tests/. save (a run into docs/): every one but those of the MODELs named;
# restore (docs/ into a run): those the run lacks (of the MODELs named only, when any are).
copy_metrics() {
  [ -d $1/tests ] || return 0
  local from=$1 to=$2 mode=$3 f rel
  shift 3
  for f in $from/tests/*/height*/metrics.json; do
    rel=${f#$from/tests/}
    if [ $mode = save ]; then
      [[ " $* " == *" ${rel%%/*} "* ]] && continue
    elif [ -f $to/tests/$rel ] || { [ $# -gt 0 ] && [[ " $* " != *" ${rel%%/*} "* ]]; }; then
      continue
    fi
    mkdir -p $to/tests/$(dirname $rel)
    cp $f $to/tests/$rel
  done
}
