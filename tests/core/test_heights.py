"""Units and datums of the GCP heights against the DEM
(core/data/heights.py, issue 29 item 4): errors that name the option to
set, a warning when both datums were stated, and a warning without a geoid
grid (the datum cannot be told then)."""

import numpy as np
import pytest
from rpcblock.core.data import heights as hc
from rpcblock.core.geometry.dem import Dem, VerticalReference, geoid_undulation

LON0, LAT0 = 125.6, 39.8          # Pyongyang: EGM96 undulation about +19 m


@pytest.fixture(scope="module")
def dem():
    z = 100.0 + 20.0 * np.add.outer(np.linspace(0, 1, 50), np.linspace(0, 1, 50))
    return Dem(heights=z, geotransform=(LON0, 0.002, 0.0, LAT0 + 0.1, 0.0, -0.002),
               crs_wkt="")


@pytest.fixture(scope="module")
def gcps(dem):
    rng = np.random.default_rng(4)
    lon = LON0 + rng.uniform(0.01, 0.09, 8)
    lat = LAT0 + rng.uniform(0.01, 0.09, 8)
    h = dem.sample(lon, lat) + rng.normal(0.0, 0.5, 8)
    return {f"G{k}": (lon[k], lat[k], h[k]) for k in range(8)}


def _with(gcps, change):
    return {p: (x, y, change(x, y, h)) for p, (x, y, h) in gcps.items()}


def test_clean_heights_pass(dem, gcps):
    assert hc.check_survey_heights(gcps, dem, 5.0) == hc.HeightCheck()


def test_feet_and_geoid_heights_are_errors_naming_the_option(dem, gcps):
    feet = hc.check_survey_heights(_with(gcps, lambda x, y, h: h / hc.FOOT), dem, 5.0)
    assert feet.errors and "GCP_HEIGHT_UNIT" in feet.errors[0]
    n = lambda x, y: float(geoid_undulation(x, y, VerticalReference.EGM96))  # noqa: E731
    above = hc.check_survey_heights(_with(gcps, lambda x, y, h: h - n(x, y)), dem, 5.0)
    assert above.errors and "Set GCP_VERTICAL" in above.errors[0]
    stated = hc.check_survey_heights(_with(gcps, lambda x, y, h: h - n(x, y)), dem, 5.0,
                                     dem_stated=True, survey_stated=True)
    assert not stated.errors and "Both datums were stated" in stated.warnings[0]
    # A DEM offset of a third of the undulation is not a datum mix-up.
    offset = hc.check_survey_heights(_with(gcps, lambda x, y, h: h - n(x, y) / 3.0), dem, 5.0)
    assert not offset.errors and not offset.warnings


def test_without_a_geoid_grid_the_datum_is_a_warning(dem, gcps, monkeypatch):
    monkeypatch.setattr(hc, "local_undulation", lambda lon, lat: (None, ""))
    r = hc.check_survey_heights(_with(gcps, lambda x, y, h: h - 40.0), dem, 5.0)
    assert not r.errors and "PROJ has no geoid grid" in r.warnings[0]
