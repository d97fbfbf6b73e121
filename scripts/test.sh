#!/usr/bin/env bash
# Set up (idempotent) and run the whole test suite. Extra arguments go to pytest;
# --full also runs the slow checks (tests marked "slow"). The tests run in one
# worker process per core (pytest-xdist), each test file in one worker so that
# its module fixtures are built once; RPCBLOCK_TEST_WORKERS=0 runs them in this
# process.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$ROOT/scripts/setup.sh"
source "$ROOT/scripts/env.sh"
cd "$ROOT"
workers=${RPCBLOCK_TEST_WORKERS:-auto}
if [ "$workers" = 0 ]; then
  exec .venv/bin/python -m pytest tests "$@"
fi
exec .venv/bin/python -m pytest tests -n "$workers" --dist loadfile "$@"
