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


@pytest.fixture(scope="session")
def nadir_block(provider, tmp_path_factory):
    """The TH-1-like preset's nadir scenes with the SRTM-like DEM, written
    once by rpcblock:simulateblock: paths of the folder, the images, the
    measurements, the GCPs, the check points and the DEM. Shared: the tests
    only read it (the guards' tests check that no run writes beside its
    inputs)."""
    import os

    import processing
    folder = str(tmp_path_factory.mktemp("th1") / "th1_nadir")
    processing.run("rpcblock:simulateblock", {"PRESET": 0, "CAMERAS": [1], "DEMS": [1],
                                              "OUTPUT_FOLDER": folder})
    images = sorted(os.path.join(folder, "images", n)
                    for n in os.listdir(os.path.join(folder, "images")))
    return {"folder": folder, "images": images,
            "measurements": os.path.join(folder, "measurements.csv"),
            "gcps": os.path.join(folder, "gcps.gpkg"),
            "checkpoints": os.path.join(folder, "checkpoints.gpkg"),
            "dem": os.path.join(folder, "dems", "srtm_like.tif")}


@pytest.fixture(autouse=True)
def collect_garbage():
    """Free each test's cyclic garbage while QGIS still runs: QGIS objects
    held in reference cycles (a report's figures, a run's context) crashed
    the process when pytest collected them after QGIS had exited."""
    yield
    import gc
    gc.collect()
