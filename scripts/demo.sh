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
echo "== geo-positioning the weak-convergence block: adaptive method (default), 8 GCPs, SRTM-like DEM"
"$QP" --json run rpcblock:geoposition -- "${images[@]}" MEASUREMENTS="$BLOCK/measurements.csv" \
  GCPS="$BLOCK/gcps.gpkg" CHECKPOINTS="$BLOCK/checkpoints.gpkg" DEM="$BLOCK/dems/srtm_like.tif" \
  DEM_VERTICAL=0 DEM_SIGMA=5 OUTPUT_POINTS="$OUT/points.gpkg" \
  OUTPUT_IMAGES="$OUT/images.csv" OUTPUT_RESIDUALS="$OUT/residuals.csv" \
  OUTPUT_RPC_FOLDER="$OUT/refined_rpc" OUTPUT_REPORT="$OUT/report.html" > "$OUT/geoposition.json"
.venv/bin/python - "$OUT/geoposition.json" "$BLOCK/block.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))["results"]
b = json.load(open(sys.argv[2]))
print(f"check points: {r['N_CHECK']}   converged: {bool(r['CONVERGED'])} after {r['ITERATIONS']} iterations")
print(f"RMS X {r['RMS_X']:.2f} m   Y {r['RMS_Y']:.2f} m   plane {r['RMS_PLANE']:.2f} m   height {r['RMS_Z']:.2f} m")
print(f"(nadir GSD 5 m; SRTM-like DEM RMS error at the block's points {b['dems']['srtm_like']['rms_error_at_points_m']:.2f} m; "
      f"image residual RMS {r['RMS_PX']:.2f} px; sigma0 {r['SIGMA0']:.2f})")
print(f"estimated sigmas: tie points {r['SIGMA_PX']:.3f} px, DEM heights {r['SIGMA_DEM_M']:.2f} m; "
      f"DEM correction applied {r['DEM_BIAS_M']:.2f} m")
print("outputs:", r["OUTPUT_POINTS"], r["OUTPUT_IMAGES"], r["OUTPUT_RESIDUALS"])
print("refined RPCs:", r["OUTPUT_RPC_FOLDER"], " report:", r["OUTPUT_REPORT"])
PY
