"""Ground control from a reference orthoimage (core/matching/reference.py),
scored against the simulator's truth: the reference is a true orthoimage of
the rendered texture on another date (other gain, offset, gamma and noise),
so a GCP's lon, lat are exact and its measurement's error is where the
image's pixel truly lies on the ground."""

import os
from dataclasses import replace

import numpy as np
import pytest
from helpers import reference_block, reference_errors

pytest.importorskip("cv2", reason="OpenCV (python3-opencv) is not installed")

from rpcblock.core.errors import (MeasurementError, ReferenceImageError,  # noqa: E402
                                  SettingsError)
from rpcblock.core.geometry.rpcformats import read_rpc  # noqa: E402
from rpcblock.core.matching.reference import ReferenceSettings, match_reference  # noqa: E402


def _brute_mean(texture, lon, lat, side, q=16):
    """The baseline: the mean of ``q`` x ``q`` point samples of ``texture``
    over squares of ``side`` metres centred at lon, lat (degrees)."""
    sub = ((np.arange(q) + 0.5) / q - 0.5) * side
    acc = np.zeros(np.shape(lon))
    for dx in sub:
        for dy in sub:
            acc += texture.value(lon + dx / texture.mx, lat + dy / texture.my)
    return acc / (q * q)


def test_the_simulated_reference_integrates_its_pixels():
    """A reference pixel holds the mean of the texture over it, as a sensor
    integrates: Texture.mean over squares of 2.1 m and 2.5 m (the widest
    render_orthoimage averages) is within 0.5 grey levels RMS of the mean of
    16 x 16 point samples (one point sample at the centre is 3-4 levels off:
    every object edge put on the sample grid), and a 2.1 m orthoimage (no
    radiometry) within 1 level of that baseline, uint8 rounding included
    (point samples: 2.3)."""
    from pyproj import Transformer

    from rpcblock.core.geometry.geodesy import transform_arrays
    from rpcblock.core.simulate.render import Texture, render_orthoimage
    t = Texture(116.2, 38.6, 11)
    rng = np.random.default_rng(4)
    lon = 116.2 + rng.uniform(-0.02, 0.02, 400)
    lat = 38.6 + rng.uniform(-0.02, 0.02, 400)
    for side in (2.1, 2.5):
        base = _brute_mean(t, lon, lat, side)
        mean = float(np.sqrt(np.mean((t.mean(lon, lat, side) - base) ** 2)))
        point = float(np.sqrt(np.mean((t.value(lon, lat) - base) ** 2)))
        assert mean < 0.5 < 3.0 < point, (side, mean, point)
    to_ll = Transformer.from_crs("EPSG:32650", "EPSG:4326", always_xy=True)
    x0, y0 = Transformer.from_crs("EPSG:4326", "EPSG:32650", always_xy=True).transform(116.2,
                                                                                       38.6)
    img = render_orthoimage(t, x0, y0, 2.1, 60, 60, lambda x, y: transform_arrays(to_ll, x, y))
    c, r = np.meshgrid(np.arange(60) + 0.5, np.arange(60) + 0.5)
    clon, clat = transform_arrays(to_ll, x0 + c * 2.1, y0 - r * 2.1)
    base = _brute_mean(t, clon, clat, 2.1)
    assert float(np.sqrt(np.mean((img - base) ** 2))) < 1.0


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Two consecutive TH-1-like nadir scenes of 400 x 400 pixels (5 m) and
    references at 1 x and 4 x their GSD."""
    b = reference_block(str(tmp_path_factory.mktemp("ref") / "b"), factors=(1.0, 4.0))
    b["models"] = {i: read_rpc(p) for i, p in b["paths"]["images"].items()}
    return b


@pytest.fixture(scope="module")
def matched(small):
    """The reference GCPs of the small block from its 1 x reference as
    delivered (default settings): the baseline of the edited references."""
    return _run(small, small["references"][1.0])


def _run(b, reference, **kw):
    return match_reference(b["models"], b["paths"]["images"], reference, b["dem"],
                           ReferenceSettings(**kw))


def _vendor_errors(b, gcps):
    """The baseline: plane error (metres) of the vendor RPC's prediction of
    every measured GCP (its lon, lat and DEM height projected by the RPC),
    scored as the matches are."""
    at = {p: k for k, p in enumerate(gcps.point_id.tolist())}
    k = np.array([at[p] for p in gcps.meas_point_id.tolist()])
    s, l = np.empty(k.size), np.empty(k.size)
    for j, i in enumerate(gcps.meas_image_id.tolist()):
        s[j], l[j] = b["models"][i].project(gcps.lon[k[j]], gcps.lat[k[j]], gcps.h[k[j]])
    predicted = replace(gcps, sample=s, line=l)
    return reference_errors(predicted, b["paths"]["pixel_truth"])


@pytest.mark.parametrize("factor", [1.0, 4.0])
def test_reference_gcps_are_within_a_third_of_the_reference_gsd(small, factor):
    """At 1 x and 4 x the image GSD: the measurements' plane error is at most
    0.3 x the reference's GSD (RMS), and at most half the vendor RPC's own
    error at the same points (the baseline: what the GCPs correct); about
    80 % of the grid cells give a point."""
    gcps = _run(small, small["references"][factor])
    gsd = gcps.reference_gsd
    # Metres on the ground: the grid's 5 m per pixel divided by the
    # projection's scale factor there (within 0.1 % of one inside a UTM zone).
    assert gsd == pytest.approx(5.0 * factor, rel=1e-3)
    err = np.hypot(*reference_errors(gcps, small["paths"]["pixel_truth"]).T)
    base = np.hypot(*_vendor_errors(small, gcps).T)
    rms, rms0 = float(np.sqrt(np.mean(err ** 2))), float(np.sqrt(np.mean(base ** 2)))
    assert rms <= 0.3 * gsd and rms <= 0.5 * rms0, (rms, rms0, gsd)
    cells = sum(r.cells for r in gcps.reports)
    assert gcps.sample.size >= 0.8 * cells, [r for r in gcps.reports]
    print(f"{factor:g} x: {gcps.point_id.size} GCPs, {gcps.sample.size} measurements, plane "
          f"error RMS {rms:.2f} m = {rms / gsd:.3f} x GSD (vendor {rms0:.2f} m)")


def test_a_reference_in_geographic_coordinates_matches_as_well(small, tmp_path):
    """The 4 x reference warped to EPSG:4326 (degrees; cubic resampling,
    GDAL's choice of pixel size): its GSD is read in metres (the geometric
    mean of its pixel's sides at its centre, within 0.1 %), and the matches
    stay within 0.3 x of it (RMS)."""
    from osgeo import gdal
    from rpcblock.core.geometry.geodesy import metres_per_degree
    gdal.UseExceptions()
    ref = str(tmp_path / "geographic.tif")
    ds = gdal.Warp(ref, small["references"][4.0], dstSRS="EPSG:4326", resampleAlg="cubic")
    gt = ds.GetGeoTransform()
    mx, my = metres_per_degree(gt[3] + 0.5 * ds.RasterYSize * gt[5])
    ds = None
    gcps = _run(small, ref)
    assert gcps.reference_gsd == pytest.approx(float(np.sqrt(gt[1] * mx * -gt[5] * my)),
                                               rel=1e-3)
    err = np.hypot(*reference_errors(gcps, small["paths"]["pixel_truth"]).T)
    assert float(np.sqrt(np.mean(err ** 2))) <= 0.3 * gcps.reference_gsd
    assert gcps.sample.size >= 40


def test_reference_gcps_take_their_height_from_the_dem_and_their_sigmas(small):
    """h is the DEM's at the reference's lon, lat; the plane sigma combines
    the reference's GSD with its stated accuracy, the height sigma is the
    DEM's; ids are unique and every measurement names a GCP."""
    gcps = _run(small, small["references"][1.0], reference_accuracy_m=12.0, dem_sigma_m=7.0)
    np.testing.assert_allclose(gcps.h, small["dem"].sample(gcps.lon, gcps.lat), atol=1e-9)
    np.testing.assert_allclose(gcps.sigma_plane, np.hypot(gcps.reference_gsd, 12.0), rtol=1e-9)
    assert gcps.reference_gsd == pytest.approx(5.0, rel=1e-3)    # the grid's 5 m on the ground
    np.testing.assert_allclose(gcps.sigma_height, 7.0)
    assert len(set(gcps.point_id.tolist())) == gcps.point_id.size
    assert set(gcps.meas_point_id.tolist()) == set(gcps.point_id.tolist())
    assert np.all(gcps.n_images == [np.sum(gcps.meas_point_id == p) for p in gcps.point_id])


def _copy_reference(src, dst, edit):
    """A copy of the reference raster ``src`` at ``dst`` after ``edit(ds)``."""
    from osgeo import gdal
    gdal.UseExceptions()
    ds = gdal.GetDriverByName("GTiff").CreateCopy(dst, gdal.Open(src))
    edit(ds)
    ds.FlushCache()
    ds = None
    return dst


def test_a_changed_patch_of_ground_is_rejected_by_the_affine_check(small, tmp_path):
    """A square of the reference pasted 6 pixels (30 m) off, as changed
    ground or a local misregistration would be: its cells correlate at the
    wrong place, and the per-image affine check (1.5 cells) throws them out,
    so every kept measurement stays within 3 m of the truth."""
    def paste(ds):
        a = ds.GetRasterBand(1).ReadAsArray()
        r0, c0 = a.shape[0] // 3, a.shape[1] // 4
        a[r0:r0 + 250, c0:c0 + 250] = a[r0 + 6:r0 + 256, c0 + 6:c0 + 256]
        ds.GetRasterBand(1).WriteArray(a)
    ref = _copy_reference(small["references"][1.0], str(tmp_path / "changed.tif"), paste)
    gcps = _run(small, ref)
    err = np.hypot(*reference_errors(gcps, small["paths"]["pixel_truth"]).T)
    rejected = sum(r.candidates - r.kept for r in gcps.reports)
    assert rejected >= 5 and err.max() <= 3.0, (rejected, err.max())


def test_a_reference_with_inverted_contrast_matches_as_well(small, matched, tmp_path):
    """The 1 x reference with its grey levels inverted (255 - v: snow, or a
    band in which the ground's contrast is reversed) turns every gradient
    correlation's peak negative: its points are matched with inverted
    contrast, about as many as with the reference as delivered (the
    baseline, none of them inverted) and as accurate (plane error RMS
    within 0.3 x the GSD and 10 % of the baseline's)."""
    def invert(ds):
        band = ds.GetRasterBand(1)
        band.WriteArray(255 - band.ReadAsArray())
    ref = _copy_reference(small["references"][1.0], str(tmp_path / "inverted.tif"), invert)
    base = matched
    gcps = _run(small, ref)
    truth = small["paths"]["pixel_truth"]
    rms0 = float(np.sqrt(np.mean(np.sum(reference_errors(base, truth) ** 2, axis=1))))
    rms = float(np.sqrt(np.mean(np.sum(reference_errors(gcps, truth) ** 2, axis=1))))
    assert sum(r.inverted for r in base.reports) == 0
    assert sum(r.inverted for r in gcps.reports) == gcps.sample.size
    assert gcps.sample.size >= 0.9 * base.sample.size, (gcps.sample.size, base.sample.size)
    assert rms <= 0.3 * gcps.reference_gsd and rms <= 1.1 * rms0, (rms, rms0)


def test_a_large_search_radius_goes_through_a_coarser_grid_first(small):
    """One image's RPC 24 pixels (120 m) off and a search radius of 150 m
    (31 cells of 5 m) beyond pyramid_cells (16): the image's shift is found
    on a grid 2 x coarser first and every node searched within 4 cells of
    it; that image's points are found as with the search in one level (the
    baseline, pyramid_cells 100): at least 90 % as many, plane error RMS
    within 0.3 x the GSD and 10 % of the baseline's; the other image's
    points too."""
    import time
    first = sorted(small["models"])[0]
    models = dict(small["models"])
    models[first] = replace(models[first], samp_off=models[first].samp_off + 24.0)
    runs = {}
    for cells in (16, 100):
        t = time.perf_counter()
        gcps = match_reference(models, small["paths"]["images"], small["references"][1.0],
                               small["dem"], ReferenceSettings(max_shift_m=150.0,
                                                               pyramid_cells=cells))
        err = np.sum(reference_errors(gcps, small["paths"]["pixel_truth"]) ** 2, axis=1)
        mine = gcps.meas_image_id == first
        runs[cells] = (int(mine.sum()), float(np.sqrt(err[mine].mean())), int((~mine).sum()),
                       time.perf_counter() - t)
    print(f"coarse first: {runs[16]}, one level: {runs[100]} (measurements of the shifted "
          "image, their plane error RMS in metres, the other image's measurements, seconds)")
    (n, rms, other, _), (n0, rms0, other0, _) = runs[16], runs[100]
    assert n >= 0.9 * n0 and n0 >= 20
    assert rms <= 0.3 * gcps.reference_gsd and rms <= 1.1 * rms0
    assert other >= 0.9 * other0


def test_a_reference_without_crs_is_refused(small, tmp_path):
    ref = _copy_reference(small["references"][1.0], str(tmp_path / "nocrs.tif"),
                          lambda ds: ds.SetProjection(""))
    with pytest.raises(ReferenceImageError, match="no CRS"):
        _run(small, ref)


def test_a_reference_elsewhere_is_refused(small, tmp_path):
    def move(ds):
        gt = list(ds.GetGeoTransform())
        gt[0] += 100_000.0
        ds.SetGeoTransform(gt)
    ref = _copy_reference(small["references"][1.0], str(tmp_path / "far.tif"), move)
    with pytest.raises(ReferenceImageError, match="overlaps none of the images"):
        _run(small, ref)


def test_a_reference_of_nodata_only_is_refused(small, tmp_path):
    def blank(ds):
        band = ds.GetRasterBand(1)
        band.SetNoDataValue(0)
        band.Fill(0)
    ref = _copy_reference(small["references"][1.0], str(tmp_path / "blank.tif"), blank)
    with pytest.raises(ReferenceImageError, match="only nodata"):
        _run(small, ref)


def test_a_reference_without_texture_is_warned_about_with_counts(small, matched, tmp_path):
    """A reference whose ground is flat over the first scene's part (a
    uniform field, a lake): a warning counts that image's cells without a
    match, the other image still gets its points; a reference flat
    everywhere is an error that gives the count."""
    first = sorted(small["models"])[0]
    gcps0 = matched
    mine = gcps0.meas_image_id == first
    lon, lat = gcps0.lon, gcps0.lat

    def flatten(ds):
        from pyproj import Transformer
        gt = ds.GetGeoTransform()
        to = Transformer.from_crs("EPSG:4326", ds.GetProjection(), always_xy=True)
        a = ds.GetRasterBand(1).ReadAsArray()
        at = {p: k for k, p in enumerate(gcps0.point_id.tolist())}
        for p in gcps0.meas_point_id[mine].tolist():
            if np.sum(gcps0.meas_point_id == p) > 1:
                continue
            x, y = to.transform(lon[at[p]], lat[at[p]])
            c, r = int((x - gt[0]) / gt[1]), int((y - gt[3]) / gt[5])
            a[max(0, r - 20):r + 21, max(0, c - 20):c + 21] = 120
        ds.GetRasterBand(1).WriteArray(a)
    ref = _copy_reference(small["references"][1.0], str(tmp_path / "flat.tif"), flatten)
    gcps = _run(small, ref)
    assert any("too little texture" in w and first in w for w in gcps.warnings), gcps.warnings
    other = [r for r in gcps.reports if r.image_id != first][0]
    assert other.kept >= 0.8 * other.cells

    def uniform(ds):
        ds.GetRasterBand(1).Fill(120)
    ref = _copy_reference(small["references"][1.0], str(tmp_path / "uniform.tif"), uniform)
    with pytest.raises(MeasurementError, match=r"cells without a match"):
        _run(small, ref)


def test_matching_stops_at_the_first_poll_after_a_cancel_request(small):
    """The progress callback is polled once per grid node; a request stops
    the matching there, with no later poll."""
    from rpcblock.core.errors import CancelledError
    calls = []

    def progress(fraction):
        calls.append(fraction)
        return len(calls) >= 5
    with pytest.raises(CancelledError, match="cancelled"):
        match_reference(small["models"], small["paths"]["images"], small["references"][4.0],
                        small["dem"], progress=progress)
    assert len(calls) == 5 and calls[-1] < 0.9


def test_settings_are_checked_where_they_are_made():
    from rpcblock.core.errors import SettingsError
    with pytest.raises(SettingsError, match="max_shift_m"):
        ReferenceSettings(max_shift_m=0.0)
    with pytest.raises(SettingsError, match="points_per_image"):
        ReferenceSettings(points_per_image=0)


def _small_problem(tmp_path, control_sigma, reference):
    """helpers.make_small_block with its first four points as GCPs (sigmas
    0.1 m plane, 0.2 m height, or their own ``control_sigma``), those in
    ``reference`` from a reference image: (block, models, measurements,
    control, problem)."""
    from helpers import make_small_block
    from rpcblock.core.data.block import Sigmas, build_problem
    from rpcblock.core.data.measurements import Measurements
    b = make_small_block(str(tmp_path))
    models = {os.path.splitext(os.path.basename(p))[0]: read_rpc(p) for p in b["images"]}
    rows = [r.strip().split(",") for r in open(b["measurements"]).readlines()[1:]]
    meas = Measurements.from_rows([r[0] for r in rows], [r[1] for r in rows],
                                  [float(r[2]) for r in rows], [float(r[3]) for r in rows])
    control = {f"P{k + 1}": (b["lon"][k], b["lat"][k], b["h"][k]) for k in range(4)}
    problem = build_problem(models, meas, control, {}, sigmas=Sigmas(gcp_plane=0.1,
                                                                     gcp_height=0.2),
                            allow_outside=True, control_sigma=control_sigma,
                            reference=reference)
    return b, models, meas, control, problem


def test_gcps_with_their_own_sigmas_are_weighted_by_them(tmp_path):
    """build_problem keeps a GCP's own sigmas (the others take Sigmas'),
    the kernel weights its coordinates by them, and a reference GCP (its
    height read from the DEM) is left out of the GCPs against which the
    DEM correction is fitted."""
    from rpcblock.core.adjust.dem_correction import gcp_dem_heights
    from rpcblock.core.adjust.kernel import point_priors
    from rpcblock.core.adjust.start import initial_state
    from rpcblock.core.data.block import build_problem
    from rpcblock.core.geometry.dem import Dem
    b, models, meas, control, problem = _small_problem(
        tmp_path, {"P1": (5.0, 7.0), "P2": (4.0, float("nan"))}, {"P1", "P2"})
    at = {p: k for k, p in enumerate(problem.point_ids.tolist())}
    plane, height = problem.control_sigmas()
    assert (plane[at["P1"]], height[at["P1"]]) == (5.0, 7.0)
    assert (plane[at["P2"]], height[at["P2"]]) == (4.0, 0.2)
    assert (plane[at["P3"]], height[at["P3"]]) == (0.1, 0.2)
    assert problem.is_reference().sum() == 2 and problem.is_reference()[at["P1"]]
    dem = Dem.open(b["dem"])
    state, _ = initial_state(problem, dem)
    Npp, _ = point_priors(problem, state, 3)
    np.testing.assert_allclose(np.diagonal(Npp[at["P1"]]), [1 / 25, 1 / 25, 1 / 49], rtol=1e-6)
    np.testing.assert_allclose(np.diagonal(Npp[at["P3"]]), [100, 100, 25], rtol=1e-6)
    lon, _, _, _ = gcp_dem_heights(problem, dem)
    assert lon.size == 2
    with pytest.raises(MeasurementError, match="P1"):
        build_problem(models, meas, control, {}, allow_outside=True,
                      control_sigma={"P1": (-1.0, 2.0)})


def test_a_reference_gcp_height_is_a_dem_observation_in_the_adaptive_method(tmp_path):
    """In the adaptive method a reference GCP is plane control whose height
    is one of the DEM's observations: no height prior (its plane weights
    stay), a DEM share in its height like a tie point's (the block's two
    images share one RPC, so the DEM holds the height: a share above one
    half, 0.89 here); a surveyed GCP keeps its height prior and no DEM share. Raising
    the DEM by 20 m (no DEM correction: the surveyed GCPs would fit it)
    raises the reference GCP's adjusted height by its DEM share of 20 m,
    its survey h unchanged, and not the surveyed GCP's. Its height source
    is "dem", in the planar method too (share one), never "survey"."""
    from rpcblock.core.adjust.adaptive import AdaptiveSettings, adaptive_adjustment
    from rpcblock.core.adjust.dem_correction import DemCorrectionMode
    from rpcblock.core.adjust.kernel import (IterationSettings, PointModel, dem_weighted,
                                             point_priors)
    from rpcblock.core.adjust.planar import planar_adjustment
    from rpcblock.core.adjust.result import height_source
    from rpcblock.core.adjust.start import initial_state
    from rpcblock.core.geometry.dem import Dem
    b, _, _, _, problem = _small_problem(tmp_path, {"P1": (5.0, 7.0)}, {"P1"})
    at = {p: k for k, p in enumerate(problem.point_ids.tolist())}
    ref, srv = at["P1"], at["P3"]
    observed = dem_weighted(problem, np.full(problem.n_points, PointModel.DEM_WEIGHTED))
    assert observed[ref] and not observed[srv] and observed.sum() == problem.n_points - 3
    dem = Dem.open(b["dem"])
    state, _ = initial_state(problem, dem)
    Npp, _ = point_priors(problem, state, 3, observed)
    np.testing.assert_allclose(np.diagonal(Npp[ref]), [1 / 25, 1 / 25, 0.0], atol=1e-8)
    np.testing.assert_allclose(np.diagonal(Npp[srv]), [100, 100, 25], rtol=1e-6)
    settings = AdaptiveSettings(IterationSettings(precision=False),
                                dem_correction=DemCorrectionMode.NONE)
    r = adaptive_adjustment(problem, dem, settings)
    assert r.converged
    assert r.dem_share[ref] > 0.5 and r.dem_share[srv] == 0.0
    raised = Dem(heights=dem.heights + 20.0, geotransform=dem.geotransform,
                 crs_wkt=dem.crs_wkt)
    up = adaptive_adjustment(problem, raised, settings)
    # By the DEM's share in its height (the rest is held by the rays).
    assert up.state.h[ref] - r.state.h[ref] == pytest.approx(20.0 * r.dem_share[ref], abs=0.5)
    assert abs(up.state.h[srv] - r.state.h[srv]) < 1.0
    source = height_source(problem, r)
    assert source[ref] == "dem" and source[srv] == "survey"
    # The planar method holds a reference GCP's DEM height: all of it the DEM's.
    planar = planar_adjustment(problem, dem)
    assert planar.dem_share[ref] == 1.0 and height_source(problem, planar)[ref] == "dem"


def _dem_error_at_check_points(b, acc):
    """RMS (metres) of the block's SRTM-like DEM minus the surveyed height
    at the check points of ``acc`` (core CheckAccuracy)."""
    blk = b["block"]
    at = {p: k for k, p in enumerate(blk.point_id.tolist())}
    k = np.array([at[p] for p in acc.point_ids.tolist()])
    d = b["dem"].sample(blk.survey_lon[k], blk.survey_lat[k]) - blk.survey_h[k]
    return float(np.sqrt(np.mean(d ** 2)))


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["th1", "zy3"])
def test_both_presets_reference_gcps_and_the_adjustment_with_them(tmp_path, preset):
    """Both presets, two passes, three views (scenes of 1,000 pixels and
    5 km, as the slow matching tests): at 1 x and 4 x the finest image GSD
    the measurements' plane error is at most 0.3 x the reference's GSD
    (RMS over every measurement; the ZY-3-like forward and backward views,
    3.5 m, are matched at their own GSD when it is coarser: the error of
    the images matched at the reference's GSD and the error in units of the
    matching GSD are printed too), at most half the vendor's; and with 30
    reference GCPs (1 x) the check points' plane RMS comes within 10 % of
    the one with 8 surveyed GCPs, and their height RMS is below the DEM's
    own error at the check points (printed with the free network's)."""
    from helpers import reference_vs_surveyed
    b = reference_block(str(tmp_path / "b"), preset, width=1000, factors=(1.0, 4.0),
                        cameras=("FWD", "NAD", "BWD"), scenes=2 if preset == "th1" else 3,
                        passes=2, scene_length=5000.0)
    b["models"] = {i: read_rpc(p) for i, p in b["paths"]["images"].items()}
    for factor in (1.0, 4.0):
        gcps = _run(b, b["references"][factor])
        gsd = gcps.reference_gsd
        err = np.hypot(*reference_errors(gcps, b["paths"]["pixel_truth"]).T)
        base = np.hypot(*_vendor_errors(b, gcps).T)
        work = {r.image_id: r.gsd_work for r in gcps.reports}
        at_ref = np.array([work[i] <= 1.01 * gsd for i in gcps.meas_image_id.tolist()])
        rms = float(np.sqrt(np.mean(err[at_ref] ** 2)))
        scaled = float(np.sqrt(np.mean((err / np.array(
            [work[i] for i in gcps.meas_image_id.tolist()])) ** 2)))
        print(f"{preset} {factor:g} x: {gcps.point_id.size} GCPs, {err.size} measurements; "
              f"matched at the reference's GSD {rms:.2f} m = {rms / gsd:.3f} x GSD "
              f"({int(at_ref.sum())} measurements); all {np.sqrt(np.mean(err ** 2)):.2f} m = "
              f"{np.sqrt(np.mean(err ** 2)) / gsd:.3f} x reference GSD, {scaled:.3f} x the "
              f"matching GSD; vendor {np.sqrt(np.mean(base ** 2)):.2f} m")
        assert np.sqrt(np.mean(err ** 2)) <= 0.3 * gsd
        assert rms <= 0.3 * gsd and scaled <= 0.3
        assert np.sqrt(np.mean(err ** 2)) <= 0.5 * np.sqrt(np.mean(base ** 2))
        if factor == 1.0:
            surveyed, reference, free = reference_vs_surveyed(b["block"], gcps)
            dem_rms = _dem_error_at_check_points(b, reference)
            print(f"{preset}: check points ({surveyed.n}) with 8 surveyed GCPs plane "
                  f"{surveyed.rms_plane:.2f} m, height {surveyed.rms_z:.2f} m; with 30 "
                  f"reference GCPs plane {reference.rms_plane:.2f} m, height "
                  f"{reference.rms_z:.2f} m; free network plane {free.rms_plane:.2f} m, "
                  f"height {free.rms_z:.2f} m; the DEM's own error there {dem_rms:.2f} m")
            assert reference.n == surveyed.n == free.n
            assert reference.rms_plane <= 1.1 * surveyed.rms_plane
            # Reference GCPs carry no height of their own (theirs is the
            # DEM's): the block's heights come from the rays on the DEM's
            # datum, better than the DEM itself, not as good as a survey.
            assert reference.rms_z < dem_rms


def _plane_rms(small, gcps):
    err = np.hypot(*reference_errors(gcps, small["paths"]["pixel_truth"]).T)
    return float(np.sqrt(np.mean(err ** 2)))


def test_a_reference_in_web_mercator_has_its_ground_gsd(small, tmp_path):
    """The 4 x reference (20 m) warped to EPSG:3857, whose metres are
    1 / cos(lat) of the ground's: its GSD is the ground's (the UTM
    reference's within 1 %), not the grid's (about 1.4 times more at 40 deg),
    and the matches stay within 0.3 x of it."""
    from osgeo import gdal
    gdal.UseExceptions()
    ref = str(tmp_path / "web.tif")
    ds = gdal.Warp(ref, small["references"][4.0], dstSRS="EPSG:3857", resampleAlg="cubic")
    grid = abs(ds.GetGeoTransform()[1])
    ds = None
    gcps = _run(small, ref)
    assert gcps.reference_gsd == pytest.approx(20.0, rel=0.01)
    assert grid > 1.2 * gcps.reference_gsd
    assert _plane_rms(small, gcps) <= 0.3 * gcps.reference_gsd
    assert gcps.sample.size >= 40


def test_a_palette_reference_is_matched_by_its_colours_luminance(small, matched, tmp_path):
    """The 1 x reference as palette indices in a shuffled order (a palette
    GeoTIFF: the indices are not grey levels): matched on the palette's
    luminance it gives the GCPs of the grey reference (the baseline) at
    least 90 % as many, as accurate within 10 %."""
    from osgeo import gdal
    gdal.UseExceptions()
    src = gdal.Open(small["references"][1.0])
    a = src.GetRasterBand(1).ReadAsArray().astype(float)
    grey = np.clip(np.round((a - a.min()) / (a.max() - a.min()) * 255), 0, 255).astype(int)
    perm = np.random.default_rng(0).permutation(256)
    index = np.argsort(perm)[grey].astype(np.uint8)      # index k shows grey perm[k]
    ref = str(tmp_path / "palette.tif")
    ds = gdal.GetDriverByName("GTiff").Create(ref, src.RasterXSize, src.RasterYSize, 1)
    ds.SetGeoTransform(src.GetGeoTransform())
    ds.SetProjection(src.GetProjection())
    table = gdal.ColorTable()
    for k in range(256):
        table.SetColorEntry(k, (int(perm[k]),) * 3 + (255,))
    band = ds.GetRasterBand(1)
    band.WriteArray(index)
    band.SetRasterColorTable(table)
    band.SetRasterColorInterpretation(gdal.GCI_PaletteIndex)
    ds = None
    gcps = _run(small, ref)
    assert gcps.sample.size >= 0.9 * matched.sample.size
    assert _plane_rms(small, gcps) <= 1.1 * _plane_rms(small, matched)


def test_an_alpha_band_masks_the_reference_and_is_not_matched(small, matched, tmp_path):
    """The 1 x reference as RGBA with the first image's half transparent
    (black under alpha 0, as a mosaic's edge): no grid cell there is matched
    on the black (they count as nodata), and band 4, the alpha band, is
    refused by name."""
    from osgeo import gdal
    gdal.UseExceptions()
    src = gdal.Open(small["references"][1.0])
    a = src.GetRasterBand(1).ReadAsArray()
    grey = np.clip(np.round((a - a.min()) / (a.max() - a.min()) * 254) + 1, 1, 255)
    alpha = np.full(a.shape, 255, np.uint8)
    alpha[:, : a.shape[1] // 2] = 0
    grey[alpha == 0] = 0
    ref = str(tmp_path / "rgba.tif")
    ds = gdal.GetDriverByName("GTiff").Create(ref, src.RasterXSize, src.RasterYSize, 4,
                                              gdal.GDT_Byte, ["PHOTOMETRIC=RGB", "ALPHA=YES"])
    ds.SetGeoTransform(src.GetGeoTransform())
    ds.SetProjection(src.GetProjection())
    for k, b in enumerate((grey, grey, grey, alpha)):
        ds.GetRasterBand(k + 1).WriteArray(b.astype(np.uint8))
    ds = None
    gcps = _run(small, ref)
    x_split = src.GetGeoTransform()[0] + 0.5 * a.shape[1] * src.GetGeoTransform()[1]
    from pyproj import Transformer
    to = Transformer.from_crs("EPSG:4326", src.GetProjection(), always_xy=True)
    x, _ = to.transform(gcps.lon, gcps.lat)
    assert np.all(x > x_split - 25 * 5.0)          # none on the transparent half
    assert sum(r.nodata for r in gcps.reports) > sum(r.nodata for r in matched.reports)
    assert _plane_rms(small, gcps) <= 0.3 * gcps.reference_gsd
    with pytest.raises(ReferenceImageError, match="band 4 is its alpha"):
        match_reference(small["models"], small["paths"]["images"], ref, small["dem"], band=4)


def test_a_search_radius_beyond_the_images_is_refused(small):
    """A search radius larger than the largest image's ground (400 px x
    5 m = 2,000 m) is refused by name."""
    with pytest.raises(SettingsError, match=r"MAX_SHIFT_M\) of 2050 m is larger than the "
                                            r"largest image's ground extent \(200\d m\)"):
        _run(small, small["references"][1.0], max_shift_m=2050.0)


@pytest.mark.slow
def test_a_grid_finer_than_a_patch_is_set_half_a_patch_apart(small, matched):
    """100,000 points per image would put the nodes 6 m apart in a 25-cell
    patch: they are set half a patch apart (12 cells x 5 m = 60 m;
    4,000,000 m^2 / 60^2 = 1,111 per image), with a warning that says so
    (slow: about 1,100 nodes matched per image)."""
    import re
    dense = _run(small, small["references"][1.0], points_per_image=100_000)
    warned = [w for w in dense.warnings if "POINTS_PER_IMAGE" in w]
    assert len(warned) == 1, dense.warnings
    spacing, per_image = re.search(r"\((\d+) m\).*about (\d+) per image", warned[0]).groups()
    assert int(spacing) == 60
    assert int(per_image) == pytest.approx(4.0e6 / 60.0 ** 2, rel=0.01)
    assert 2 * matched.point_id.size < dense.point_id.size <= 2 * 1.1 * int(per_image)
