#!/usr/bin/env bash
# Open every rpcblock dialog in the QGIS desktop under a virtual display, validate
# the shipped models, and save screenshots: OUT (default /tmp/rpcblock-desktop)
# receives report.json and one PNG per algorithm. A second argument, the adjusted
# points of a run (e.g. sample-output/points.gpkg), adds styled_result.png; a third,
# a block folder simulateblock wrote, runs the shipped model from its dialog; a fourth,
# ../shared/data/shareloc, runs the matched-tie-point model on the real Ventoux pair.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
OUT=$(realpath -m "${1:-/tmp/rpcblock-desktop}")
command -v xvfb-run >/dev/null || apt-get install -y -q xvfb xauth >/dev/null
# A throwaway profile with this checkout linked as the plugin (a copy of
# .venv's profile would point at the path setup.sh saw, which a chroot that
# mounts the checkout elsewhere does not have).
PROFILE=$(mktemp -d)
source "$ROOT/scripts/qgis_profile.sh"
qgis_profile "$PROFILE" "$ROOT"
rm -rf "$OUT"
unset QT_QPA_PLATFORM
RPCBLOCK_DESKTOP_POINTS=${2:-} RPCBLOCK_DESKTOP_BLOCK=${3:-} RPCBLOCK_DESKTOP_REAL=${4:-} RPCBLOCK_DESKTOP_OUT="$OUT" QGIS_CUSTOM_CONFIG_PATH="$PROFILE" timeout 300 \
  xvfb-run -a -s "-screen 0 1600x1200x24" qgis --noversioncheck --nologo \
  --code "$ROOT/scripts/desktop_check.py" >/dev/null 2>&1 || true
rm -rf "$PROFILE"
test -f "$OUT/report.json" && echo "$OUT/report.json"
