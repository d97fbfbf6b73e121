"""Shared fixtures (helpers live in helpers.py, importable from every test)."""

import json
import os
import sys

import numpy as np
import pytest
from helpers import Presets, SimulatedBlocks, _build_catalogue, shared

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


@pytest.fixture(scope="session")
def rpc_rasters(tmp_path_factory):
    """Dict label -> raster path, for every real RPC in ../shared/data."""
    return _build_catalogue(str(tmp_path_factory.mktemp("rpc_rasters")))


@pytest.fixture(scope="session")
def simulated():
    """The simulator's blocks, each generated once and shared by every test
    (helpers.SimulatedBlocks): ``simulated(spec, with_dems=True)`` is
    ``generate(spec, with_dems)``, with read-only arrays."""
    return SimulatedBlocks()


@pytest.fixture(scope="session")
def presets(simulated):
    """The TH-1-like and ZY-3-like presets' blocks without the fine DEM, by
    short name: ``presets["th1"]``, ``presets["zy3"]`` (helpers.Presets)."""
    return Presets(simulated)


@pytest.fixture(scope="session")
def oracle():
    return json.load(open(shared("gdal_autotest", "gdal_rpc_oracle_cases.json")))


@pytest.fixture
def rng():
    return np.random.default_rng(20181)


def pytest_addoption(parser):
    parser.addoption("--full", action="store_true", default=False,
                     help="also run the slow checks (marked 'slow'; scripts/test.sh --full)")
    parser.addoption("--hide-highspy", action="store_true", default=False,
                     help="run as on a plain QGIS install: highspy cannot be imported, in "
                          "this process and in the qgis_process runs it starts")


HIDDEN_HIGHSPY = os.path.join(os.path.dirname(__file__), "no_highspy")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: slower checks, run with --full")
    config.addinivalue_line("markers", "highspy: needs highspy itself (skipped without it)")
    if config.getoption("--hide-highspy"):
        sys.modules["highspy"] = None                 # import highspy -> ImportError
        os.environ["PYTHONPATH"] = os.pathsep.join(
            p for p in (HIDDEN_HIGHSPY, os.environ.get("PYTHONPATH")) if p)


def pytest_collection_modifyitems(config, items):
    from rpcblock.core.adjust.lp import highspy_available
    if not highspy_available():
        no = pytest.mark.skip(reason="highspy is not installed (or hidden by --hide-highspy)")
        for item in items:
            if "highspy" in item.keywords:
                item.add_marker(no)
    if config.getoption("--full"):
        return
    skip = pytest.mark.skip(reason="slow check: run scripts/test.sh --full")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


_EXIT = {"status": 0}


def pytest_sessionfinish(session, exitstatus):
    _EXIT["status"] = int(exitstatus)


@pytest.hookimpl(tryfirst=True)
def pytest_unconfigure(config):
    """End the test process here, with pytest's exit status, once the
    results are reported. After pytest-qgis has shut QGIS down, Python's
    final garbage collection can still meet QGIS objects held by the
    tracebacks of errors raised inside algorithms, and crashes (exit 139)
    although every test passed; qgis_process and the desktop exit cleanly
    on the same runs (checked), so this is a teardown matter of the test
    process alone."""
    import sys
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(_EXIT["status"])
