"""The adaptive method (3D points with DEM heights as observations) against the
explicit methods on the simulator's presets, its variance components, its DEM
correction and the bundle adjustment of mixed blocks."""

from dataclasses import replace

import numpy as np
import pytest
from helpers import with_blunders
from rpcblock.core.adjust.adaptive import AdaptiveSettings, adaptive_adjustment
from rpcblock.core.adjust.bundle import IllConditionedError, bundle_adjustment
from rpcblock.core.adjust.dem_correction import DemCorrectionMode, fit_dem_correction
from rpcblock.core.adjust.kernel import IterationSettings
from rpcblock.core.adjust.l1 import L1_ITERATION, L1Settings, l1_refinement
from rpcblock.core.adjust.planar import planar_adjustment
from rpcblock.core.adjust.result import height_source
from rpcblock.core.adjust.start import initial_state
from rpcblock.core.data.block import BiasModel, Role
from rpcblock.core.geometry.dem import Dem
from rpcblock.core.products.accuracy import check_accuracy
from rpcblock.core.simulate.block import stereo_beside_nadir, subset
from rpcblock.core.simulate.scenario import make_scenario

VIEWS = {"N": ("NAD",), "N+F": ("NAD", "FWD"), "N+F+B": ("NAD", "FWD", "BWD")}
#: GCPs of each preset, as in the issue's table: the ZY-3-like block with 4
#: (its biases are tens of metres), the TH-1-like block with 8.
GCPS = {"th1": 8, "zy3": 4}


@pytest.fixture(scope="module")
def blocks(presets):
    return presets


def _accuracy(problem, state):
    a = check_accuracy(problem, state)
    return np.array([a.rms_plane, a.rms_z])


def _all_methods(block, n_gcp, dem_name):
    """Check-point RMS (plane, height) of no adjustment, the three explicit
    methods (None where the bundle refuses) and the adaptive method."""
    sc = make_scenario(block, n_gcp, dem_name)
    prob, dem = sc.problem, sc.dem
    start, _ = initial_state(prob, dem)
    out = {"none": _accuracy(prob, start)}
    p = planar_adjustment(prob, dem, state=start)
    out["planar"] = _accuracy(prob, p.state)
    out["planar+L1"] = _accuracy(prob, l1_refinement(
        prob, dem, p.state, L1Settings(iteration=replace(L1_ITERATION, precision=False))).state)
    try:
        out["bundle"] = _accuracy(prob, bundle_adjustment(prob, dem, state=start).state)
    except IllConditionedError:
        out["bundle"] = None
    out["adaptive"] = _accuracy(prob, adaptive_adjustment(prob, dem, state=start).state)
    return out


def _check_row(out, factor):
    """The adaptive method within ``factor`` of the best explicit method, in
    plane and in height; and its 3D RMS at most 0.9 of no adjustment's."""
    explicit = np.array([v for k, v in out.items() if k not in ("none", "adaptive")
                         and v is not None])
    best = explicit.min(axis=0)
    got = out["adaptive"]
    assert got[0] <= factor * best[0], (got, best, out)
    assert got[1] <= factor * best[1], (got, best, out)
    assert np.hypot(*got) <= 0.9 * np.hypot(*out["none"]), out


def _views(block, name):
    return stereo_beside_nadir(block) if name == "mixed" else subset(block, cameras=VIEWS[name])


ROWS = [(p, v, d) for p in ("th1", "zy3") for v in ("N", "N+F", "mixed", "N+F+B")
        for d in ("srtm_like", "aster_like")]
#: In the quick suite: a weak, a stereo and a mixed block of each preset.
FAST_ROWS = [("th1", "N", "srtm_like"), ("th1", "mixed", "srtm_like"),
             ("zy3", "N+F", "srtm_like"), ("zy3", "N+F+B", "aster_like")]


@pytest.mark.parametrize("preset,views,dem", FAST_ROWS)
def test_adaptive_is_as_good_as_the_best_method(blocks, preset, views, dem):
    """Within 5 % of the best explicit method in plane and in height (the
    issue's criterion; figures of every row: scripts/methods_table.py)."""
    _check_row(_all_methods(_views(blocks[preset], views), GCPS[preset], dem), 1.05)


#: The row where the L1 solution's heights (its image parameters, the points
#: intersected by least squares) beat the adaptive method's by more than 5 %
#: (3.05 against 3.24 m; README, "Every geometry, one default"): the default
#: DEM offset comes from the 8 GCP heights alone (-4.05 m, L1's -3.84 m);
#: DEM_CORRECTION=1 gives 3.08 m. Strict, so that closing it shows.
L1_HEIGHTS_BETTER = ("th1", "N+F", "srtm_like")


@pytest.mark.slow
@pytest.mark.parametrize("preset,views,dem", [
    r if r != L1_HEIGHTS_BETTER else pytest.param(*r, marks=pytest.mark.xfail(
        strict=True, reason="the L1 solution's heights are 6 % better on this row"))
    for r in ROWS if r not in FAST_ROWS])
def test_adaptive_is_as_good_as_the_best_method_full(blocks, preset, views, dem):
    _check_row(_all_methods(_views(blocks[preset], views), GCPS[preset], dem), 1.05)


def test_bundle_adjusts_a_mixed_block_and_places_weak_points_on_the_dem(blocks):
    """ZY-3-like stereo pair beside adjacent nadir scenes: points seen only by
    nadir scenes are placed on the DEM (and counted in a warning), the
    others intersected; the result beats no adjustment by far."""
    sc = make_scenario(stereo_beside_nadir(blocks["zy3"]), 4, "srtm_like")
    start, _ = initial_state(sc.problem, sc.dem)
    r = bundle_adjustment(sc.problem, sc.dem, state=start)
    assert r.converged
    placed = [w for w in r.warnings if "placed on the DEM" in w]
    assert len(placed) == 1
    n_on_dem = int(np.sum(r.dem_share == 1.0))
    free = sc.problem.role != Role.CONTROL
    assert placed[0].startswith(f"{n_on_dem} of {int(free.sum())} ") and n_on_dem > 0
    assert np.sum(r.dem_share[free] == 0.0) == free.sum() - n_on_dem > 0
    on = r.dem_share == 1.0
    assert np.allclose(r.state.h[on], sc.dem.sample(r.state.lon[on], r.state.lat[on]))
    assert _accuracy(sc.problem, r.state)[0] < 0.2 * _accuracy(sc.problem, start)[0]


def test_bundle_refuses_a_nadir_block_and_names_the_adaptive_method(blocks):
    sc = make_scenario(subset(blocks["th1"], cameras=("NAD",)), 8, "srtm_like")
    with pytest.raises(IllConditionedError, match="METHOD 3"):
        bundle_adjustment(sc.problem, sc.dem)


def test_heights_come_from_the_dem_or_the_rays_as_the_geometry_says(blocks):
    weak = make_scenario(subset(blocks["th1"], cameras=("NAD",)), 8, "srtm_like")
    strong = make_scenario(blocks["th1"], 8, "srtm_like")
    r_weak = adaptive_adjustment(weak.problem, weak.dem)
    r_strong = adaptive_adjustment(strong.problem, strong.dem)
    tie_w = weak.problem.role != Role.CONTROL
    tie_s = strong.problem.role != Role.CONTROL
    assert np.all(height_source(weak.problem, r_weak)[tie_w] == "dem")
    assert np.min(r_weak.dem_share[tie_w]) > 0.95
    src = height_source(strong.problem, r_strong)
    assert np.mean(src[tie_s] == "rays") > 0.9
    assert set(src[~tie_s]) == {"survey"}


def test_variance_components_recover_the_simulated_sigmas(blocks):
    """Three-view TH-1-like block, start values far off (1 px for the 0.3 px
    of simulated tie-point noise and the 0.5 px of the surveyed points, 20 m
    for a DEM whose error is about 4.6 m): the estimates come close to the
    truth, the two image sigmas within 10 %, the
    DEM sigma between 0.7 times the DEM's error about its mean and its RMS
    error at the points (its mean is mostly removed by the correction and
    shared by all points, not random)."""
    sc = make_scenario(blocks["th1"], 8, "srtm_like")
    prob = replace(sc.problem, sigmas=replace(sc.problem.sigmas, image_tp=1.0, image_gcp=1.0,
                                              dem=20.0))
    r = adaptive_adjustment(prob, sc.dem)
    assert r.sigma_px == pytest.approx(blocks["th1"].spec.image_sigma_tp, rel=0.10)
    assert r.sigmas.image_gcp == pytest.approx(blocks["th1"].spec.image_sigma_gcp, rel=0.10)
    free = prob.role != Role.CONTROL
    err = sc.dem.sample(sc.truth[free, 0], sc.truth[free, 1]) - sc.truth[free, 2]
    raw = float(np.sqrt(np.mean(err ** 2)))
    centred = float(np.std(err))
    assert 0.7 * centred < r.sigma_dem < raw, (r.sigma_dem, centred, raw)
    fixed = adaptive_adjustment(prob, sc.dem, AdaptiveSettings(estimate_sigmas=False))
    assert fixed.sigma_px is None and fixed.sigma_dem is None


def _flat_problem(n_gcp, offset, noise, rng):
    """A stand-in problem of GCPs over a flat DEM at 100 m: GCP heights
    100 + offset + noise (metres)."""
    from rpcblock.core.data.block import Problem
    lon = 116.0 + rng.uniform(0, 0.2, n_gcp)
    lat = 38.0 + rng.uniform(0, 0.2, n_gcp)
    h = 100.0 + offset + noise * rng.standard_normal(n_gcp)
    z = np.full((40, 40), 100.0)
    dem = Dem(heights=z, geotransform=(115.9, 0.01, 0.0, 38.3, 0.0, -0.01), crs_wkt="",
              path="flat")
    prob = Problem(image_ids=[], rpcs=[], point_ids=np.array([f"G{k}" for k in range(n_gcp)]),
                   role=np.full(n_gcp, Role.CONTROL), survey=np.stack([lon, lat, h], axis=1),
                   obs_point=np.zeros(0, int), obs_image=np.zeros(0, int), sample=np.zeros(0),
                   line=np.zeros(0), obs_row=np.zeros(0, int))
    return prob, dem, h - 100.0


def test_dem_correction_terms_from_the_gcps(rng):
    """The DEM correction from the GCPs: its offset is the least-squares one
    (the mean difference), its sigma combines the scatter with the prior DEM
    sigma, it is applied shrunk by its significance; a tilt is kept only
    where it is significant, and never from fewer than 5 GCPs."""
    prob, dem, d = _flat_problem(8, 5.0, 1.0, rng)
    c = fit_dem_correction(prob, dem, sigma_dem=1.0)
    assert c.estimate[0] == pytest.approx(np.mean(d), abs=1e-9)     # least squares, not L1
    s2 = (np.sum((d - d.mean()) ** 2) + 2 * 1.0) / (7 + 2)           # 7 + 2 degrees of freedom
    assert c.sigma[0] == pytest.approx(np.sqrt(s2 / 8), rel=1e-9)
    # A clear offset (5 m, sigma 0.4 m) is applied nearly whole.
    assert c.applied[0] == pytest.approx(c.estimate[0] ** 3 / (c.estimate[0] ** 2
                                                               + c.sigma[0] ** 2))
    assert c.applied[0] > 0.99 * c.estimate[0]
    prob, dem, d = _flat_problem(3, 1.0, 5.0, np.random.default_rng(3))
    c = fit_dem_correction(prob, dem, sigma_dem=5.0)
    assert np.isnan(c.estimate[1]) and c.applied[1] == 0.0
    assert fit_dem_correction(_flat_problem(2, 1.0, 1.0, rng)[0], dem, 1.0) is None
    # 12 GCPs over the block: a real tilt of 0.5 m/km north is kept, noise
    # alone gives none.
    prob, dem, d = _flat_problem(12, 0.0, 0.3, np.random.default_rng(5))
    lonlat = (prob.survey[:, 0], prob.survey[:, 1])
    assert np.all(fit_dem_correction(prob, dem, 0.3, lonlat).applied[1:] == 0.0)
    north_km = (prob.survey[:, 1] - prob.survey[:, 1].mean()) * 111.0
    tilted = replace(prob, survey=prob.survey + np.stack(
        [0 * north_km, 0 * north_km, 0.5 * north_km], axis=1))
    c = fit_dem_correction(tilted, dem, 0.3, lonlat)
    assert c.applied[2] == pytest.approx(0.5, abs=0.05) and c.applied[1] == 0.0
    # Few GCPs on a rough DEM (3 GCPs, a 1 m offset under 5 m of scatter):
    # over 400 draws the shrunk offset errs less than the plain estimate.
    err_est, err_applied = [], []
    for k in range(400):
        prob, dem, d = _flat_problem(3, 1.0, 5.0, np.random.default_rng(100 + k))
        c = fit_dem_correction(prob, dem, sigma_dem=5.0)
        err_est.append(c.estimate[0] - 1.0)
        err_applied.append(c.applied[0] - 1.0)
    assert np.mean(np.square(err_applied)) < 0.6 * np.mean(np.square(err_est))


def test_dem_correction_is_estimated_with_the_adjustment(blocks):
    """ZY-3-like stereo pair beside nadir scenes, ASTER-like DEM, 4 GCPs:
    the joint estimate of the DEM offset comes within 0.5 m (and its sigma)
    of the DEM's true mean error at the points, where the GCPs alone are
    more than 2 m off (0.6 m for a true 3.0 m)."""
    sc = make_scenario(stereo_beside_nadir(blocks["zy3"]), 4, "aster_like")
    r = adaptive_adjustment(sc.problem, sc.dem,
                            AdaptiveSettings(dem_correction=DemCorrectionMode.JOINT))
    free = sc.problem.role != Role.CONTROL
    true = -float(np.mean(sc.dem.sample(sc.truth[free, 0], sc.truth[free, 1])
                          - sc.truth[free, 2]))
    c = r.dem_correction
    assert abs(c.estimate[0] - true) < min(0.5, c.sigma[0])
    assert np.array_equal(r.state.dem_bias, c.applied)
    gcp_only = fit_dem_correction(sc.problem, sc.dem, sc.problem.sigmas.dem)
    assert abs(gcp_only.estimate[0] - true) > 2.0


def test_adaptive_finds_blunders(blocks):
    """5 % of the tie-point measurements moved by 20-100 px: the robust stage
    leaves every one of them out, and the check points stay within 10 % of
    the clean run."""
    sc = make_scenario(subset(blocks["th1"], cameras=VIEWS["N+F"]), 8, "srtm_like")
    prob = sc.problem
    clean = _accuracy(prob, adaptive_adjustment(prob, sc.dem).state)
    dirty, bad = with_blunders(prob, 0.05, seed=42)
    r = adaptive_adjustment(dirty, sc.dem)
    assert set(bad.tolist()) <= set(np.nonzero(r.flagged)[0].tolist())
    got = _accuracy(dirty, r.state)
    assert got[0] <= 1.10 * clean[0] and got[1] <= 1.10 * clean[1], (got, clean)


def test_free_network_keeps_the_priors_that_hold_its_datum(blocks):
    """Without GCPs the priors of the linear bias terms hold the block's
    scale and rotation: their sigma is not estimated (the other sigmas
    are), there is no DEM correction, and the run converges."""
    sc = make_scenario(subset(blocks["th1"], cameras=VIEWS["N+F"]), 0, "srtm_like")
    r = adaptive_adjustment(sc.problem, sc.dem)
    assert r.converged
    assert r.sigmas.bias_linear == sc.problem.sigmas.bias_linear
    assert r.sigma_px != sc.problem.sigmas.image_tp
    assert r.dem_correction is None and np.all(r.state.dem_bias == 0.0)
    with8 = adaptive_adjustment(make_scenario(subset(blocks["th1"], cameras=VIEWS["N+F"]), 8,
                                              "srtm_like").problem, sc.dem)
    assert with8.sigmas.bias_linear != sc.problem.sigmas.bias_linear


def test_dem_declustering_counts_the_points_within_the_radius():
    """1 / n with n the points within the radius (itself included), against
    a count over geodesic distances (pyproj); GCPs and points farther apart
    keep 1."""
    from pyproj import Geod
    from rpcblock.core.adjust.dem_correction import dem_declustering
    from rpcblock.core.data.block import State
    rng = np.random.default_rng(7)
    lon = 110.0 + rng.uniform(0, 0.05, 300)
    lat = 34.0 + rng.uniform(0, 0.05, 300)
    lon[-1], lat[-1] = 111.0, 35.0               # alone
    st = State(bias=np.zeros((1, 6)), lon=lon, lat=lat, h=np.zeros(300))
    points = np.ones(300, bool)
    points[:5] = False                           # GCPs
    f = dem_declustering(st, points, 500.0)
    sel = np.nonzero(points)[0]
    geod = Geod(ellps="WGS84")
    checked = 0
    for i in sel:
        _, _, d = geod.inv(np.full(sel.size, lon[i]), np.full(sel.size, lat[i]), lon[sel], lat[sel])
        # The local metric frame and the geodesic differ by far less than
        # 1 m here: points that close to the radius are not counted on.
        if np.any(np.abs(d - 500.0) < 1.0):
            continue
        assert f[i] == pytest.approx(1.0 / np.sum(d <= 500.0)), i
        checked += 1
    assert checked > 250
    assert np.all(f[:5] == 1.0) and f[-1] == 1.0 and f[sel[:-1]].min() < 0.2


def test_dense_tie_points_do_not_pull_the_block_through_the_dem(simulated):
    """A triplet with 10,000 tie points and 8 GCPs, DEM heights over-trusted
    (sigma_DEM 0.5 m held, its true error 2.9 m): taken as independent, the
    DEM heights pull the check points to 1.7 times the 3D adjustment's
    error without any DEM; declustered (the default) they stay within 15 %
    of it, and the heights as good as with independent weights."""
    from rpcblock.core.simulate.block import large_block
    sc = make_scenario(simulated(large_block(3, 10000)), 8, "srtm_like")
    prob = replace(sc.problem, sigmas=replace(sc.problem.sigmas, dem=0.5))
    start, _ = initial_state(prob, sc.dem)
    no_dem = _accuracy(prob, bundle_adjustment(prob, sc.dem, state=start).state)
    fixed = dict(iteration=IterationSettings(precision=False), estimate_sigmas=False,
                 choose_bias_model=False)
    independent = _accuracy(prob, adaptive_adjustment(
        prob, sc.dem, AdaptiveSettings(dem_cluster=0.0, **fixed), state=start).state)
    got = _accuracy(prob, adaptive_adjustment(prob, sc.dem, AdaptiveSettings(**fixed),
                                              state=start).state)
    assert independent[0] > 1.5 * no_dem[0], (independent, no_dem)
    assert got[0] <= 1.15 * no_dem[0], (got, no_dem)
    assert got[1] <= 1.05 * independent[1], (got, independent)


def test_a_least_squares_stage_at_its_iteration_limit_is_not_hidden_by_the_declustered_one(
        simulated):
    """Four iterations: the variance-component stage stops at its limit, the
    declustered stage after it converges; the result is not converged."""
    from rpcblock.core.simulate.block import large_block
    sc = make_scenario(simulated(large_block(3, 3000)), 8, "srtm_like")
    r = adaptive_adjustment(sc.problem, sc.dem, AdaptiveSettings(
        IterationSettings(max_iterations=4, precision=False)))
    stages = [h["stage"] for h in r.history]
    assert stages.count("least squares") == 4 and 0 < stages.count("declustered DEM") < 4
    assert not r.converged and "iteration limit" in r.reason


def test_the_log_and_the_report_say_what_the_rays_could_not_measure(blocks, tmp_path):
    """TH-1-like nadir scenes, 8 GCPs: the passes are 2.7 degrees apart, so
    a tie point's intersected height has a sigma of about 0.3 px x 5 m /
    tan(2.7 deg) = 32 m, far above the 4.6 m of the DEM: no point's rays see
    heights. The DEM's scatter and the DEM offset then come from the GCPs
    alone, and the run says so, with the count and the limit, in its reason
    and in the report's DEM correction rows; the three-view block, whose
    rays see heights, has neither note and its offset from the rays."""
    from rpcblock.core.products.report import write_report
    nadir = make_scenario(subset(blocks["th1"], cameras=("NAD",)), 8, "srtm_like")
    r = adaptive_adjustment(nadir.problem, nadir.dem)
    unmeasured = ("sigma_DEM not measured from the rays' intersections: 0 tie or check points "
                  "whose rays see their heights at least as well as the DEM sigma given, 10 "
                  "needed")
    alone = "the DEM offset from the GCPs alone: no heights measured by the rays"
    assert unmeasured in r.reason and alone in r.reason
    assert r.dem_correction.notes == (alone,)
    html = open(write_report(str(tmp_path / "r.html"), nadir.problem, r)).read()
    assert "DEM correction, not estimated" in html and alone in html
    three = make_scenario(blocks["th1"], 8, "srtm_like")
    r3 = adaptive_adjustment(three.problem, three.dem)
    assert "not measured from the rays" not in r3.reason
    assert "GCPs alone" not in r3.reason and "and the rays'" in r3.reason


def test_too_few_points_for_the_rays_scatter_are_counted(monkeypatch):
    """The DEM's scatter needs MIN_POINTS tie or check points whose rays see
    heights: the note counts them (GCPs apart) and names the limit; at the
    limit it names the fit instead."""
    import rpcblock.core.adjust.dem_scatter as ds
    from types import SimpleNamespace
    role = np.array([Role.CONTROL] * 3 + [Role.TIE] * 12 + [Role.CHECK] * 2)
    problem = SimpleNamespace(role=role)
    for n_seen, expected in ((9, "9 tie or check points"), (10, "the bundle fit of the 10")):
        seen = np.zeros(role.size, bool)
        seen[:3] = True                       # GCPs, not counted
        seen[3:3 + n_seen] = True
        monkeypatch.setattr(ds, "sharp_points", lambda p, g, s, seen=seen: seen)
        note = ds.unmeasured_note(problem, None)
        assert expected in note, note
        assert ("10 needed" in note) == (n_seen < 10)


def test_one_image_whose_points_are_all_gcps(blocks):
    """One TH-1-like nadir image measured at surveyed points only, all of
    them GCPs (as a geoposition run of one image whose check points and
    tie points are measured in it alone: those are left out of the
    adjustment): the kernel then has east and north unknowns alone
    (kernel.point_layout), and the variance components must count them so
    (they raised on (P, 2, 2) point blocks). Its image residuals at the
    GCPs are then those of the planar adjustment of the same GCPs with the
    bias model it chose (the baseline), within 10 %."""
    from rpcblock.core.simulate.scenario import scenario_of
    one = subset(blocks["th1"], cameras=("NAD",), image_ids=("P1_S01_NAD",))
    seen = set(one.measurements.point_id.tolist())
    xyz = {p: (one.survey_lon[k], one.survey_lat[k], one.survey_h[k])
           for k, p in enumerate(one.point_id.tolist()) if one.role[k] == "surveyed" and p in seen}
    assert len(xyz) >= 6
    full = make_scenario(subset(blocks["th1"], cameras=("NAD",)), 8, "srtm_like")
    sc = scenario_of(one, xyz, {}, full.dem, BiasModel.AFFINE, full.problem.sigmas)
    assert np.all(sc.problem.role == Role.CONTROL)
    start, _ = initial_state(sc.problem, sc.dem)
    r = adaptive_adjustment(sc.problem, sc.dem, state=start)
    assert r.converged, r.reason
    same = replace(sc.problem, bias_model=r.bias_choice.model)
    p = planar_adjustment(same, sc.dem, state=start)

    def rms(res):
        return float(np.sqrt(np.mean(np.square(res))))
    assert rms(r.residuals) <= 1.1 * rms(p.residuals), (rms(r.residuals), rms(p.residuals))
