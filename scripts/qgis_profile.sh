# Sourced by setup.sh and desktop_check.sh: qgis_profile DIR PLUGIN makes DIR a
# QGIS profile root (QGIS_CUSTOM_CONFIG_PATH) whose default profile has the
# checkout PLUGIN linked as the rpcblock plugin and enabled. Idempotent.
qgis_profile() {
  local prof="$1/profiles/default"
  mkdir -p "$prof/python/plugins" "$prof/QGIS"
  ln -sfn "$2" "$prof/python/plugins/rpcblock"
  if ! grep -q '^rpcblock=true' "$prof/QGIS/QGIS3.ini" 2>/dev/null; then
    printf '[PythonPlugins]\nrpcblock=true\n' >> "$prof/QGIS/QGIS3.ini"
  fi
}
