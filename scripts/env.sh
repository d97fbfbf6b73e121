# Environment for running rpcblock headless: source it (bash).
_rpcblock_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
export PATH="$_rpcblock_root/.venv/bin:$PATH"
export QT_QPA_PLATFORM=offscreen
export QGIS_CUSTOM_CONFIG_PATH="$_rpcblock_root/.venv/qgis-profile"
unset _rpcblock_root
# pyproj inside a venv looks for PROJ's data under the venv's prefix; point it
# at Debian's (which carries the EGM96 grid).
[ -d /usr/share/proj ] && export PROJ_DATA=/usr/share/proj
