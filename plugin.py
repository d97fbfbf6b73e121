"""Plugin object: registers the Processing provider."""

from qgis.core import QgsApplication

from .provider import PROVIDER_ID, RpcBlockProvider


class RpcBlockPlugin:
    """Adds the rpcblock provider to the Processing registry.

    ``initProcessing`` is what qgis_process calls; the desktop calls
    ``initGui`` as well, which does the same (the provider is added once).
    """

    def __init__(self, iface):
        self.iface = iface
        self.provider = None

    def initProcessing(self):  # noqa: N802 (QGIS API)
        registry = QgsApplication.processingRegistry()
        if registry.providerById(PROVIDER_ID) is None:
            self.provider = RpcBlockProvider()
            registry.addProvider(self.provider)

    def initGui(self):  # noqa: N802 (QGIS API)
        self.initProcessing()

    def unload(self):
        if self.provider is not None:
            QgsApplication.processingRegistry().removeProvider(self.provider)
            self.provider = None
