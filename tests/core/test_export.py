"""Refined RPCs: GDAL's RPC transformer on the written files reproduces the
adjusted model, and a second adjustment on them finds no correction."""

import os
from dataclasses import replace

import numpy as np
import pytest
from helpers import preset_spec
from osgeo import gdal
from rpcblock.core.adjust.planar import planar_adjustment
from rpcblock.core.data.block import BiasModel, to_pixel_params
from rpcblock.core.geometry.rpcformats import read_rpc
from rpcblock.core.products.export import corrected_projection, export_refined
from rpcblock.core.simulate.block import subset, th1_like
from rpcblock.core.simulate.output import write_block
from rpcblock.core.simulate.scenario import make_scenario

gdal.UseExceptions()

PARAMS = {
    BiasModel.SHIFT: [3.2, 0, 0, -1.7, 0, 0],
    BiasModel.SHIFT_DRIFT: [3.2, 0, 4e-4, -1.7, 0, -3e-4],
    BiasModel.AFFINE: [3.2, 2e-4, 4e-4, -1.7, -1e-4, -3e-4],
}


def _grid_points(m, n=25):
    rng = np.random.default_rng(0)
    s = rng.uniform(0, m.width - 1, n * n)
    l = rng.uniform(0, m.height - 1, n * n)
    h = rng.uniform(m.height_off - m.height_scale, m.height_off + m.height_scale, n * n)
    loc = m.localize(s, l, h)
    return loc.lon, loc.lat, h


@pytest.mark.parametrize("model", list(PARAMS))
@pytest.mark.parametrize("equal_den", [False, True])
def test_gdal_reproduces_the_adjusted_model(simulated, tmp_path, model, equal_den):
    block = simulated(replace(th1_like(), dems=()), with_dems=False)
    folder = str(tmp_path / "block")
    write_block(block, folder)
    im = block.images[2]
    src = os.path.join(folder, "images", im.image_id + ".vrt")
    rpc = read_rpc(src)
    if equal_den:
        rpc = replace(rpc, line_den=rpc.samp_den.copy())
    out = export_refined({im.image_id: rpc}, {im.image_id: PARAMS[model]}, str(tmp_path / "rpc"),
                         {im.image_id: src})
    ref, vrt, txt = out[im.image_id]
    expected = {BiasModel.SHIFT: "offsets", BiasModel.SHIFT_DRIFT: "numerators" if equal_den
                else "refit", BiasModel.AFFINE: "numerators" if equal_den else "refit"}[model]
    assert ref.method == expected
    assert ref.max_error < 0.01
    lon, lat, h = _grid_points(rpc)
    ts, tl = corrected_projection(rpc, PARAMS[model])(lon, lat, h)
    t = gdal.Transformer(gdal.Open(vrt), None, ["METHOD=RPC"])
    pts, ok = t.TransformPoints(1, list(zip(lon.tolist(), lat.tolist(), h.tolist())))
    pts = np.array(pts)
    err = np.hypot(pts[:, 0] - 0.5 - ts, pts[:, 1] - 0.5 - tl)
    assert all(ok) and err.max() < 0.01, err.max()
    # The sidecar carries the same model: a raster next to it reads it.
    img = str(tmp_path / "rpc" / (im.image_id + ".tif"))
    gdal.GetDriverByName("GTiff").Create(img, rpc.width, rpc.height, 1)
    assert read_rpc(img).to_metadata() == ref.model.to_metadata()


def test_second_adjustment_on_refined_rpcs_finds_no_correction(simulated, tmp_path):
    block = simulated(preset_spec(th1_like, ("srtm_like",)))
    nad = subset(block, cameras=("NAD",))
    sc = make_scenario(nad, 8, "srtm_like")
    first = planar_adjustment(sc.problem, sc.dem)
    params = to_pixel_params(sc.problem, first.state.bias)
    folder = str(tmp_path / "block")
    write_block(nad, folder)
    sources = {i: os.path.join(folder, "images", i + ".vrt") for i in sc.problem.image_ids}
    out = export_refined(dict(zip(sc.problem.image_ids, sc.problem.rpcs)),
                         dict(zip(sc.problem.image_ids, params)), str(tmp_path / "rpc"), sources)
    refined = [read_rpc(out[i][1]) for i in sc.problem.image_ids]
    second = planar_adjustment(replace(sc.problem, rpcs=refined), sc.dem)
    p2 = to_pixel_params(replace(sc.problem, rpcs=refined), second.state.bias)
    # Corrections near zero: under 0.1 pixel anywhere in the image and under a
    # tenth of the first run's. Not exactly zero: the bias priors are now
    # centred on the refined RPCs, so the second run moves by what they held
    # back in the first, and the weakly determined linear terms of a nadir-only
    # block follow the ~1e-3 pixel re-fit differences.
    def largest(p, rpc):
        corners = [(0, 0), (rpc.width, 0), (0, rpc.height), (rpc.width, rpc.height)]
        return max(max(abs(p[0] + p[1] * s + p[2] * l), abs(p[3] + p[4] * s + p[5] * l))
                   for s, l in corners)
    for j, rpc in enumerate(refined):
        second_max, first_max = largest(p2[j], rpc), largest(params[j], rpc)
        assert second_max < 0.1 and second_max < 0.1 * first_max, (second_max, first_max)


def test_export_can_be_cancelled_and_then_writes_nothing(simulated, tmp_path):
    """Polled once per image refined and once per image written; a request
    stops it with nothing in the folder (the files appear together)."""
    import numpy as np
    import pytest
    from rpcblock.core.errors import CancelledError
    from rpcblock.core.products.export import export_refined
    from rpcblock.core.simulate.block import th1_like
    block = simulated(preset_spec(th1_like, ("srtm_like",)))
    models = {im.image_id: im.rpc for im in block.images[:3]}
    params = {i: np.array([0.5, 0.0, 0.0, -0.5, 0.0, 0.0]) for i in models}
    calls = []

    def progress(fraction):
        calls.append(fraction)
        return len(calls) == 4            # the first image written
    with pytest.raises(CancelledError):
        export_refined(models, params, str(tmp_path / "rpc"), progress=progress)
    assert calls == [0.0, 1 / 6, 2 / 6, 3 / 6]
    assert not (tmp_path / "rpc").exists() or not list((tmp_path / "rpc").iterdir())
