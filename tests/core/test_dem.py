"""DEM sampling, CRSs, nodata and vertical datums."""

import numpy as np
import pytest
from rpcblock.core.errors import DemError
from rpcblock.core.geometry.dem import Dem, VerticalReference, geoid_undulation, write_geotiff

# NGA's EGM96 test points (spherical-harmonic values, metres). PROJ's 15' grid
# interpolates them to a few centimetres.
EGM96_POINTS = [(38.6281550, -90.2208450, -31.628), (-14.6212170, -54.9788860, -2.969),
                (46.8743190, 102.4487290, -43.575), (-23.6174460, 133.8747120, 15.871),
                (38.6254730, -0.0005000, 50.066), (-0.4667440, 0.0023000, 17.329)]


def test_egm96_undulation_matches_nga_test_points():
    lat, lon, n = (np.array(v) for v in zip(*EGM96_POINTS))
    assert np.abs(geoid_undulation(lon, lat, VerticalReference.EGM96) - n).max() < 0.1


def test_missing_geoid_grid_fails_loudly():
    # Debian's proj-data has no EGM2008 grid: a zero shift must never be applied silently.
    import pyproj
    from pyproj.transformer import TransformerGroup
    if TransformerGroup("EPSG:4326+3855", "EPSG:4979").best_available:
        pytest.skip(f"EGM2008 grid present in {pyproj.datadir.get_data_dir()}: this test needs "
                    "a machine without it (PROJ_DATA pointing at Debian's proj-data only)")
    with pytest.raises(DemError, match="EGM2008 geoid grid is not available"):
        geoid_undulation([0.0], [0.0], VerticalReference.EGM2008)


def _grid(tmp_path, name, z, gt, epsg=4326, nodata=-32768.0):
    path = str(tmp_path / name)
    write_geotiff(path, z, gt, epsg=epsg, nodata=nodata)
    return path


def test_bilinear_between_cell_centres(tmp_path):
    z = np.array([[0.0, 10.0], [20.0, 30.0]])
    dem = Dem.open(_grid(tmp_path, "a.tif", z, (10.0, 1.0, 0, 50.0, 0, -1.0)))
    # Centres at lon 10.5/11.5, lat 49.5/48.5.
    assert dem.sample([10.5], [49.5])[0] == pytest.approx(0.0)
    assert dem.sample([11.0], [49.0])[0] == pytest.approx(15.0)
    assert dem.sample([11.25], [49.5])[0] == pytest.approx(7.5)
    # Outer half cell: clamped, not extrapolated; beyond the raster: NaN.
    assert dem.sample([10.1], [49.9])[0] == pytest.approx(0.0)
    assert np.isnan(dem.sample([9.9], [49.5])[0])
    h, dlon, dlat = dem.sample_with_gradient([11.0], [49.0])
    assert dlon[0] == pytest.approx(10.0) and dlat[0] == pytest.approx(-20.0)


def test_nodata_is_never_interpolated_by_the_sampler(tmp_path):
    """Sampling makes no height up next to nodata (missing cover); holes
    are filled once, on loading, and counted."""
    z = np.array([[0.0, 10.0, 10.0], [20.0, np.nan, 30.0], [5.0, 5.0, 5.0]])
    grid = Dem(heights=z.copy(), geotransform=(0.0, 1.0, 0, 3.0, 0, -1.0), crs_wkt="")
    assert np.isnan(grid.sample([1.0], [2.0])[0])      # neighbour is nodata
    dem = Dem.open(_grid(tmp_path, "n.tif", z, (0.0, 1.0, 0, 3.0, 0, -1.0)))
    assert dem.filled_cells == 1 and 5.0 < dem.heights[1, 1] < 30.0
    assert np.isfinite(dem.sample([0.5], [2.5])[0])   # exact centre of a valid cell
    near = Dem.open(dem.path, interpolation="nearest")
    assert near.sample([0.2], [2.8])[0] == 0.0


def test_projected_dem_is_sampled_in_its_crs(tmp_path):
    from pyproj import Transformer

    # A plane in UTM 33N: h = 0.01 * easting offset.
    x0, y0 = 500000.0, 4640000.0
    cols, rows = 50, 40
    X = x0 + (np.arange(cols) + 0.5) * 30.0
    z = np.tile(0.01 * (X - x0), (rows, 1))
    dem = Dem.open(_grid(tmp_path, "utm.tif", z, (x0, 30.0, 0, y0, 0, -30.0), epsg=32633))
    t = Transformer.from_crs(32633, 4326, always_xy=True)
    lon, lat = t.transform(x0 + 700.0, y0 - 500.0)
    assert dem.sample([lon], [lat])[0] == pytest.approx(7.0, abs=1e-6)
    lon0, lat0, lon1, lat1 = dem.bounds_lonlat
    assert lon0 < lon < lon1 and lat0 < lat < lat1


def test_egm96_dem_becomes_ellipsoidal(tmp_path):
    z = np.full((20, 20), 100.0)
    path = _grid(tmp_path, "g.tif", z, (0.0, 0.05, 0, 1.0, 0, -0.05))
    ell = Dem.open(path)
    geo = Dem.open(path, VerticalReference.EGM96)
    lon, lat = np.array([0.3, 0.7]), np.array([0.4, 0.6])
    n = geoid_undulation(lon, lat, VerticalReference.EGM96)
    assert np.allclose(geo.sample(lon, lat) - ell.sample(lon, lat), n, atol=0.02)
    assert np.all(np.abs(n) > 10)  # ~17 m in the Gulf of Guinea


def test_bad_dem_inputs(tmp_path):
    with pytest.raises(DemError, match="does not exist"):
        Dem.open(str(tmp_path / "nope.tif"))
    path = _grid(tmp_path, "all_nodata.tif", np.full((3, 3), np.nan), (0, 1, 0, 3, 0, -1))
    with pytest.raises(DemError, match="no valid height"):
        Dem.open(path)


def test_holes_are_interpolated_and_missing_cover_is_left(tmp_path):
    """A plane with an enclosed hole and nodata along one edge: the hole
    is filled close to the plane (the interpolation's error on a plane,
    against 50 m of relief across the hole), the edge stays nodata."""
    from rpcblock.core.geometry.dem import Dem, write_geotiff
    rows, cols = np.mgrid[0:60, 0:80]
    plane = 100.0 + 2.0 * cols + 1.0 * rows
    z = plane.copy()
    z[20:30, 30:45] = np.nan          # a hole
    z[:, :5] = np.nan                 # missing cover at the west edge
    path = str(tmp_path / "holes.tif")
    write_geotiff(path, z, (10.0, 0.001, 0.0, 45.0, 0.0, -0.001))
    dem = Dem.open(path)
    assert dem.filled_cells == 150
    filled = dem.heights[20:30, 30:45]
    # Baseline: the nearest valid height, 6.5 m off the plane at worst here.
    from scipy import ndimage
    hole = np.zeros_like(z, bool)
    hole[20:30, 30:45] = True
    _, (ri, ci) = ndimage.distance_transform_edt(hole, return_indices=True)
    nearest = np.max(np.abs(plane[ri, ci] - plane)[hole])
    err = np.max(np.abs(filled - plane[20:30, 30:45]))
    assert np.all(np.isfinite(filled)) and err < nearest, (err, nearest)
    assert np.all(np.isnan(dem.heights[:, :5]))
    assert dem.fallback_height == pytest.approx(np.nanmedian(dem.heights), abs=1e-9)


def test_auto_vertical_reference(tmp_path):
    """Auto reads the DEM's vertical CRS: an SRTM .hgt tile is EGM96 (its
    heights become ellipsoidal: +50.6 m at Ventoux, the undulation there),
    a DEM with a compound EGM2008 CRS is EGM2008, one without any is taken
    as ellipsoidal and the note says so."""
    from helpers import shared
    from osgeo import gdal, osr
    from rpcblock.core.geometry.dem import detect_vertical
    hgt = shared("shareloc", "dem_srtm_N44E005", "N44E005.hgt")
    auto = Dem.open(hgt, VerticalReference.AUTO)
    raw = Dem.open(hgt, VerticalReference.ELLIPSOID)
    assert auto.vertical is VerticalReference.EGM96 and "SRTM" in auto.vertical_note
    assert np.nanmean(auto.heights - raw.heights) == pytest.approx(50.6, abs=1.0)
    plain = _grid(tmp_path, "plain.tif", np.full((3, 3), 10.0), (0.0, 1.0, 0, 3.0, 0, -1.0))
    ref, note = detect_vertical(gdal.Open(plain))
    assert ref is VerticalReference.ELLIPSOID and "no vertical CRS" in note
    ds = gdal.Open(plain, gdal.GA_Update)
    srs = osr.SpatialReference()
    srs.SetFromUserInput("EPSG:4326+3855")
    ds.SetSpatialRef(srs)
    ds = None
    assert detect_vertical(gdal.Open(plain))[0] is VerticalReference.EGM2008
