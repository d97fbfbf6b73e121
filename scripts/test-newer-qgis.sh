#!/usr/bin/env bash
# Run the test suite on a newer QGIS: Debian 13 (trixie) in a chroot, with
# QGIS, GDAL, numpy 2, scipy, pyproj and OpenCV from Debian's packages only,
# so without highspy, as a plain QGIS install has it. Not part of CI.
#
#   bash scripts/test-newer-qgis.sh [pytest arguments]     (as root)
#
# The chroot is built once with debootstrap into $RPCBLOCK_CHROOT
# (default /var/tmp/rpcblock-trixie, about 2.5 GB) and reused afterwards.
# The repository and ../shared are bind-mounted read-write at
# /rpcblock/main and /rpcblock/shared for the run and unmounted at the end.
# The only package from PyPI is the test harness pytest-qgis, which Debian
# does not package; it goes into a venv inside the chroot, never into the
# repository's .venv. Without arguments the whole quick suite runs
# (tests/, as scripts/test.sh does); --full and file names pass through.
# numpy 2's deprecation of array-to-scalar conversions is an error here, so
# that code which numpy 3 would break fails now.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
SHARED=${RPCBLOCK_SHARED_DATA:-$(dirname "$ROOT")/shared/data}
CHROOT=${RPCBLOCK_CHROOT:-/var/tmp/rpcblock-trixie}
SUITE=trixie
MIRROR=${RPCBLOCK_DEBIAN_MIRROR:-http://deb.debian.org/debian}
PKGS="qgis python3-qgis qgis-providers gdal-bin python3-gdal python3-pyproj python3-scipy
python3-numpy python3-matplotlib python3-opencv proj-data python3-venv python3-pip
python3-pytest python3-pytest-xdist python3-hypothesis ca-certificates"
PYPI_HARNESS="pytest-qgis==5.0.2"

if [ "$(id -u)" != 0 ]; then
  echo "test-newer-qgis: needs root (debootstrap, chroot, mount)" >&2
  exit 2
fi
[ -d "$SHARED" ] || { echo "test-newer-qgis: shared data $SHARED is missing" >&2; exit 2; }

if [ ! -x "$CHROOT/usr/bin/apt-get" ]; then
  command -v debootstrap >/dev/null || {
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends debootstrap
  }
  echo "test-newer-qgis: debootstrap $SUITE into $CHROOT"
  debootstrap --variant=minbase "$SUITE" "$CHROOT" "$MIRROR"
fi

mounted=()
cleanup() {
  local i
  for (( i=${#mounted[@]}-1; i>=0; i-- )); do umount -l "${mounted[$i]}" 2>/dev/null || true; done
}
trap cleanup EXIT
bind() {    # bind SOURCE TARGET-inside-the-chroot
  mkdir -p "$CHROOT$2"
  mount --bind "$1" "$CHROOT$2"
  mounted+=("$CHROOT$2")
}
mkdir -p "$CHROOT/proc"
mount -t proc proc "$CHROOT/proc"; mounted+=("$CHROOT/proc")
bind /dev /dev
bind /dev/shm /dev/shm 2>/dev/null || true
cp /etc/resolv.conf "$CHROOT/etc/resolv.conf"

in_chroot() { chroot "$CHROOT" /usr/bin/env -i HOME=/root PATH=/usr/sbin:/usr/bin:/sbin:/bin \
  LANG=C.UTF-8 "$@"; }

stamp=/var/lib/rpcblock-packages
want=$(echo "$PKGS $PYPI_HARNESS" | sha256sum | cut -d' ' -f1)
if [ "$(cat "$CHROOT$stamp" 2>/dev/null)" != "$want" ]; then
  echo "test-newer-qgis: installing QGIS and the stack from Debian $SUITE"
  in_chroot apt-get update -qq
  # shellcheck disable=SC2086
  in_chroot env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $PKGS
  in_chroot python3 -m venv --system-site-packages /opt/rpcblock-venv
  # pip inside trusts what this machine's pip trusts (a proxy's own CA, say).
  host_ca=${PIP_CERT:-${SSL_CERT_FILE:-/etc/ssl/certs/ca-certificates.crt}}
  cp "$host_ca" "$CHROOT/etc/rpcblock-host-ca.crt"
  in_chroot /opt/rpcblock-venv/bin/pip install -q --disable-pip-version-check --no-deps \
    --cert /etc/rpcblock-host-ca.crt "$PYPI_HARNESS"
  echo "$want" > "$CHROOT$stamp"
fi

bind "$ROOT" /rpcblock/main
bind "$SHARED" /rpcblock/shared/data
# The plugin importable as `rpcblock` from the chroot's venv.
in_chroot sh -c 'mkdir -p /opt/rpcblock-pkgroot && ln -sfn /rpcblock/main /opt/rpcblock-pkgroot/rpcblock &&
  echo /opt/rpcblock-pkgroot > "$(/opt/rpcblock-venv/bin/python -c "import sysconfig; print(sysconfig.get_paths()[\"purelib\"])")/rpcblock-dev.pth"'

echo "test-newer-qgis: versions in the chroot"
in_chroot env PROJ_DATA=/usr/share/proj /opt/rpcblock-venv/bin/python - <<'EOF'
import sys, numpy, scipy, pyproj, cv2
from osgeo import gdal
from qgis.core import Qgis
try:
    import highspy  # noqa: F401
    hs = "installed"
except ImportError:
    hs = "absent"
print(f"  QGIS {Qgis.QGIS_VERSION}, Python {sys.version.split()[0]}, numpy {numpy.__version__}, "
      f"scipy {scipy.__version__}, GDAL {gdal.__version__}, pyproj {pyproj.__version__}, "
      f"OpenCV {cv2.__version__}, highspy {hs}")
EOF

[ $# -gt 0 ] || set -- tests
in_chroot env QT_QPA_PLATFORM=offscreen PROJ_DATA=/usr/share/proj \
  PATH=/opt/rpcblock-venv/bin:/usr/sbin:/usr/bin:/sbin:/bin \
  sh -c 'cd /rpcblock/main && exec python -m pytest -p no:cacheprovider -n auto --dist loadfile \
    -W "error:Conversion of an array with ndim:DeprecationWarning" "$@"' \
  pytest "$@"
