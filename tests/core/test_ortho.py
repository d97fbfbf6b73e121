"""Orthoimages of overlapping images agree better after the adjustment, on a
simulated block with rendered pixels (figures in the assertions' messages)."""

import os
from dataclasses import replace

import numpy as np
import pytest
from osgeo import gdal
from rpcblock.core.adjust.planar import planar_adjustment
from rpcblock.core.data.block import to_pixel_params
from rpcblock.core.errors import DemError
from rpcblock.core.geometry.dem import VerticalReference
from rpcblock.core.geometry.rpcformats import read_rpc
from rpcblock.core.products.accuracy import utm_epsg
from rpcblock.core.products.export import export_refined
from rpcblock.core.products.ortho import orthorectify
from rpcblock.core.simulate.block import PassSpec, th1_like
from rpcblock.core.simulate.output import write_block
from rpcblock.core.simulate.scenario import make_scenario

gdal.UseExceptions()


def _shift(a, b):
    """Sub-pixel translation of b relative to a by phase correlation (pixels)."""
    a = a - a.mean()
    b = b - b.mean()
    F = np.fft.fft2(a) * np.conj(np.fft.fft2(b))
    r = np.fft.ifft2(F / np.maximum(np.abs(F), 1e-9)).real
    i, j = np.unravel_index(np.argmax(r), r.shape)

    def sub(c, n, axis):
        m1 = r[(i - 1) % r.shape[0], j] if axis == 0 else r[i, (j - 1) % r.shape[1]]
        p1 = r[(i + 1) % r.shape[0], j] if axis == 0 else r[i, (j + 1) % r.shape[1]]
        d = (m1 - p1) / (2 * (m1 - 2 * r[i, j] + p1))
        c = c if c <= n // 2 else c - n
        return c + d
    return np.array([sub(i, r.shape[0], 0), sub(j, r.shape[1], 1)])


@pytest.fixture(scope="module")
def rendered(simulated, tmp_path_factory):
    s = th1_like()
    spec = replace(s, cameras=tuple(replace(c, width=1000) for c in s.cameras if c.name == "NAD"),
                   scene_length=5000.0, n_gcp=26, n_tp=40, passes=(
                       PassSpec("P1", -4000.0), PassSpec("P2", 4000.0)),
                   dems=tuple(d for d in s.dems if d.name == "fine"), attitude_sigma_arcsec=10.0)
    block = simulated(spec)
    folder = str(tmp_path_factory.mktemp("rendered") / "block")
    write_block(block, folder, render_pixels=True)
    return block, folder


def test_orthoimages_agree_better_after_adjustment(rendered, tmp_path):
    block, folder = rendered
    sc = make_scenario(block, 8, "fine")
    result = planar_adjustment(sc.problem, sc.dem)
    params = to_pixel_params(sc.problem, result.state.bias)
    images = {i: os.path.join(folder, "images", i + ".tif") for i in sc.problem.image_ids}
    models = {i: read_rpc(p) for i, p in images.items()}
    refined = export_refined(models, dict(zip(sc.problem.image_ids, params)),
                             str(tmp_path / "rpc"), images)
    dem = os.path.join(folder, "dems", "fine.tif")
    epsg = utm_epsg(block.spec.lon, block.spec.lat)
    from pyproj import Transformer
    t = Transformer.from_crs(4326, epsg, always_xy=True)
    m = models["P1_S01_NAD"]
    c = m.localize([m.samp_off], [m.line_off], float(np.mean(block.true_h)))
    cx, cy = t.transform(c.lon[0], c.lat[0])
    bounds = (cx - 1000, cy - 1000, cx + 1000, cy + 1000)      # inside both images
    shifts = {}
    for stage, paths in (("before", images), ("after", {i: refined[i][1] for i in images})):
        arr = {}
        for i in ("P1_S01_NAD", "P2_S01_NAD"):
            out = str(tmp_path / f"{stage}_{i}.tif")
            orthorectify(paths[i], dem, out, 5.0, epsg, bounds=bounds)
            arr[i] = gdal.Open(out).ReadAsArray().astype(float)
        assert (arr["P1_S01_NAD"] > 0).mean() > 0.99 and (arr["P2_S01_NAD"] > 0).mean() > 0.99
        shifts[stage] = float(np.hypot(*_shift(arr["P1_S01_NAD"], arr["P2_S01_NAD"]))) * 5.0
    # Vendor errors of ~10" per pass put the two passes' orthos metres apart.
    print("ortho misregistration P1 vs P2 (m):", shifts)
    assert shifts["before"] > 3.0, shifts
    assert shifts["after"] < 1.0 and shifts["after"] < 0.2 * shifts["before"], shifts


def test_geoid_dem_without_grid_fails_loudly(rendered, tmp_path):
    block, folder = rendered
    img = os.path.join(folder, "images", "P1_S01_NAD.tif")
    with pytest.raises(DemError, match="EGM2008"):
        orthorectify(img, os.path.join(folder, "dems", "fine.tif"), str(tmp_path / "o.tif"), 5.0,
                     32650, VerticalReference.EGM2008)
    assert not os.path.exists(tmp_path / "o.tif")
