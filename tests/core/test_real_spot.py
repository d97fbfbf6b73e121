"""The adaptive method on a real block: the SPOT-7 same-orbit pair of
../shared/data/spot_tibesti (115,109 two-image tie points, a 39 degree
intersection, no GCPs), with a flat DEM at the block's mean height, the
weakest DEM a user could give. Slow (about a minute): run with --full."""

import os
import re

import numpy as np
import pytest

from helpers import shared

SIZES = {"1A": (26917, 15189), "1B": (27117, 16181)}


def _rpc_vrt(folder, key):
    """An RPC-only VRT of the DIMAP file's Inverse_Model (ground to image),
    offsets shifted by one pixel (DIMAP counts from 1; the README checks the
    convention against the vendor's conversion points)."""
    from rpcblock.core.simulate.output import write_rpc_only_vrt
    text = open(shared("spot_tibesti", f"RPC_{key}.xml")).read()
    inv = text[text.index("<Inverse_Model>"):text.index("</Inverse_Model>")]
    md = {}
    for name in ("SAMP_NUM", "SAMP_DEN", "LINE_NUM", "LINE_DEN"):
        md[name + "_COEFF"] = " ".join(re.search(f"<{name}_COEFF_{i}>([^<]+)<", inv).group(1)
                                       for i in range(1, 21))
    for tag in ("LONG_SCALE", "LONG_OFF", "LAT_SCALE", "LAT_OFF", "HEIGHT_SCALE", "HEIGHT_OFF",
                "SAMP_SCALE", "SAMP_OFF", "LINE_SCALE", "LINE_OFF"):
        v = float(re.search(f"<{tag}>([^<]+)<", text).group(1))
        md[tag] = repr(v - 1.0 if tag in ("SAMP_OFF", "LINE_OFF") else v)
    path = os.path.join(folder, key + ".vrt")
    write_rpc_only_vrt(path, md, *SIZES[key])
    return path


@pytest.fixture(scope="module")
def spot(tmp_path_factory):
    from rpcblock.core.block import BiasModel, Sigmas, build_problem
    from rpcblock.core.dem import Dem
    from rpcblock.core.measurements import Measurements
    from rpcblock.core.rpc import read_rpc
    folder = str(tmp_path_factory.mktemp("spot"))
    models = {k: read_rpc(_rpc_vrt(folder, k), image_id=k) for k in SIZES}
    cols = [[], [], [], []]
    for k in SIZES:
        a = np.genfromtxt(shared("spot_tibesti", f"PMUL-SPOT_{k}.tif.csv"), delimiter=",",
                          names=True)
        cols[0] += [f"T{int(i)}" for i in a["Id"]]
        cols[1] += [k] * a.size
        cols[2] += list(a["Ptx"])
        cols[3] += list(a["Pty"])
    meas = Measurements.from_rows(*[np.array(c) for c in cols])
    problem = build_problem(models, meas, {}, {}, BiasModel.AFFINE, Sigmas(dem=50.0))
    m = models["1A"]
    dem = Dem(heights=np.full((200, 200), 1340.0), crs_wkt="", path="flat",
              geotransform=(m.lon_off - 1.0, 0.01, 0.0, m.lat_off + 1.0, 0.0, -0.01))
    return problem, dem


@pytest.mark.slow
def test_adaptive_converges_on_the_real_free_pair_like_a_bundle(spot):
    """Strong geometry, flat DEM: the adaptive method must behave like the
    bundle adjustment (the DEM a weak prior). It converges (the bundle stops
    at its iteration limit, blunders creeping), its accepted residuals are
    no worse than the bundle's, its tie-point sigma is that of the image
    measurements (0.3-0.45 px: the raw RPCs reproject at 0.19 px median
    with one redundancy per four coordinates), and its DEM sigma says the
    flat DEM is off by the terrain's relief (the heights span 900-1,700 m)."""
    from rpcblock.core.adaptive import adaptive_adjustment
    from rpcblock.core.bundle import bundle_adjustment
    from rpcblock.core.lsq import initial_state
    problem, dem = spot
    start, _ = initial_state(problem, dem)
    bundle = bundle_adjustment(problem, dem, state=start)
    r = adaptive_adjustment(problem, dem, state=start)

    def accepted_rms(res):
        return float(np.sqrt(np.mean(res.residuals[~res.flagged] ** 2)))
    assert r.converged and not bundle.converged
    assert accepted_rms(r) <= 1.05 * accepted_rms(bundle)
    assert 0.3 < r.sigma_px < 0.45
    assert 100.0 < r.sigma_dem < 300.0
    assert np.percentile(r.state.h, 95) - np.percentile(r.state.h, 5) > 400.0
