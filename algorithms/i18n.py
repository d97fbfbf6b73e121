"""The translation of every text the user reads (Qt context "rpcblock")."""

from qgis.PyQt.QtCore import QCoreApplication


def tr(text):
    """``text`` in the user's language; translate first, then ``.format()``."""
    return QCoreApplication.translate("rpcblock", text)
