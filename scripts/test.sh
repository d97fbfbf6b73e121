#!/usr/bin/env bash
# Set up (idempotent) and run the whole test suite. Extra arguments go to pytest;
# --full also runs the slow checks (tests marked "slow").
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$ROOT/scripts/setup.sh"
source "$ROOT/scripts/env.sh"
cd "$ROOT"
exec .venv/bin/python -m pytest tests "$@"
