"""The refined-RPC export piece by piece, fast, on real vendor RPCs (GDAL's
QuickBird and IKONOS test files): the adjusted projection against the affine
equations solved point by point, each way of folding the correction into
RPC00B against that projection, the sidecar and VRT writers read back by
GDAL, and export_refined's refusals, progress and all-or-nothing writing."""

import os
from dataclasses import replace

import numpy as np
import pytest
import rpcblock.core.products.export as export_mod
from helpers import shared
from osgeo import gdal
from rpcblock.core.errors import CancelledError, RpcError
from rpcblock.core.geometry.rpc import COEFF_KEYS
from rpcblock.core.geometry.rpcformats import read_rpc
from rpcblock.core.products.export import (Staging, corrected_projection, export_refined,
                                           refine_rpc, write_rpc_txt, write_vrt)

gdal.UseExceptions()

#: QuickBird (different sample and line denominators).
QB = "gdal_autotest/gcore/rpc.vrt"
#: IKONOS (equal denominators).
IKONOS = "gdal_autotest/gcore/byte_rpc.tif"

SHIFT = (3.2, 0.0, 0.0, -1.7, 0.0, 0.0)
SCALE = (3.2, 2e-4, 0.0, -1.7, 0.0, -3e-4)
AFFINE = (3.2, 2e-4, 4e-4, -1.7, -1e-4, -3e-4)


def _rpc(name):
    # Both test rasters are corners of full scenes: the export then works
    # on the scene's extent from the offsets, as for a sidecar without a
    # raster, where a re-fit's error is largest.
    return replace(read_rpc(shared(*name.split("/"))), width=None, height=None)


def _extent(rpc):
    w = rpc.width or 2 * rpc.samp_off + 1
    h = rpc.height or 2 * rpc.line_off + 1
    return w, h


def _ground(rpc, n=400, h_range=None, seed=0):
    """Random ground points (degrees, metres above the ellipsoid) seen by
    the image: random pixels localised at random heights."""
    rng = np.random.default_rng(seed)
    w, ht = _extent(rpc)
    lo, hi = h_range or (rpc.height_off - rpc.height_scale, rpc.height_off + rpc.height_scale)
    s, l, h = rng.uniform(0, w - 1, n), rng.uniform(0, ht - 1, n), rng.uniform(lo, hi, n)
    g = rpc.localize(s, l, h)
    assert np.all(g.converged)
    return g.lon, g.lat, h


def _solved(rpc, params, lon, lat, h):
    """(s', l') = (s + e0 + e1 s + e2 l, l + f0 + f1 s + f2 l) with (s, l)
    the RPC's projection (the correction at the projection), point by
    point."""
    out = np.array([_solved_pixel(params, a, b) for a, b in zip(*rpc.project(lon, lat, h))])
    return out[:, 0], out[:, 1]


def _solved_pixel(params, s0, l0):
    """The adjusted pixel of a point the RPC puts at (s0, l0)."""
    e0, e1, e2, f0, f1, f2 = params
    return np.array([s0 + e0 + e1 * s0 + e2 * l0, l0 + f0 + f1 * s0 + f2 * l0])


@pytest.mark.parametrize("params", [SHIFT, AFFINE, (0.0, 0.01, -0.02, 0.0, 0.03, 0.015)])
def test_corrected_projection_solves_the_affine_equations(params):
    rpc = _rpc(QB)
    lon, lat, h = _ground(rpc, 50)
    s, l = corrected_projection(rpc, params)(lon, lat, h)
    rs, rl = _solved(rpc, params, lon, lat, h)
    assert np.max(np.abs(s - rs)) < 1e-8 and np.max(np.abs(l - rl)) < 1e-8


@pytest.mark.parametrize("name, params, method", [
    (QB, SHIFT, "offsets"), (QB, SCALE, "offsets"), (IKONOS, SCALE, "offsets"),
    (IKONOS, AFFINE, "numerators"), (IKONOS, (0.0, 0.0, 4e-4, 0.0, 0.0, 0.0), "numerators"),
    (IKONOS, (0.0, 0.0, 0.0, 0.0, -1e-4, 0.0), "numerators"),
    (QB, AFFINE, "refit"), (QB, (0.0, 0.0, 0.0, 0.0, -1e-4, 0.0), "refit")])
def test_each_correction_is_folded_as_rpc00b_allows(name, params, method):
    """Offsets and scales, numerators over the common denominator, or a
    re-fit: the refined model against the equations solved point by point
    on random ground points (not the export's own check grid)."""
    rpc = _rpc(name)
    ref = refine_rpc(rpc, params)
    assert ref.method == method
    lon, lat, h = _ground(rpc)
    rs, rl = _solved(rpc, params, lon, lat, h)
    ms, ml = ref.model.project(lon, lat, h)
    err = np.hypot(ms - rs, ml - rl)
    untouched = ("lat_off", "lon_off", "height_off", "lat_scale", "lon_scale", "height_scale",
                 "image_id", "width", "height", "source")
    assert all(getattr(ref.model, k) == getattr(rpc, k) for k in untouched)
    if method == "refit":
        # Fitted over the FIT_GRID nodes; the error is what the report gives.
        assert 1e-7 < np.max(err) < 0.01
        assert 0.3 < ref.max_error / np.max(err) < 3
        rms = np.sqrt(np.mean(err ** 2))
        assert 0.3 < ref.rms_error / rms < 3 and ref.rms_error < ref.max_error
        return
    assert np.max(err) < 1e-6 and ref.max_error < 1e-6 and ref.rms_error <= ref.max_error
    if method == "offsets":
        for k in ("samp_num", "samp_den", "line_num", "line_den"):
            assert np.array_equal(getattr(ref.model, k), getattr(rpc, k))
    else:
        assert np.array_equal(ref.model.samp_den, rpc.samp_den)
        assert np.array_equal(ref.model.line_den, rpc.samp_den)
        assert ref.model.samp_scale == rpc.samp_scale and ref.model.line_scale == rpc.line_scale
        # The offsets stay the image centre: the old centre's ground point
        # (SAMP_OFF, LINE_OFF) through the correction.
        s_off, l_off = _solved_pixel(params, rpc.samp_off, rpc.line_off)
        assert ref.model.samp_off == pytest.approx(s_off, abs=1e-9)
        assert ref.model.line_off == pytest.approx(l_off, abs=1e-9)


@pytest.mark.parametrize("name, params, h_range", [
    (QB, AFFINE, None), (QB, (0.0, 0.0, 0.05, 0.0, -0.05, 0.0), (60.0, 400.0)),
    (IKONOS, AFFINE, None)])
def test_the_reported_errors_are_those_of_the_documented_check_grid(name, params, h_range):
    """RefinedRpc's max and RMS error: the centres of a 15 x 15 x 7 grid of
    cells over the image's extent (from the offsets here: no raster size)
    and the height range, computed here with the equations solved point by
    point."""
    rpc = _rpc(name)
    ref = refine_rpc(rpc, params, h_range=h_range)
    max_error, rms_error = _check_grid_error(rpc, params, ref.model, h_range)
    tol = 1e-9 if ref.method == "refit" else 1e-11
    # The grid exactly: moved by 2 px, it changes the re-fit's figures by
    # 1e-5 (relative); here they agree to 1e-8.
    assert ref.max_error == pytest.approx(max_error, rel=1e-6, abs=tol)
    assert ref.rms_error == pytest.approx(rms_error, rel=1e-6, abs=tol)


def test_the_refit_covers_the_height_range_asked_for():
    """A re-fit over heights above the RPC's own range (HEIGHT_OFF +- 1.5 x
    HEIGHT_SCALE by default) is better there than the default fit."""
    rpc = _rpc(QB)
    h_range = (rpc.height_off + 1.5 * rpc.height_scale, rpc.height_off + 2.5 * rpc.height_scale)
    lon, lat, h = _ground(rpc, h_range=h_range)
    rs, rl = _solved(rpc, AFFINE, lon, lat, h)

    def worst(ref):
        ms, ml = ref.model.project(lon, lat, h)
        return np.max(np.hypot(ms - rs, ml - rl))
    assert worst(refine_rpc(rpc, AFFINE, h_range=h_range)) < 0.5 * worst(refine_rpc(rpc, AFFINE))


@pytest.mark.parametrize("params, det", [((0.0, -1.0, 0.0, 0.0, 0.0, 0.0), "0"),
                                         ((0.0, -0.5, 0.5, 0.0, 0.5 - 2e-7, -0.5), "1e-7")])
def test_a_singular_correction_is_refused(params, det):
    with pytest.raises(RpcError) as e:
        refine_rpc(_rpc(QB), params)
    assert str(e.value) == ("Image 'rpc': the bias correction is singular (1 + e1)(1 + f2) "
                            "- e2 f1 = 0; it cannot be folded into RPCs.")
    # Far from singular (determinant 0.5): folded; nearly singular
    # (determinant 1.5e-6, above the 1e-6 threshold): folded too.
    assert refine_rpc(_rpc(QB), (0.0, -0.5, 0.0, 0.0, 0.0, 0.0)).method == "offsets"
    near = (0.0, -0.5, 0.5, 0.0, 0.5 - 3e-6, -0.5)
    assert refine_rpc(_rpc(IKONOS), near).method == "numerators"


def _sidecar(path):
    with open(path, encoding="utf-8") as f:
        return [tuple(line.split(": ")) for line in f.read().splitlines()]


def test_the_sidecar_holds_every_key_at_full_precision_and_gdal_reads_it(tmp_path):
    model = refine_rpc(_rpc(QB), AFFINE).model
    img = str(tmp_path / "scene.tif")
    gdal.GetDriverByName("GTiff").Create(img, 20, 10, 1)
    txt = str(tmp_path / "scene_RPC.TXT")
    write_rpc_txt(txt, model)
    rows = _sidecar(txt)
    names = ["LINE_OFF", "SAMP_OFF", "LAT_OFF", "LONG_OFF", "HEIGHT_OFF", "LINE_SCALE",
             "SAMP_SCALE", "LAT_SCALE", "LONG_SCALE", "HEIGHT_SCALE"]
    names += [f"{k}_{i}" for k in COEFF_KEYS for i in range(1, 21)]
    assert [k for k, _ in rows] == names
    values = dict(rows)
    assert float(values["SAMP_OFF"]) == model.samp_off
    assert float(values["LINE_SCALE"]) == model.line_scale
    for key, arr in zip(COEFF_KEYS, (model.line_num, model.line_den, model.samp_num,
                                     model.samp_den)):
        assert [float(values[f"{key}_{i}"]) for i in range(1, 21)] == arr.tolist()
    md = gdal.Open(img).GetMetadata("RPC")
    assert float(md["SAMP_NUM_COEFF"].split()[3]) == model.samp_num[3]
    assert read_rpc(img).to_metadata() == model.to_metadata()
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".part")]


def test_the_vrt_carries_the_model_and_finds_its_source_when_moved(tmp_path):
    src_dir, out_dir, moved = (tmp_path / d for d in ("src", "out", "moved"))
    for d in (src_dir, out_dir, moved):
        d.mkdir()
    src = str(src_dir / "scene.tif")
    ds = gdal.GetDriverByName("GTiff").Create(src, 30, 20, 3, gdal.GDT_UInt16)
    for b in range(3):
        ds.GetRasterBand(b + 1).Fill(100 * (b + 1))
    ds = None
    model = refine_rpc(_rpc(QB), AFFINE).model
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        # A relative source path, as a user's project gives it.
        write_vrt(str(out_dir / "scene.vrt"), model, os.path.join("src", "scene.tif"))
    finally:
        os.chdir(cwd)
    os.replace(out_dir / "scene.vrt", moved / "scene.vrt")
    assert os.listdir(out_dir) == []
    v = gdal.Open(str(moved / "scene.vrt"))
    assert (v.RasterXSize, v.RasterYSize, v.RasterCount) == (30, 20, 3)
    assert [int(v.GetRasterBand(b + 1).ReadAsArray()[0, 0]) for b in range(3)] == [100, 200, 300]
    assert v.GetRasterBand(1).DataType == gdal.GDT_UInt16
    assert v.GetMetadata("RPC") == {k: str(x) for k, x in model.to_metadata().items()}
    assert read_rpc(str(moved / "scene.vrt")).to_metadata() == model.to_metadata()


def test_a_source_beside_the_vrt_is_written_as_an_absolute_path(tmp_path):
    """GDAL writes a source inside the VRT's folder relative to the VRT; the
    VRT must keep working when moved, so the path is made absolute."""
    out, moved = tmp_path / "out", tmp_path / "moved"
    (out / "src").mkdir(parents=True)
    moved.mkdir()
    src = str(out / "src" / "scene.tif")
    ds = gdal.GetDriverByName("GTiff").Create(src, 12, 8, 1)
    ds.GetRasterBand(1).Fill(7)
    ds = None
    write_vrt(str(out / "scene.vrt"), _rpc(QB), src)
    with open(out / "scene.vrt", encoding="utf-8") as f:
        text = f.read()
    assert f'<SourceFilename relativeToVRT="0">{src}</SourceFilename>' in text
    assert 'relativeToVRT="1"' not in text
    os.replace(out / "scene.vrt", moved / "scene.vrt")
    assert int(gdal.Open(str(moved / "scene.vrt")).ReadAsArray()[0, 0]) == 7
    assert sorted(os.listdir(out)) == ["src"]


def test_a_missing_source_is_named(tmp_path):
    with pytest.raises(RpcError) as e:
        write_vrt(str(tmp_path / "a.vrt"), _rpc(QB), str(tmp_path / "gone.tif"))
    msg = str(e.value)
    assert msg.startswith(f"Image 'rpc': cannot open the original raster "
                          f"{tmp_path / 'gone.tif'} (") and msg.endswith(").")
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("n", [1, 3])
def test_export_reports_its_progress_image_by_image(tmp_path, block_files, n):
    """Half the work is refining, half writing: after image k of n refined
    k / 2n, after image k written (n + k) / 2n."""
    models, _ = block_files
    params = dict(list({"qb": SHIFT, "ik": AFFINE, "qb2": SHIFT}.items())[:n])
    seen = []
    export_refined(models, params, str(tmp_path / "rpc"), progress=lambda f: seen.append(f))
    assert seen == [k / (2 * n) for k in range(2 * n)]
    with pytest.raises(CancelledError) as e:
        export_refined(models, params, str(tmp_path / "rpc2"), progress=lambda f: True)
    assert str(e.value) == "Writing the refined RPCs was cancelled; nothing was written."


def test_staging_moves_what_is_committed_and_drops_the_rest(tmp_path):
    folder = str(tmp_path / "out")
    with Staging(folder) as st:
        for name in ("a", "b", "c"):
            with open(st.path(name), "w") as f:
                f.write(name)
        assert os.path.dirname(st.path("a")) != folder
        assert st.commit(["a", "b"]) == [os.path.join(folder, "a"), os.path.join(folder, "b")]
    assert sorted(os.listdir(folder)) == ["a", "b"]
    with pytest.raises(ValueError):
        with Staging(folder) as st:
            open(st.path("d"), "w").close()
            raise ValueError("stop")
    assert sorted(os.listdir(folder)) == ["a", "b"]


@pytest.fixture
def block_files(tmp_path):
    """Three images: the QuickBird and IKONOS models on small rasters."""
    models, sources = {}, {}
    for image_id, name in (("qb", QB), ("ik", IKONOS), ("qb2", QB)):
        path = str(tmp_path / f"{image_id}.tif")
        gdal.GetDriverByName("GTiff").Create(path, 16, 12, 1)
        models[image_id] = replace(_rpc(name), image_id=image_id, source=path)
        sources[image_id] = path
    return models, sources


def test_export_writes_both_files_per_image_from_the_model_sources(tmp_path, block_files):
    models, _ = block_files
    params = {"qb": SHIFT, "ik": AFFINE, "qb2": AFFINE}
    out = export_refined(models, params, str(tmp_path / "rpc"))
    assert list(out) == ["qb", "ik", "qb2"]
    assert sorted(os.listdir(tmp_path / "rpc")) == sorted(
        [f"{i}{ext}" for i in params for ext in (".vrt", "_RPC.TXT")])
    for image_id, (ref, vrt, txt) in out.items():
        assert ref.method == {"qb": "offsets", "ik": "numerators", "qb2": "refit"}[image_id]
        assert vrt == str(tmp_path / "rpc" / f"{image_id}.vrt")
        assert txt == str(tmp_path / "rpc" / f"{image_id}_RPC.TXT")
        assert read_rpc(vrt).to_metadata() == ref.model.to_metadata()
        assert gdal.Open(vrt).RasterXSize == 16
    # An explicit source replaces the model's.
    other = str(tmp_path / "other.tif")
    gdal.GetDriverByName("GTiff").Create(other, 8, 4, 1)
    out = export_refined(models, {"qb": SHIFT}, str(tmp_path / "rpc2"), {"qb": other})
    assert gdal.Open(out["qb"][1]).RasterXSize == 8


@pytest.mark.parametrize("case, message", [
    ("unknown", "Image 'zz' has parameters but no RPC model."),
    ("nan", "Image 'ik': a bias parameter is not finite."),
    ("singular", "Image 'ik': the bias correction is singular (1 + e1)(1 + f2) - e2 f1 = 0; "
                 "it cannot be folded into RPCs."),
    ("unfittable", "Image 'ik': the refined RPC cannot be fitted (no fit)."),
    ("source", "Image 'qb2': cannot open the original raster ")])
def test_export_refuses_and_writes_nothing(tmp_path, block_files, monkeypatch, case, message):
    models, sources = block_files
    params = {"qb": SHIFT, "ik": AFFINE, "qb2": AFFINE}
    if case == "unknown":
        params["zz"] = SHIFT
    elif case == "nan":
        params["ik"] = (0.0, np.nan, 0.0, 0.0, 0.0, 0.0)
    elif case == "singular":
        params["ik"] = (0.0, -1.0, 0.0, 0.0, 0.0, 0.0)
    elif case == "unfittable":
        real = export_mod.refine_rpcs

        def refine(rpcs, p, h_range=None):
            if any(rpc.image_id == "ik" for rpc in rpcs):
                raise np.linalg.LinAlgError("no fit")
            return real(rpcs, p, h_range)
        monkeypatch.setattr(export_mod, "refine_rpcs", refine)
    else:
        os.remove(sources["qb2"])
    with pytest.raises(RpcError) as e:
        export_refined(models, params, str(tmp_path / "rpc"))
    assert str(e.value).startswith(message)
    assert not (tmp_path / "rpc").exists() or os.listdir(tmp_path / "rpc") == []


def test_export_passes_the_height_range_to_every_image(block_files, tmp_path, monkeypatch):
    models, _ = block_files
    seen = []
    real = export_mod.refine_rpcs

    def refine(rpcs, p, h_range=None):
        seen.append(([rpc.image_id for rpc in rpcs], h_range))
        return real(rpcs, p, h_range)
    monkeypatch.setattr(export_mod, "refine_rpcs", refine)
    export_refined(models, {"qb": SHIFT, "ik": SHIFT}, str(tmp_path / "rpc"), h_range=(10, 90))
    assert seen == [(["qb", "ik"], (10, 90))]


def _check_grid_error(rpc, params, model, h_range=None):
    """Max and RMS (pixels) of ``model`` against the adjusted projection at
    the documented check grid (the centres of a 15 x 15 x 7 grid of cells
    over the image's extent and the height range), computed here with the
    equations solved point by point."""
    w, ht = _extent(rpc)
    lo, hi = h_range or (rpc.height_off - rpc.height_scale, rpc.height_off + rpc.height_scale)

    def centres(a, b, n):
        edges = np.linspace(a, b, n + 1)
        return 0.5 * (edges[:-1] + edges[1:])
    S, L, H = (v.ravel() for v in np.meshgrid(centres(0, w - 1, 15), centres(0, ht - 1, 15),
                                               centres(lo, hi, 7), indexing="ij"))
    g = rpc.localize(S, L, H)
    assert np.all(g.converged)
    rs, rl = _solved(rpc, params, g.lon, g.lat, H)
    ms, ml = model.project(g.lon, g.lat, H)
    err = np.hypot(ms - rs, ml - rl)
    return np.max(err), np.sqrt(np.mean(err ** 2))


def _dense_refit(rpc, params, h_range=None):
    """The baseline: the rational fit re-weighted three times from den = 1
    (fit_rational, as the simulator fits its RPCs) on a 21 x 21 x 9 grid of
    nodes localised point by point."""
    from rpcblock.core.geometry.rpc import _terms, fit_rational
    w, ht = _extent(rpc)
    lo, hi = h_range or (rpc.height_off - rpc.height_scale, rpc.height_off + rpc.height_scale)
    S, L, H = (v.ravel() for v in np.meshgrid(np.linspace(0, w - 1, 21),
                                               np.linspace(0, ht - 1, 21),
                                               np.linspace(lo, hi, 9), indexing="ij"))
    g = rpc.localize(S, L, H)
    s, l = _solved(rpc, params, g.lon, g.lat, H)
    T = _terms(*rpc.normalize(g.lon, g.lat, H))
    s_off, l_off = rpc.samp_off + params[0], rpc.line_off + params[3]
    sn, sd = fit_rational(T, (s - s_off) / rpc.samp_scale, ridge=1e-9)
    ln, ld = fit_rational(T, (l - l_off) / rpc.line_scale, ridge=1e-9)
    return replace(rpc, samp_off=s_off, line_off=l_off, samp_num=sn, samp_den=sd,
                   line_num=ln, line_den=ld)


@pytest.mark.parametrize("name, params, h_range", [
    (QB, AFFINE, None), (QB, (0.0, 0.0, 0.05, 0.0, -0.05, 0.0), (60.0, 400.0)),
    ("s2p_pair/img_01.tif", AFFINE, None),
    ("shareloc/phr_ventoux_2013/left_image.geom", AFFINE, None),
    ("spot_tibesti/RPC_1A.xml", (-2.0, -3e-4, -1e-4, 4.0, 2e-4, 1e-4), None)])
def test_the_refit_is_as_close_as_a_dense_iterated_fit(name, params, h_range):
    """The one weighted solve on the FIT_GRID nodes against a fit with six
    times the rows and three re-weightings, both measured on the check
    grid: within 1.35 times its max and RMS error (real scenes of 1,024 to
    40,000 pixels, a crop RPC among them). The worst of these is 1.27
    (the Ventoux scene); 11 x 11 x 4 or 7 x 7 x 4 nodes would give 1.43."""
    rpc = read_rpc(shared(*name.split("/")))
    if name == QB:
        rpc = _rpc(QB)
    ref = refine_rpc(rpc, params, h_range=h_range)
    assert ref.method == "refit"
    got = _check_grid_error(rpc, params, ref.model, h_range)
    base = _check_grid_error(rpc, params, _dense_refit(rpc, params, h_range), h_range)
    assert got[0] < 1.35 * base[0] and got[1] < 1.35 * base[1], (got, base)


def test_images_refined_together_get_what_each_gets_alone(block_files):
    """The block's refit (numpy over all images at once) is each image's
    to the last bit, whatever else is in the batch: a re-fit, an exact fold
    and the same model with another correction."""
    models, _ = block_files
    rpcs = [models["qb"], models["ik"], models["qb2"], models["qb"]]
    params = [AFFINE, AFFINE, SCALE, (0.0, 0.0, 4e-4, 0.0, 0.0, 0.0)]
    together = export_mod.refine_rpcs(rpcs, params)
    assert [r.method for r in together] == ["refit", "numerators", "offsets", "refit"]
    for rpc, p, ref in zip(rpcs, params, together):
        alone = refine_rpc(rpc, p)
        assert alone.model.to_metadata() == ref.model.to_metadata()
        assert (alone.max_error, alone.rms_error) == (ref.max_error, ref.rms_error)
