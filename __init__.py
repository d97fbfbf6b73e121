"""rpcblock: QGIS Processing plugin for the block adjustment of RPC satellite images."""


def classFactory(iface):  # noqa: N802 (QGIS plugin entry point)
    """Entry point QGIS calls; ``iface`` is None under qgis_process."""
    from .plugin import RpcBlockPlugin

    return RpcBlockPlugin(iface)
