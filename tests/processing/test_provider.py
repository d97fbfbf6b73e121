"""The provider and its algorithms load and describe themselves."""

import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_provider_identity(provider):
    assert provider.id() == "rpcblock"
    assert provider.name() == "RPC Block Adjustment"
    assert provider.versionInfo() and provider.versionInfo() in provider.longName()
    ids = {a.id() for a in provider.algorithms()}
    assert "rpcblock:raytrace" in ids


def test_algorithms_have_help_and_stable_lowercase_ids(provider):
    for alg in provider.algorithms():
        assert alg.name() == alg.name().lower() and " " not in alg.name()
        assert alg.shortHelpString().strip()
        assert alg.group() and alg.groupId()
        for p in alg.parameterDefinitions():
            assert p.name() == p.name().upper(), (alg.id(), p.name())


def test_plugin_entry_point_registers_provider(qgis_app, qgis_processing):
    import importlib

    from qgis.core import QgsApplication

    pkg = importlib.import_module("rpcblock")
    plugin = pkg.classFactory(None)
    plugin.initProcessing()  # idempotent: the provider may already be there
    assert QgsApplication.processingRegistry().providerById("rpcblock") is not None


def test_qt_only_through_qgis_pyqt_and_core_without_qgis():
    """Qt6 readiness: no direct PyQt5/PyQt6 import anywhere; core never imports qgis."""
    for folder, _, files in os.walk(ROOT):
        if any(part in folder for part in (".venv", ".git", "__pycache__")):
            continue
        for name in files:
            if not name.endswith(".py"):
                continue
            path = os.path.join(folder, name)
            tree = ast.parse(open(path, encoding="utf-8").read())
            for node in ast.walk(tree):
                mods = []
                if isinstance(node, ast.Import):
                    mods = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module:
                    mods = [node.module]
                for mod in mods:
                    assert not mod.startswith(("PyQt5", "PyQt6", "sip")), (path, mod)
                    if os.sep + "core" + os.sep in path and "tests" not in path:
                        assert not mod.startswith("qgis"), (path, mod)


def test_metadata_declares_processing_and_qt6():
    import configparser
    cp = configparser.ConfigParser()
    cp.read(os.path.join(ROOT, "metadata.txt"))
    g = cp["general"]
    assert g["hasProcessingProvider"] == "yes"
    assert g["qgisMinimumVersion"] == "3.22"
    assert g["supportsQt6"].lower() in ("yes", "true")
