#!/usr/bin/env bash
# Mutation testing of one core module (not part of CI):
#   bash scripts/mutation.sh core/products/accuracy.py [more mutmut run options]
#   RPCBLOCK_MUTATION_DIR=/tmp/m RPCBLOCK_MUTATION_RETEST=1 bash scripts/mutation.sh core/products/accuracy.py
#     retests only the survivors (and the untested mutants) of the earlier
#     run kept in /tmp/m, against the repository's current tests.
#   RPCBLOCK_MUTATION_DIR=/tmp/m RPCBLOCK_MUTATION_LIST_ONLY=1 bash scripts/mutation.sh core/adjust/start.py
#     lists the mutants in /tmp/m without testing them (for scripts/mutation_sample.sh).
# Each mutant (mutmut 2: one-token changes of operators, numbers, keywords,
# names, arguments) is applied to a copy of the working tree, never to the
# repository, and the module's tests of scripts/mutation_targets.txt run
# against it; a mutant the tests pass on survives. Prints the score and the
# survivors, and writes them to mutation-report/<module>.txt.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
MODULE=${1:?usage: scripts/mutation.sh core/STAGE/MODULE.py [mutmut run options]}
shift
bash "$ROOT/scripts/setup.sh" >/dev/null
if [ ! -x "$ROOT/.venv/mutmut/bin/mutmut" ]; then
  /usr/bin/python3 -m venv "$ROOT/.venv/mutmut"
  "$ROOT/.venv/mutmut/bin/pip" install -q --disable-pip-version-check -r "$ROOT/requirements-mutation.txt"
fi
# RPCBLOCK_MUTATION_TESTS overrides the listed tests (e.g. to score an older
# test set).
tests=${RPCBLOCK_MUTATION_TESTS:-$(awk -v m="$MODULE" '$1 == m { $1 = ""; print }' \
    "$ROOT/scripts/mutation_targets.txt")}
if [ -z "$tests" ]; then
  echo "mutation: $MODULE has no line in scripts/mutation_targets.txt" >&2
  exit 2
fi
source "$ROOT/scripts/env.sh"
# The copy is the package `rpcblock` under WORK; PYTHONPATH puts it before the
# development link, so the tests import the mutated code.
# RPCBLOCK_MUTATION_DIR names a folder to keep: a run there resumes the
# untested mutants of an earlier one.
WORK=${RPCBLOCK_MUTATION_DIR:-$(mktemp -d /tmp/rpcblock-mutation.XXXXXX)}
if [ ! -f "$WORK/rpcblock/.mutmut-cache" ]; then
  mkdir -p "$WORK/rpcblock"
  tar -C "$ROOT" --exclude=./.venv --exclude=./.git --exclude=./sample-output \
      --exclude=./mutation-report --exclude=./.qgis-settings -cf - . | tar -C "$WORK/rpcblock" -xf -
fi
export RPCBLOCK_SHARED_DATA=${RPCBLOCK_SHARED_DATA:-$(cd "$ROOT/.." && pwd)/shared/data}
export PYTHONPATH="$WORK${PYTHONPATH:+:$PYTHONPATH}"
# The core tests need no QGIS application: without pytest-qgis a run starts
# in about 1.5 s instead of 2.5 s.
runner="$ROOT/.venv/bin/python -m pytest -x -q -p no:cacheprovider -p no:pytest_qgis $tests"
cd "$WORK/rpcblock"
untested() {
  "$ROOT/.venv/bin/python" -c 'import sqlite3, sys
try:
    print(sqlite3.connect(".mutmut-cache").execute(
        "SELECT count(*) FROM Mutant WHERE status = ?", ("untested",)).fetchone()[0])
except sqlite3.Error:
    print(-1)'
}
# mutmut 2's worker process has been seen to die silently mid-run, leaving
# mutmut waiting for ever: a run that makes no progress for STALL seconds is
# stopped and resumed (the mutants already tested keep their results).
STALL=${RPCBLOCK_MUTATION_STALL:-300}
status=0
if [ -n "${RPCBLOCK_MUTATION_LIST_ONLY:-}" ]; then
  # Only list the mutants in WORK's database (a runner that passes, so each
  # is applied and recorded at once, none tested): the run directory that
  # scripts/mutation_sample.sh draws a sample from, without a full run.
  "$ROOT/.venv/mutmut/bin/mutmut" run --paths-to-mutate "$MODULE" --runner true \
      --tests-dir tests --simple-output --no-progress >/dev/null 2>&1 || true
  n=$("$ROOT/.venv/bin/python" -c 'import sqlite3
print(sqlite3.connect(".mutmut-cache").execute("SELECT count(*) FROM Mutant").fetchone()[0])')
  echo "mutation: $n mutants of $MODULE listed in $WORK (none tested): score a sample with"
  echo "  bash scripts/mutation_sample.sh $WORK $MODULE N COMMIT TESTS..."
  exit 0
fi
if [ -n "${RPCBLOCK_MUTATION_RETEST:-}" ]; then
  source "$ROOT/scripts/mutation_lib.sh"
  # The mutants are those of the copy in WORK: a module changed since (even
  # in a docstring) is retested as it was.
  cmp -s "$ROOT/$MODULE" "$MODULE" || \
    echo "mutation: warning: $MODULE changed since the run in $WORK; its old copy is retested" >&2
  rm -rf tests && cp -r "$ROOT/tests" tests
  # Each survivor applied on disk, the tests run once (no baseline run per
  # mutant, as `mutmut run ID` would do), the module restored.
  cp "$MODULE" "$WORK/original.py"
  trap 'cp "$WORK/original.py" "$MODULE"' EXIT
  for id in $("$ROOT/.venv/bin/python" -c 'import sqlite3
for (i,) in sqlite3.connect(".mutmut-cache").execute(
        "SELECT id FROM Mutant WHERE status IN (?, ?)", ("bad_survived", "untested")):
    print(i)'); do
    if mutant_killed "$id" "$MODULE" "$WORK/original.py" $runner; then
      outcome=ok_killed
      echo "mutation: mutant $id killed by the current tests"
    else
      outcome=bad_survived
    fi
    "$ROOT/.venv/bin/python" -c 'import sqlite3, sys
db = sqlite3.connect(".mutmut-cache")
db.execute("UPDATE Mutant SET status = ? WHERE id = ?", (sys.argv[2], int(sys.argv[1])))
db.commit()' "$id" "$outcome"
  done
fi
for attempt in 1 2 3 4 5; do
  [ -n "${RPCBLOCK_MUTATION_RETEST:-}" ] && break
  setsid "$ROOT/.venv/mutmut/bin/mutmut" run --paths-to-mutate "$MODULE" --runner "$runner" \
      --tests-dir tests --simple-output --no-progress "$@" &
  pid=$!
  last=$(untested); since=$SECONDS
  while kill -0 "$pid" 2>/dev/null; do
    sleep 15
    now=$(untested)
    if [ "$now" != "$last" ]; then last=$now; since=$SECONDS; fi
    if [ $((SECONDS - since)) -gt "$STALL" ] && [ "$now" -gt 0 ]; then
      echo "mutation: no progress for $STALL s ($now untested); restarting mutmut" >&2
      kill -- -"$pid" 2>/dev/null || true
      break
    fi
  done
  status=0
  wait "$pid" || status=$?
  [ "$(untested)" -gt 0 ] || break
done
if [ $((status & 1)) -ne 0 ] && [ "$(untested)" -ne 0 ]; then
  echo "mutation: mutmut failed (the tests must pass on the unmutated copy)" >&2
  exit 1
fi
mkdir -p "$ROOT/mutation-report"
report="$ROOT/mutation-report/$(basename "$MODULE" .py)${RPCBLOCK_MUTATION_TAG:+-$RPCBLOCK_MUTATION_TAG}.txt"
"$ROOT/.venv/bin/python" "$ROOT/scripts/mutation_report.py" "$MODULE" > "$report"
cat "$report"
