"""The rpcblock Processing provider."""

import configparser
import os

from qgis.core import QgsProcessingProvider
from qgis.PyQt.QtGui import QIcon

PROVIDER_ID = "rpcblock"
PLUGIN_DIR = os.path.dirname(os.path.abspath(__file__))


def plugin_version() -> str:
    """The version written once, in metadata.txt."""
    parser = configparser.ConfigParser(interpolation=None)
    parser.read(os.path.join(PLUGIN_DIR, "metadata.txt"), encoding="utf-8")
    return parser.get("general", "version", fallback="unknown")


class RpcBlockProvider(QgsProcessingProvider):
    """Provider id ``rpcblock``, display name "RPC Block Adjustment"."""

    def id(self):
        return PROVIDER_ID

    def name(self):
        return self.tr("RPC Block Adjustment")

    def longName(self):  # noqa: N802 (QGIS API)
        return self.tr("RPC Block Adjustment") + " " + plugin_version()

    def versionInfo(self):  # noqa: N802 (QGIS API)
        return plugin_version()

    def icon(self):
        return QIcon(os.path.join(PLUGIN_DIR, "icons", "rpcblock.svg"))

    def loadAlgorithms(self):  # noqa: N802 (QGIS API)
        from .algorithms import all_algorithms

        for alg in all_algorithms():
            self.addAlgorithm(alg)
