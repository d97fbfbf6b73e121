#!/usr/bin/env bash
# Idempotent set-up of a development machine (Debian 12, as root):
#   Debian packages -> .venv (system site packages) -> pinned PyPI packages ->
#   importable package link -> throwaway QGIS profile with the plugin enabled.
# Each step is skipped when already done. Source scripts/env.sh afterwards.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"

PKGS="qgis python3-qgis qgis-providers gdal-bin python3-gdal python3-pyproj python3-scipy
python3-numpy python3-matplotlib python3-venv python3-pip proj-data python3-opencv"
missing=""
for p in $PKGS; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  echo "setup: installing Debian packages:$missing"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv from /usr/bin/python3 with system site packages"
  /usr/bin/python3 -m venv --system-site-packages .venv
fi

stamp=.venv/.requirements.sha256
want=$(sha256sum requirements-dev.txt | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup: installing pinned PyPI packages"
  .venv/bin/pip install -q --disable-pip-version-check -r requirements-dev.txt
  echo "$want" > "$stamp"
fi

# The repository root is the plugin folder; make it importable as `rpcblock`
# whatever the clone's folder is called.
mkdir -p .venv/pkgroot
ln -sfn "$ROOT" .venv/pkgroot/rpcblock
site=$(.venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
echo "$ROOT/.venv/pkgroot" > "$site/rpcblock-dev.pth"

# Throwaway QGIS profile with the plugin linked and enabled.
source "$ROOT/scripts/qgis_profile.sh"
qgis_profile .venv/qgis-profile "$ROOT"
echo "setup: ready (source scripts/env.sh to use qgis_process.bin with this profile)"
