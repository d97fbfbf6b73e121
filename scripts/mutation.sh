#!/usr/bin/env bash
# Mutation testing of one core module (not part of CI):
#   bash scripts/mutation.sh core/accuracy.py [more mutmut run options]
# Each mutant (mutmut 2: one-token changes of operators, numbers, keywords,
# names, arguments) is applied to a copy of the working tree, never to the
# repository, and the module's tests of scripts/mutation_targets.txt run
# against it; a mutant the tests pass on survives. Prints the score and the
# survivors, and writes them to mutation-report/<module>.txt.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
MODULE=${1:?usage: scripts/mutation.sh core/MODULE.py [mutmut run options]}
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
WORK=${RPCBLOCK_MUTATION_DIR:-$(mktemp -d /tmp/rpcblock-mutation.XXXXXX)}
mkdir -p "$WORK/rpcblock"
tar -C "$ROOT" --exclude=./.venv --exclude=./.git --exclude=./sample-output \
    --exclude=./mutation-report -cf - . | tar -C "$WORK/rpcblock" -xf -
export RPCBLOCK_SHARED_DATA=${RPCBLOCK_SHARED_DATA:-$(cd "$ROOT/.." && pwd)/shared/data}
export PYTHONPATH="$WORK${PYTHONPATH:+:$PYTHONPATH}"
runner="$ROOT/.venv/bin/python -m pytest -x -q -p no:cacheprovider $tests"
cd "$WORK/rpcblock"
status=0
"$ROOT/.venv/mutmut/bin/mutmut" run --paths-to-mutate "$MODULE" --runner "$runner" \
    --tests-dir tests --simple-output --no-progress "$@" || status=$?
if [ $((status & 1)) -ne 0 ]; then
  echo "mutation: mutmut failed (the tests must pass on the unmutated copy)" >&2
  exit 1
fi
mkdir -p "$ROOT/mutation-report"
report="$ROOT/mutation-report/$(basename "$MODULE" .py)${RPCBLOCK_MUTATION_TAG:+-$RPCBLOCK_MUTATION_TAG}.txt"
"$ROOT/.venv/bin/python" "$ROOT/scripts/mutation_report.py" "$MODULE" > "$report"
cat "$report"
