"""Matching rendered simulated images (core/matching.py), scored against the
simulator's truth: every match's ground point from the true camera and
terrain, projected into the other images by their true cameras."""

import os
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("cv2", reason="OpenCV (python3-opencv) is not installed")

from rpcblock.core.geometry.dem import Dem  # noqa: E402
from rpcblock.core.geometry.rpcformats import read_rpc  # noqa: E402
from rpcblock.core.matching.tiepoints import MatchSettings, match_block  # noqa: E402
from rpcblock.core.simulate.block import PassSpec, generate, subset, th1_like, zy3_like  # noqa
from rpcblock.core.simulate.output import write_block  # noqa: E402
from rpcblock.core.simulate.render import trace_on_terrain  # noqa: E402


def _rendered(spec, folder, cameras=None, width=1000, passes=2):
    spec = replace(spec, cameras=tuple(replace(c, width=width) for c in spec.cameras),
                   scene_length=5000.0, passes=(PassSpec("P1", -4000.0),
                                                PassSpec("P2", 4000.0))[:passes],
                   dems=tuple(d for d in spec.dems if d.name == "srtm_like"))
    block = generate(spec)
    if cameras:
        block = subset(block, cameras=cameras)
    paths = write_block(block, folder, render_pixels=True)
    z, gt, _ = block.dems["srtm_like"]
    return block, paths["images"], Dem(heights=z, geotransform=gt, crs_wkt="")


def _score_tracks(imp, ground_of, pixel_of):
    """Per measurement after a track's first, its distance (pixels) to
    where the track's ground point (``ground_of(image, s, l)`` of its first
    measurement) lies in its image (``pixel_of(image, ground)``); and the
    share of tracks whose every measurement is within 1 px."""
    ground, err, wrong = {}, [], set()
    for p, i, s, l in zip(imp.point_id.tolist(), imp.image_id.tolist(), imp.sample, imp.line):
        if p not in ground:
            ground[p] = ground_of(i, s, l)
            continue
        ts, tl = pixel_of(i, ground[p])
        e = float(np.hypot(s - ts[0], l - tl[0]))
        err.append(e)
        if e > 1.0:
            wrong.add(p)
    return np.array(err), 1.0 - len(wrong) / len(ground)


def score(block, imp):
    """_score_tracks against the simulator's true cameras and terrain."""
    cams = {im.image_id: im.true_camera for im in block.images}
    return _score_tracks(imp, lambda i, s, l: _true_ground(block, cams[i], s, l),
                         lambda i, g: cams[i].ground_to_image(*g))


def _true_ground(block, camera, s, l):
    """The ground point (lon, lat degrees, h metres above the ellipsoid, as
    1-element arrays) seen at pixel (s, l) by ``camera``: its ray traced onto
    the simulator's true terrain."""
    lon, lat = trace_on_terrain(camera, block.terrain, np.array([s]), np.array([l]))
    return lon, lat, block.terrain.height(lon, lat)


def _check(block, paths, dem, points):
    models = {i: read_rpc(p) for i, p in paths.items()}
    imp, sc, reports = match_block(models, paths, dem, MatchSettings(points_per_pair=points))
    err, correct = score(block, imp)
    good = err[err <= 1.0]
    # The cells of the large overlaps (same scene, other view) that hold a match.
    big = [r for r in reports if r.cells >= 0.8 * points]
    cover = min(r.kept / r.cells for r in big)
    return float(np.sqrt(np.mean(good ** 2))), correct, cover, imp


@pytest.fixture(scope="module")
def stereo_pair(tmp_path_factory):
    """One TH-1-like scene seen nadir and forward (22 degrees apart), rendered."""
    folder = str(tmp_path_factory.mktemp("pair") / "b")
    block, paths, dem = _rendered(th1_like(), folder, ("NAD", "FWD"), passes=1)
    block = subset(block, image_ids=sorted(paths)[:2]) if len(paths) > 2 else block
    paths = {i: paths[i] for i in sorted(paths)[:2]}
    return block, paths, dem


def test_rendered_stereo_pair_matches_to_a_fraction_of_a_pixel(stereo_pair):
    """The matches are within 0.3 px of the truth (RMS), at least 95 % of
    the tracks are right in every image, and at least 80 % of the overlap's
    cells hold a point; the matches are at least as precise as the
    simulator's own tie points (0.3 px sigma)."""
    block, paths, dem = stereo_pair
    rms, correct, cover, imp = _check(block, paths, dem, 100)
    assert rms <= 0.3 and correct >= 0.95 and cover >= 0.8, (rms, correct, cover)
    # At least as precise as the simulator's own tie-point measurements.
    assert rms <= block.spec.image_sigma_tp


def test_matching_stops_at_the_first_poll_after_a_cancel_request(stereo_pair):
    """The progress callback is polled once per grid cell of a pair (a SIFT
    window: milliseconds), so a request stops the matching at the next
    cell, inside the pair; the latency is printed (bench figures in the
    README)."""
    import time

    from rpcblock.core.errors import CancelledError
    block, paths, dem = stereo_pair
    models = {i: read_rpc(p) for i, p in paths.items()}
    calls, asked = [], []

    def progress(fraction):
        calls.append(fraction)
        if len(calls) == 20:
            asked.append(time.perf_counter())
        return len(calls) >= 20
    with pytest.raises(CancelledError, match="cancelled"):
        match_block(models, paths, dem, MatchSettings(points_per_pair=100), progress=progress)
    assert len(calls) == 20 and calls[-1] < 1.0      # no poll after the request, inside the pair
    print(f"matching stopped {time.perf_counter() - asked[0]:.4f} s after the request")


@pytest.mark.slow
@pytest.mark.parametrize("preset", [th1_like, zy3_like])
def test_rendered_blocks_of_both_presets(tmp_path, preset):
    """Both presets, all three views, two passes of two or three scenes:
    measurement error at most 0.3 px RMS, at least 95 % of the tracks right,
    tracks over five images and more; 80 % of the large overlaps' cells
    matched."""
    block, paths, dem = _rendered(preset(), str(tmp_path / "b"))
    rms, correct, cover, imp = _check(block, paths, dem, 100)
    assert rms <= 0.3 and correct >= 0.95 and cover >= 0.8, (rms, correct, cover)
    assert rms <= block.spec.image_sigma_tp
    assert len(imp.track_lengths) > 4


def simulated_at(block, imp, seed=11):
    """The simulator's own tie-point measurements at the matched tracks: each
    track's ground point from its first measurement (true camera and
    terrain), projected by the true camera of every image the track is
    matched in, plus the simulator's tie-point noise (``image_sigma_tp``,
    pixels, seeded). Returns (sample, line) beside ``imp``'s rows."""
    cams = {im.image_id: im.true_camera for im in block.images}
    ground = {}
    s_true, l_true = np.empty(imp.sample.size), np.empty(imp.sample.size)
    for k, (p, i, s, l) in enumerate(zip(imp.point_id.tolist(), imp.image_id.tolist(),
                                         imp.sample, imp.line)):
        if p not in ground:
            ground[p] = _true_ground(block, cams[i], s, l)
        ts, tl = cams[i].ground_to_image(*ground[p])
        s_true[k], l_true[k] = ts[0], tl[0]
    rng = np.random.default_rng(seed)
    sigma = block.spec.image_sigma_tp
    return (s_true + rng.normal(0, sigma, s_true.size),
            l_true + rng.normal(0, sigma, l_true.size))


@pytest.mark.slow
def test_geoposition_on_matched_tie_points_is_as_accurate_as_on_the_simulated_ones(tmp_path):
    """Matched tie points replace the simulator's own; the GCP and
    check-point measurements stay, and every run takes geoposition's default
    path (adaptive method, the bias model supported by the GCPs). Two
    baselines, both the simulator's own tie points (0.3 px noise):

    - its 32 points: 32 matched tracks, drawn five times, must give a median
      check-point RMS within 5 % of it in plane and in height (2, 4 and 8
      GCPs);
    - the same points as the matched tracks (about 1,800): the simulator's
      measurements of each matched track's true ground point. All matched
      tracks must come within 5 % of it in plane and height, with 0, 2, 4
      and 8 GCPs. Against the 32-point baseline the dense sets differ by
      density, not by matching, and both differ alike (printed)."""
    from rpcblock.core.adjust.adaptive import AdaptiveSettings, adaptive_adjustment
    from rpcblock.core.adjust.kernel import IterationSettings
    from rpcblock.core.data.block import build_problem, supported_bias_model
    from rpcblock.core.data.measurements import Measurements
    from rpcblock.core.products.accuracy import check_accuracy
    from rpcblock.core.simulate.scenario import make_scenario
    block, paths, dem = _rendered(th1_like(), str(tmp_path / "b"))
    models = {i: read_rpc(p) for i, p in paths.items()}
    imp, _, _ = match_block(models, paths, dem, MatchSettings(points_per_pair=100))
    m = block.measurements
    tracks = np.unique(imp.point_id)
    sim_sample, sim_line = simulated_at(block, imp)

    def rms(problem, sc):
        r = adaptive_adjustment(problem, sc.dem,
                                AdaptiveSettings(IterationSettings(precision=False)))
        assert r.converged
        return check_accuracy(problem, r.state)

    for n_gcp in (0, 2, 4, 8):
        sc = make_scenario(block, n_gcp, "srtm_like")
        base = sc.problem
        model, _ = supported_bias_model(base.bias_model, n_gcp)
        base = replace(base, bias_model=model)
        surveyed = np.isin(m.point_id, base.point_ids[base.role != 2])
        survey = {p: tuple(base.survey[k]) for k, p in enumerate(base.point_ids.tolist())}
        roles = dict(zip(base.point_ids.tolist(), base.role.tolist()))

        def with_tracks(keep, sample=imp.sample, line=imp.line):
            sel = np.isin(imp.point_id, keep)
            n = int(surveyed.sum()) + int(sel.sum())
            meas = Measurements(point_id=np.r_[m.point_id[surveyed], imp.point_id[sel]],
                                image_id=np.r_[m.image_id[surveyed], imp.image_id[sel]],
                                sample=np.r_[m.sample[surveyed], sample[sel]],
                                line=np.r_[m.line[surveyed], line[sel]],
                                row=np.arange(1, n + 1))
            return build_problem({i: models[i] for i in base.image_ids}, meas,
                                 {p: v for p, v in survey.items() if roles[p] == 0},
                                 {p: v for p, v in survey.items() if roles[p] == 1},
                                 model, base.sigmas)
        ref = rms(base, sc)
        assert ref.n >= 18
        if n_gcp:
            n_sim = int(np.sum(base.role == 2))
            draws = [rms(with_tracks(np.random.default_rng(seed).choice(tracks, n_sim,
                                                                         replace=False)), sc)
                     for seed in range(5)]
            assert all(d.n == ref.n for d in draws)
            plane = np.median([d.rms_plane for d in draws]) / ref.rms_plane
            height = np.median([d.rms_z for d in draws]) / ref.rms_z
            assert plane <= 1.05 and height <= 1.05, (n_gcp, plane, height)
        full = with_tracks(tracks)
        assert full.n_points > 10 * base.n_points
        acc = rms(full, sc)
        dense = rms(with_tracks(tracks, sim_sample, sim_line), sc)
        print(f"{n_gcp} GCPs: all {full.n_points} points, matched against simulated at the "
              f"same tracks {acc.rms_plane / dense.rms_plane - 1:+.1%} / "
              f"{acc.rms_z / dense.rms_z - 1:+.1%} (plane / height); against the simulator's "
              f"{int(np.sum(base.role == 2))} matched {acc.rms_plane / ref.rms_plane - 1:+.1%} / "
              f"{acc.rms_z / ref.rms_z - 1:+.1%}, simulated "
              f"{dense.rms_plane / ref.rms_plane - 1:+.1%} / {dense.rms_z / ref.rms_z - 1:+.1%}"
              + (f"; 32 matched (median of 5) {plane - 1:+.1%} / {height - 1:+.1%}"
                 if n_gcp else ""))
        assert acc.n == dense.n == ref.n
        assert acc.rms_plane <= 1.05 * dense.rms_plane, (n_gcp, dense.rms_plane, acc.rms_plane)
        assert acc.rms_z <= 1.05 * dense.rms_z, (n_gcp, dense.rms_z, acc.rms_z)


def score_with_truth_files(paths_truth, imp):
    """_score_tracks from the written truth files alone (no camera, no
    terrain): each track's ground point from its first measurement's pixel
    truth, and its pixel in every other image from that image's truth."""
    from rpcblock.core.simulate.render import PixelTruth
    truth = {i: PixelTruth.read(p) for i, p in paths_truth.items()}
    return _score_tracks(imp, lambda i, s, l: truth[i].ground([s], [l]),
                         lambda i, g: truth[i].pixel(*g))


def test_the_pixel_truth_files_score_matches_as_the_cameras_do(stereo_pair):
    """The truth written beside rendered images (truth/<image>.tif) gives
    every match the same error as the true cameras and terrain, to 0.02 px
    (measured up to 0.014 px: the pixels were rendered through the bilinear
    nodes, which the exact rays of the cameras are not; the files hold
    what was rendered)."""
    block, paths, dem = stereo_pair
    folder = os.path.dirname(os.path.dirname(next(iter(paths.values()))))
    truth = {i: os.path.join(folder, "truth", i + ".tif") for i in paths}
    models = {i: read_rpc(p) for i, p in paths.items()}
    imp, _, _ = match_block(models, paths, dem, MatchSettings(points_per_pair=40))
    by_camera, correct = score(block, imp)
    by_file, correct_file = score_with_truth_files(truth, imp)
    assert by_camera.size > 20
    assert np.max(np.abs(by_file - by_camera)) < 0.02, np.max(np.abs(by_file - by_camera))
    assert correct_file == correct


def test_the_correlation_refines_a_match_to_a_twentieth_of_a_pixel(tmp_path):
    """_refine on a smooth random texture and a copy of it shifted by a
    known sub-pixel amount (bicubic resampling of a band-limited texture,
    exact to about 0.01 px): started up to 2 px off, twelve refined
    positions are within 0.05 px of the truth RMS and 0.1 px each (measured
    0.03 / 0.06 px). The correlation peak alone (integer steps from the
    start) leaves up to half a pixel."""
    from osgeo import gdal
    from rpcblock.core.matching.tiepoints import ImagePixels, _cv2, _refine
    from scipy.ndimage import gaussian_filter, map_coordinates
    rng = np.random.default_rng(3)
    size = 200
    texture = gaussian_filter(rng.normal(0, 1, (size, size)), 2.0)
    texture = 40 + 170 * (texture - texture.min()) / np.ptp(texture)
    shift = np.array([0.37, -0.23])           # B(x, y) = A(x + 0.37, y - 0.23)
    y, x = np.mgrid[0:size, 0:size].astype(float)
    shifted = map_coordinates(texture, [y + shift[1], x + shift[0]], order=3, mode="reflect")
    paths = []
    for name, a in (("a", texture), ("b", shifted)):
        p = str(tmp_path / f"{name}.tif")
        ds = gdal.GetDriverByName("GTiff").Create(p, size, size, 1, gdal.GDT_Float32)
        ds.GetRasterBand(1).WriteArray(a)
        ds = None
        paths.append(p)
    pa, pb = ImagePixels(paths[0]), ImagePixels(paths[1])
    pb.lo, pb.span = pa.lo, pa.span           # one stretch for both: same radiometry
    errors = []
    for sa, la in rng.integers(40, size - 40, (12, 2)).tolist():
        start = np.array([sa, la]) - shift + rng.uniform(-2, 2, 2)
        out = _refine(_cv2(), pa, pb, sa, la, start[0], start[1], np.eye(2), 10)
        assert out is not None
        errors.append(np.hypot(out[0] - (sa - shift[0]), out[1] - (la - shift[1])))
    assert np.sqrt(np.mean(np.square(errors))) < 0.05 and max(errors) < 0.1, errors


def test_the_geometric_check_allows_the_parallax_of_the_dem_error_and_no_more():
    """_bias_inliers on synthetic matches: an affine bias from predicted to
    found pixels, each match moved along its own height direction (B pixels
    per metre, as in a stereo pair) by the DEM's error at it. Within the
    allowed height error the matches stay; off the affine across that
    direction, or beyond the allowed height along it, they go."""
    from rpcblock.core.matching.tiepoints import _bias_inliers
    rng = np.random.default_rng(5)
    n = 200
    pred = rng.uniform(0, 5000, (n, 2))
    bias = np.array([[1.0002, 0.0003], [-0.0001, 0.9998], [12.5, -7.25]])
    along = np.column_stack([rng.normal(0.25, 0.02, n), rng.normal(0.02, 0.01, n)])
    dem_error = rng.uniform(-25.0, 25.0, n)                   # metres, within the allowed 30
    found = np.column_stack([pred, np.ones(n)]) @ bias + dem_error[:, None] * along \
        + rng.normal(0, 0.3, (n, 2))
    across = np.column_stack([-along[:, 1], along[:, 0]])
    across /= np.hypot(*across.T)[:, None]
    found[:10] += 6.0 * across[:10]                          # off the bias across
    found[10:20] += 80.0 * along[10:20]                      # heights 80 m beyond the DEM
    inl = _bias_inliers(pred, found, along, tol_px=2.0, reach_m=30.0)
    assert not inl[:20].any()
    assert inl[20:].all()
    # A plain affine check (no height allowed) loses the parallax matches.
    plain = _bias_inliers(pred, found, along, tol_px=2.0, reach_m=0.0)
    assert plain[20:].mean() < 0.5
    np.testing.assert_array_equal(inl, _bias_inliers(pred, found, along, 2.0, 30.0))


def test_matches_outside_an_rpc_domain_are_left_out_as_the_intake_does():
    """The matcher keeps a match only where the intake will
    (RpcModel.pixels_outside_domain): of a crop RPC's raster pixels (far
    outside its image normalisation) none is dropped; a pixel whose ground
    position lies 2.5 longitude scales off is."""
    from helpers import shared
    from rpcblock.core.geometry.rpcformats import read_rpc
    from rpcblock.core.matching.tiepoints import _inside_domain
    a, b = (read_rpc(shared("s2p_pair", n + ".tif")) for n in ("img_01", "img_02"))
    s, l = a.pixel_grid(4)
    rows = np.stack([s, l, s, l], axis=1)
    fs, fl = a.project(a.lon_off + 2.5 * a.lon_scale, a.lat_off, a.height_off)
    rows[3, :2] = float(fs), float(fl)
    _, _, kept = _inside_domain({"a": a, "b": b}, "a", "b", rows)
    assert len(kept) == len(rows) - 1 and not np.any(np.all(kept == rows[3], axis=1))
