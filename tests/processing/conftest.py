"""In-process Processing fixtures (pytest-qgis starts QgsApplication headless)."""

import pytest


@pytest.fixture(scope="session")
def provider(qgis_app, qgis_processing):
    from qgis.core import QgsApplication

    from rpcblock.provider import RpcBlockProvider

    registry = QgsApplication.processingRegistry()
    if registry.providerById("rpcblock") is None:
        p = RpcBlockProvider()
        assert registry.addProvider(p)
    return registry.providerById("rpcblock")


@pytest.fixture(scope="session")
def small_block(tmp_path_factory):
    from helpers import make_small_block

    return make_small_block(str(tmp_path_factory.mktemp("small_block")))


@pytest.fixture(autouse=True)
def collect_garbage():
    """Free each test's cyclic garbage while QGIS still runs: QGIS objects
    held in reference cycles (a report's figures, a run's context) crashed
    the process when pytest collected them after QGIS had exited."""
    yield
    import gc
    gc.collect()
