#!/usr/bin/env bash
# Score a seeded sample of a module's mutants against the tests of an older
# commit (how the "before" scores of bundle, export and l1 were measured):
#   bash scripts/mutation_sample.sh RUN_DIR core/STAGE/MODULE.py N COMMIT PYTEST_ARGS...
# RUN_DIR is a run of scripts/mutation.sh (its RPCBLOCK_MUTATION_DIR), finished
# or made with RPCBLOCK_MUTATION_LIST_ONLY=1 (the mutants listed, none tested);
# it is copied, the copy's tests are replaced by COMMIT's, and N mutants
# drawn with random.Random(2026) are applied one by one (mutmut apply) and
# the tests run once against each. Prints each mutant's outcome and the count.
# RPCBLOCK_MUTATION_LINES=FROM-TO[,FROM-TO...] (line numbers of MODULE, 1-based,
# inclusive: a function's def to its last line) draws only from the mutants on
# those lines (N at least their count scores all of them).
set -u
RUN=${1:?usage: mutation_sample.sh RUN_DIR core/STAGE/MODULE.py N COMMIT PYTEST_ARGS...}
MODULE=$2; N=$3; COMMIT=$4
shift 4
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
WORK=$(mktemp -d /tmp/rpcblock-sample.XXXXXX)
cp -r "$RUN/rpcblock" "$WORK/rpcblock"
cd "$WORK/rpcblock"
rm -rf tests && git -C "$ROOT" archive "$COMMIT" tests | tar -x -C .
cp "$MODULE" "$WORK/original.py"
source "$ROOT/scripts/env.sh"
export PYTHONPATH="$WORK${PYTHONPATH:+:$PYTHONPATH}"
export RPCBLOCK_SHARED_DATA=${RPCBLOCK_SHARED_DATA:-$(cd "$ROOT/.." && pwd)/shared/data}
ids=$("$ROOT/.venv/bin/python" -c 'import sqlite3, random, sys
spans = [tuple(map(int, s.split("-"))) for s in sys.argv[2].split(",") if s]
# mutmut numbers the lines from 0.
rows = sqlite3.connect(".mutmut-cache").execute(
    "SELECT Mutant.id, Line.line_number FROM Mutant JOIN Line ON Mutant.line = Line.id")
ids = sorted(i for i, n in rows if not spans or any(a <= n + 1 <= b for a, b in spans))
random.Random(2026).shuffle(ids)
print(" ".join(map(str, sorted(ids[:int(sys.argv[1])]))))' "$N" "${RPCBLOCK_MUTATION_LINES:-}")
source "$ROOT/scripts/mutation_lib.sh"
killed=0; tested=0
for id in $ids; do
  outcome=0
  mutant_killed "$id" "$MODULE" "$WORK/original.py" \
      "$ROOT/.venv/bin/python" -m pytest -x -q -p no:cacheprovider -p no:pytest_qgis "$@" \
      || outcome=$?
  case $outcome in
    0) echo "$id killed"; killed=$((killed + 1)); tested=$((tested + 1)) ;;
    1) echo "$id survived"; tested=$((tested + 1)) ;;
  esac
done
rm -rf "$WORK"
echo "sample of $MODULE: $killed of $tested killed"
