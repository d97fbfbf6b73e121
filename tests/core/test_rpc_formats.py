"""RPC files users have that GDAL does not read alone, on the real Pleiades
data of ../shared/data/shareloc: OSSIM .geom keyword lists, a DIMAP RPC XML
without pixels, and crops whose geotransform gives full-scene sensor
coordinates. The references are independent of rpcblock: the physical
model's direct-location grid and the vendor's DIMAP file."""

import numpy as np
import pytest
from helpers import shared

VENTOUX = "phr_ventoux_2013"
DIMAP = "RPC_PHR1B_P_201308051042194_SEN_690908101-001.XML"
GRID = "GRID_PHR1B_P_201308051042194_SEN_690908101-001.tif"


def _grid():
    """Nodes of the physical model's direct-location grid: full-scene
    (column, row) in GDAL's corner convention, and lon, lat (degrees) at
    -100 m and 485 m (bands 1-2 and 3-4)."""
    from osgeo import gdal
    ds = gdal.Open(shared("shareloc", VENTOUX, GRID))
    a = ds.ReadAsArray()
    gt = ds.GetGeoTransform()
    rows, cols = np.mgrid[0:a.shape[1], 0:a.shape[2]]
    return gt[0] + gt[1] * cols.ravel(), gt[3] + gt[5] * rows.ravel(), \
        [(a[0].ravel(), a[1].ravel(), -100.0), (a[2].ravel(), a[3].ravel(), 485.0)]


def test_geom_keyword_list_matches_the_physical_model():
    """The .geom RPC (read here, not by GDAL) puts the physical model's grid
    nodes at their pixel within 0.01 px (0.5 cm) once the grid's corner
    convention (+0.5 px) is taken off: the keyword list is 0-based, centre
    convention, like GDAL's RPC metadata."""
    from rpcblock.core.geometry.rpcformats import read_rpc
    m = read_rpc(shared("shareloc", VENTOUX, "left_image.geom"))
    assert (m.width, m.height) == (39182, 41801)
    col, row, levels = _grid()
    for lon, lat, h in levels:
        s, l = m.project(lon, lat, np.full(lon.size, h))
        assert np.max(np.abs(s - (col - 0.5))) < 0.01
        assert np.max(np.abs(l - (row - 0.5))) < 0.01


def test_dimap_xml_without_pixels_matches_the_geom():
    """The vendor's DIMAP RPC of the same scene counts from 1; read alone
    (no image) it equals the .geom within 0.1 px (the 4 cm the two files
    differ by). Its validity domain overruns the image, so no size is
    taken from it."""
    from rpcblock.core.geometry.rpcformats import read_rpc
    geom = read_rpc(shared("shareloc", VENTOUX, "left_image.geom"))
    dimap = read_rpc(shared("shareloc", VENTOUX, DIMAP))
    assert dimap.width is None and dimap.samp_off == pytest.approx(geom.samp_off, abs=1e-6)
    _, _, levels = _grid()
    for lon, lat, h in levels:
        a = geom.project(lon, lat, np.full(lon.size, h))
        b = dimap.project(lon, lat, np.full(lon.size, h))
        assert np.max(np.abs(np.subtract(a, b))) < 0.1


@pytest.mark.parametrize("folder,image,origin", [
    (VENTOUX, "left_image", (5000, 5000)), (VENTOUX, "right_image", (4915, 5162)),
    ("phr_gizeh", "img1", (20500, 5000)), ("phr_gizeh", "img2", (20501, 5476))])
def test_a_crop_takes_the_scene_model_at_its_first_pixel(folder, image, origin):
    from rpcblock.core.geometry.rpcformats import read_rpc
    crop = read_rpc(shared("shareloc", folder, image + ".tif"))
    scene = read_rpc(shared("shareloc", folder, image + ".geom"))
    assert crop.extra["CROP_OFFSET"] == f"{origin[0]} {origin[1]}"
    lon = scene.lon_off + np.array([-0.01, 0.0, 0.02])
    lat = scene.lat_off + np.array([0.01, 0.0, -0.02])
    h = np.array([100.0, 500.0, 900.0])
    s, l = scene.project(lon, lat, h)
    cs, cl = crop.project(lon, lat, h)
    assert np.allclose(cs, s - origin[0], atol=1e-9) and np.allclose(cl, l - origin[1], atol=1e-9)
    assert crop.width < 1000 and crop.height < 1000


def _best_match(left, right, s, l, rs, rl, half=15, search=20):
    """Normalised cross-correlation of the left patch at (s, l) over the
    right image around (rs, rl): (score, d_sample, d_line) of the peak
    (pixels) relative to (rs, rl)."""
    p = left[l - half:l + half + 1, s - half:s + half + 1]
    p = (p - p.mean()) / p.std()
    best = (-1.0, 0.0, 0.0)
    for dy in range(-search, search + 1):
        for dx in range(-search, search + 1):
            y, x = int(round(rl)) + dy, int(round(rs)) + dx
            if y < half or x < half or y + half + 1 > right.shape[0] or \
                    x + half + 1 > right.shape[1]:
                continue
            q = right[y - half:y + half + 1, x - half:x + half + 1]
            c = float(np.mean(p * (q - q.mean()) / q.std()))
            if c > best[0]:
                best = (c, x - rs, y - rl)
    return best


def test_the_ventoux_crops_overlap_where_srtm_and_egm96_say():
    """Ray-traced onto the SRTM tile (EGM96 heights made ellipsoidal) through
    the left crop, points project into the right crop where its pixels
    show the same ground: cross-correlation above 0.8 within 15 px of the
    prediction (the vendor's relative bias and SRTM's error), so the crop
    offsets, the .geom models, the DEM and the geoid agree. At the RPC's
    HEIGHT_OFF (1,075 m, about 500 m above the terrain) the same rays land
    outside the right crop: the DEM is what makes the crops overlap."""
    from osgeo import gdal
    from rpcblock.core.geometry.dem import Dem, VerticalReference
    from rpcblock.core.geometry.raytrace import trace
    from rpcblock.core.geometry.rpcformats import read_rpc
    paths = [shared("shareloc", VENTOUX, f"{n}_image.tif") for n in ("left", "right")]
    left, right = (read_rpc(p) for p in paths)
    pixels = [gdal.Open(p).ReadAsArray().astype(float) for p in paths]
    dem = Dem.open(shared("shareloc", "dem_srtm_N44E005", "N44E005.hgt"), VerticalReference.EGM96)
    s = np.array([100, 250])
    l = np.array([380, 420])
    r = trace(left, s.astype(float), l.astype(float), dem)
    assert np.all(r.ok)
    rs, rl = right.project(r.lon, r.lat, r.h)
    for k in range(s.size):
        score, ds, dl = _best_match(*pixels, s[k], l[k], rs[k], rl[k])
        assert score > 0.8 and np.hypot(ds, dl) < 15.0, (score, ds, dl)
    flat = Dem(heights=np.full((10, 10), left.height_off), crs_wkt="", path="flat",
               geotransform=(5.0, 0.1, 0, 44.5, 0, -0.1))
    f = trace(left, s.astype(float), l.astype(float), flat)
    fs, fl = right.project(f.lon, f.lat, f.h)
    assert np.all((fl < 0) | (fl > right.height) | (fs < 0) | (fs > right.width)), (fs, fl)
