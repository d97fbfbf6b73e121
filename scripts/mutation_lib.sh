# Shared by scripts/mutation.sh and scripts/mutation_sample.sh (sourced, in
# the folder of a mutmut run, with ROOT set):
#   mutant_killed ID MODULE ORIGINAL COMMAND...
# applies mutant ID to MODULE on disk (mutmut apply), runs COMMAND once,
# puts ORIGINAL (a copy of the unmutated module) back, and returns 0 when
# COMMAND failed (the mutant is killed), 1 when it passed, 2 when the
# mutant could not be applied.
mutant_killed() {
  local id=$1 module=$2 original=$3
  shift 3
  if ! "$ROOT/.venv/mutmut/bin/mutmut" apply "$id" >/dev/null 2>&1; then
    cp "$original" "$module"
    return 2
  fi
  local rc=0
  "$@" >/dev/null 2>&1 || rc=$?
  cp "$original" "$module"
  [ "$rc" -ne 0 ]
}
