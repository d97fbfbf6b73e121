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


@pytest.mark.slow
def test_detection_by_need_is_as_accurate_as_detection_of_whole_cells(tmp_path):
    """bench/matching.py's block (TH-1-like, 1,000-pixel images, its first
    four), 100 points per pair: cells of 100 pixels, whose 64-pixel cores
    give the candidates. The baseline is the same run with the whole cell as
    the core (``window`` = cell), the area-based detection: the cores match
    to its accuracy (RMS of the errors under 1 px within 5 %; measured
    0.153 px against 0.151), with as many tracks right (to 0.5 %) and cells
    covered (to 1 %). A core that kept its features a patch inside a 64-pixel
    window (44 pixels) gave 0.177 px."""
    spec = th1_like()
    spec = replace(spec, cameras=tuple(replace(c, width=1000) for c in spec.cameras),
                   scene_length=5000.0, passes=(PassSpec("P1", -4000.0), PassSpec("P2", 4000.0)),
                   dems=tuple(d for d in spec.dems if d.name == "srtm_like"))
    block = generate(spec)
    block = subset(block, image_ids=sorted(im.image_id for im in block.images)[:4])
    paths = write_block(block, str(tmp_path / "b"), render_pixels=True)["images"]
    z, gt, _ = block.dems["srtm_like"]
    dem = Dem(heights=z, geotransform=gt, crs_wkt="")
    models = {i: read_rpc(p) for i, p in paths.items()}
    figures = {}
    for name, window in (("by need", 64), ("whole cells", 100)):
        imp, _, reports = match_block(models, paths, dem,
                                      MatchSettings(points_per_pair=100, window=window))
        err, right = score(block, imp)
        cover = sum(r.kept for r in reports) / sum(r.cells for r in reports)
        figures[name] = (float(np.sqrt(np.mean(err[err <= 1.0] ** 2))), right, cover,
                         sum(r.detected_px for r in reports))
    print(figures)
    (rms, right, cover, px), (base_rms, base_right, base_cover, base_px) = figures.values()
    assert px < base_px / 1.5, (px, base_px)
    assert rms <= 1.05 * base_rms, figures
    assert right >= base_right - 0.005 and cover >= base_cover - 0.01, figures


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


class _SiftRecorder:
    """OpenCV with a SIFT that records the size of every image it is given."""

    def __init__(self, cv2, sizes):
        self.cv2, self.sizes = cv2, sizes

    def __getattr__(self, name):
        return getattr(self.cv2, name)

    def SIFT_create(self, *args, **kwargs):  # noqa: N802 (OpenCV's name)
        sift, sizes = self.cv2.SIFT_create(*args, **kwargs), self.sizes

        class Recorded:
            def detectAndCompute(self, image, mask):  # noqa: N802
                sizes.append(image.shape)
                return sift.detectAndCompute(image, mask)
        return Recorded()


def _recorded_match(monkeypatch, models, paths, dem, settings):
    """match_block with every SIFT input's shape recorded."""
    from rpcblock.core.matching import tiepoints
    sizes = []
    cv2 = tiepoints._cv2()
    monkeypatch.setattr(tiepoints, "_cv2", lambda: _SiftRecorder(cv2, sizes))
    out = match_block(models, paths, dem, settings)
    monkeypatch.undo()
    return out, sizes


def test_sift_sees_windows_sized_by_need_not_whole_cells(stereo_pair, monkeypatch):
    """With 16 points per pair on 1,000-pixel images a cell is 250 pixels
    wide. SIFT is given the 64-pixel core at each cell's centre with
    SUPPORT_PX around it in the leading image, and in the other image that
    window widened by the search radius (50 px) and 4 px on each side: no
    image SIFT sees is as wide as a whole cell with its margins (the
    detection of every cell's whole core gives it 270 pixels and more), and
    the pairs' reports count exactly the pixels SIFT was given. The baseline
    is the same run with the whole cell as the first core (``window`` =
    cell): the detection by need reads under a third of its pixels, covers
    as many cells (to 5 %),
    and its matches are as close to the truth (RMS within 25 % or 0.05 px:
    sixteen matches), with as many tracks right (to 5 %)."""
    from rpcblock.core.matching.tiepoints import SUPPORT_PX, window_sides
    block, paths, dem = stereo_pair
    models = {i: read_rpc(p) for i, p in paths.items()}
    need = MatchSettings(points_per_pair=16)
    (imp, _, reports), sizes = _recorded_match(monkeypatch, models, paths, dem, need)
    cell = 1000 / 4
    assert sum(r.wider for r in reports) == 0 and sum(r.textureless for r in reports) == 0
    reach = need.window // 2 + SUPPORT_PX + need.max_bias_px * 1.5 + 4  # |J^-1| rows < 1.5
    assert max(max(s) for s in sizes) <= 2 * reach + 1 < cell + 2 * need.patch, max(sizes)
    assert sum(h * w for h, w in sizes) == sum(r.detected_px for r in reports)
    whole = replace(need, window=int(cell))
    assert window_sides(whole, cell, cell)[0] == int(cell)
    (base, _, base_reports), base_sizes = _recorded_match(monkeypatch, models, paths, dem, whole)
    assert min(max(s) for s in base_sizes) >= cell          # clipped at the image edges
    px, base_px = (sum(h * w for h, w in s) for s in (sizes, base_sizes))
    assert px < base_px / 3, (px, base_px)
    cover = sum(r.kept for r in reports) / sum(r.cells for r in reports)
    base_cover = sum(r.kept for r in base_reports) / sum(r.cells for r in base_reports)
    assert cover >= base_cover - 0.05, (cover, base_cover)
    err, right = score(block, imp)
    base_err, base_right = score(block, base)
    rms, base_rms = (float(np.sqrt(np.mean(e[e <= 1.0] ** 2))) for e in (err, base_err))
    print(f"by need {px / 1e6:.2f} Mpx, {cover:.3f} of the cells, {rms:.3f} px RMS, "
          f"{right:.3f} right; whole cells {base_px / 1e6:.2f} Mpx, {base_cover:.3f}, "
          f"{base_rms:.3f} px, {base_right:.3f}")
    assert rms <= max(1.25 * base_rms, base_rms + 0.05), (rms, base_rms)
    assert right >= base_right - 0.05, (right, base_right)


def _rpc_metadata(size, lon0=5.0, lat0=44.0, gsd=0.5):
    """GDAL RPC metadata of a vertical image of size x size pixels of gsd
    metres: sample east, line south (lon, lat degrees; heights metres above
    the ellipsoid, which move the sample by 0.01 px per metre)."""
    half = size / 2.0
    num_s, num_l, den = [0.0] * 20, [0.0] * 20, [1.0] + [0.0] * 19
    num_s[1], num_s[3], num_l[2] = 1.0, 0.01 * 500.0 / half, -1.0
    fmt = lambda c: " ".join(f"{v:.12e}" for v in c)  # noqa: E731
    return {"LINE_OFF": str(half), "SAMP_OFF": str(half), "LAT_OFF": str(lat0),
            "LONG_OFF": str(lon0), "HEIGHT_OFF": "0", "LINE_SCALE": str(half),
            "SAMP_SCALE": str(half), "LAT_SCALE": str(half * gsd / 110950.0),
            "LONG_SCALE": str(half * gsd / (111320.0 * np.cos(np.radians(lat0)))),
            "HEIGHT_SCALE": "500", "LINE_NUM_COEFF": fmt(num_l), "LINE_DEN_COEFF": fmt(den),
            "SAMP_NUM_COEFF": fmt(num_s), "SAMP_DEN_COEFF": fmt(den)}


def test_a_cell_without_texture_at_its_centre_falls_back_to_a_wider_window(tmp_path):
    """Two 800-pixel images of one seeded texture, the second moved by
    (13, -9) pixels (a pure vendor bias; same RPCs, flat DEM), 16 points per
    pair: cells of 200 pixels, cores of 64, 128 and 200 pixels (each seen
    with SUPPORT_PX around it). The cell centred on (300, 300) is flat
    within 70 pixels of its centre: its first two cores hold no feature, the
    third (the whole cell) does, and the cell still gets its match. The cell
    centred on (500, 500) is flat over the whole cell and its margins: it is
    reported without texture and has
    no match. Every other cell keeps one, and every match finds the
    shift to 0.1 px."""
    import cv2
    from osgeo import gdal
    from rpcblock.core.geometry.dem import write_geotiff
    from rpcblock.core.matching.tiepoints import window_sides
    size, shift = 800, (13, -9)
    rng = np.random.default_rng(7)
    big = cv2.GaussianBlur(rng.integers(0, 256, (size + 40, size + 40)).astype(np.uint8),
                           (0, 0), 2.0).astype(float)
    big = np.clip((big - big.mean()) * 8 + 128, 0, 255)
    for (cx, cy), r in (((300, 300), 70), ((500, 500), 115)):
        big[20 + cy - r:20 + cy + r, 20 + cx - r:20 + cx + r] = 128.0
    paths = {}
    for name, (dx, dy) in (("a", (0, 0)), ("b", shift)):
        # Pixel (s, l) of b shows pixel (s - dx, l - dy) of a.
        img = big[20 - dy:20 - dy + size, 20 - dx:20 - dx + size].astype(np.uint8)
        paths[name] = str(tmp_path / f"{name}.tif")
        ds = gdal.GetDriverByName("GTiff").Create(paths[name], size, size, 1, gdal.GDT_Byte)
        ds.SetMetadata(_rpc_metadata(size), "RPC")
        ds.GetRasterBand(1).WriteArray(img)
        ds = None
    half_deg = size * 0.5 / 110950.0
    write_geotiff(str(tmp_path / "dem.tif"), np.zeros((20, 20)),
                  (5.0 - 2 * half_deg, 4 * half_deg / 20, 0.0, 44.0 + 2 * half_deg, 0.0,
                   -4 * half_deg / 20))
    dem = Dem.open(str(tmp_path / "dem.tif"))
    models = {i: read_rpc(p) for i, p in paths.items()}
    settings = MatchSettings(points_per_pair=16)
    assert window_sides(settings, 200, 200) == [64, 128, 200]
    imp, _, reports = match_block(models, paths, dem, settings)
    (rep,) = reports
    assert rep.cells == 16 and rep.wider == 2 and rep.textureless == 1, rep
    first = imp.image_id == "a"
    pa = dict(zip(imp.point_id[first].tolist(), zip(imp.sample[first], imp.line[first])))
    pb = dict(zip(imp.point_id[~first].tolist(), zip(imp.sample[~first], imp.line[~first])))
    cells = {(int(s // 200), int(l // 200)) for s, l in pa.values()}
    assert (1, 1) in cells and (2, 2) not in cells and len(cells) == rep.kept == 15, cells
    err = [np.hypot(pb[p][0] - s - shift[0], pb[p][1] - l - shift[1]) for p, (s, l) in pa.items()]
    assert max(err) < 0.1, err


def test_a_decimated_window_averages_its_blocks_where_its_scale_says(tmp_path):
    """ImagePixels.window_at_step with step 2: each output pixel is the
    mean of a 2 x 2 block (to the 8-bit rounding), and the pixel of the
    image that the returned scale maps it to, (s - x0 + 0.5) / sx - 0.5, is
    that block's centre: a ramp's value there is the average read."""
    from osgeo import gdal
    from rpcblock.core.matching.tiepoints import ImagePixels
    y, x = np.mgrid[0:64, 0:64].astype(float)
    ramp = 20.0 + 2.0 * x + 1.0 * y
    path = str(tmp_path / "ramp.tif")
    ds = gdal.GetDriverByName("GTiff").Create(path, 64, 64, 1, gdal.GDT_Float32)
    ds.GetRasterBand(1).WriteArray(ramp)
    ds = None
    px = ImagePixels(path)
    px.lo, px.span = 0.0, 255.0                 # levels as written
    full, org = px.window(10, 6, 40, 30)
    half, org2, (sx, sy) = px.window_at_step(10, 6, 40, 30, 2)
    assert org == org2 == (10, 6) and half.shape == (15, 20) and (sx, sy) == (2.0, 2.0)
    blocks = full.astype(float).reshape(15, 2, 20, 2).mean(axis=(1, 3))
    assert np.abs(half - blocks).max() <= 1.0
    i, j = np.mgrid[0:15, 0:20]
    s, l = org[0] + (j + 0.5) * sx - 0.5, org[1] + (i + 0.5) * sy - 0.5
    assert np.abs(half - (20.0 + 2.0 * s + l)).max() <= 1.0


def test_the_stretch_of_a_large_raster_without_overviews_comes_from_a_few_windows(
        tmp_path, monkeypatch):
    """A 2,100 x 2,100 raster (over STRETCH_FULL_PX, no overviews) of a
    seeded texture whose levels drift across the image: its stretch reads
    256 windows of 64 pixels (the pixels of the raster that GDAL is asked
    for, counted through the band: a decimated read asks for them all), and
    lies within 2 % of the span of the whole image's 2nd-98th percentiles.
    With overviews the decimated read of the whole image is used, through
    them."""
    from osgeo import gdal
    from rpcblock.core.matching import tiepoints
    rng = np.random.default_rng(11)
    size = 2100
    y, x = np.mgrid[0:size, 0:size]
    img = (1000 + 3 * x + 2 * y + rng.normal(0, 300, (size, size))).astype(np.float32)
    path = str(tmp_path / "large.tif")
    ds = gdal.GetDriverByName("GTiff").Create(path, size, size, 1, gdal.GDT_Float32,
                                              options=["TILED=YES"])
    ds.GetRasterBand(1).WriteArray(img)
    ds = None
    assert size * size > tiepoints.STRETCH_FULL_PX
    asked = []
    gdal_open = gdal.Open

    class Band:
        def __init__(self, band):
            self.band = band

        def __getattr__(self, name):
            return getattr(self.band, name)

        def ReadAsArray(self, xoff=0, yoff=0, win_xsize=None, win_ysize=None, **kw):  # noqa: N802
            asked.append((win_xsize or self.band.XSize) * (win_ysize or self.band.YSize))
            return self.band.ReadAsArray(xoff, yoff, win_xsize, win_ysize, **kw)

    class Dataset:
        def __init__(self, ds):
            self.ds = ds

        def __getattr__(self, name):
            return getattr(self.ds, name)

        def GetRasterBand(self, k):  # noqa: N802
            return Band(self.ds.GetRasterBand(k))
    monkeypatch.setattr(gdal, "Open", lambda p, *a: Dataset(gdal_open(p, *a)))
    px = tiepoints.ImagePixels(path)
    assert sum(asked) == 16 * 16 * 64 * 64, sum(asked)
    lo, hi = np.percentile(img, [2.0, 98.0])
    assert abs(px.lo - lo) < 0.02 * (hi - lo) and abs(px.span - (hi - lo)) < 0.02 * (hi - lo), \
        (px.lo, px.span, lo, hi - lo)
    ds = gdal_open(path)
    ds.BuildOverviews("AVERAGE", [4])
    ds = None
    asked.clear()
    with_overviews = tiepoints.ImagePixels(path)
    assert with_overviews.band.GetOverviewCount() == 1 and asked == [size * size]
    assert abs(with_overviews.lo - lo) < 0.02 * (hi - lo)
