#!/usr/bin/env bash
# Set up (idempotent) and run the main job on the bundled sample: a simulated
# TH-1-like block (generated in seconds), then the job through qgis_process.bin.
# Output: sample-output/ in the repository root.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$ROOT/scripts/setup.sh"
source "$ROOT/scripts/env.sh"
OUT="$ROOT/sample-output"
BLOCK="$OUT/th1_block"
QP=/usr/bin/qgis_process.bin
rm -rf "$OUT"
mkdir -p "$OUT"
echo "== simulating the TH-1-like sample block into $BLOCK"
# Nadir images only: the weak-convergence block (two passes ~2.7 degrees apart).
"$QP" --json run rpcblock:simulateblock -- PRESET=0 CAMERAS=1 DEMS=1 OUTPUT_FOLDER="$BLOCK" \
  > "$OUT/simulate.json"
images=()
for f in "$BLOCK"/images/*.vrt; do images+=("IMAGES=$f"); done
echo "== ray tracing the nadir images' measurements onto the SRTM-like DEM"
"$QP" --json run rpcblock:raytrace -- "${images[@]}" MEASUREMENTS="$BLOCK/measurements.csv" \
  DEM="$BLOCK/dems/srtm_like.tif" DEM_VERTICAL=0 OUTPUT="$OUT/raytraced_points.gpkg" > "$OUT/raytrace.json"
.venv/bin/python - "$OUT/raytrace.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))["results"]
print("points written:", r["N_POINTS"], " rays that missed the DEM:", r["N_FAILED"])
print("output:", r["OUTPUT"])
PY
