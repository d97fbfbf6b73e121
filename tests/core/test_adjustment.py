"""The estimators on the simulator's presets (issue: adjustment engine)."""

from dataclasses import replace

import numpy as np
import pytest
from helpers import dense_step, oracle_problem, preset_spec, with_blunders
from rpcblock.core.adjust.bundle import IllConditionedError, bundle_adjustment
from rpcblock.core.adjust.l1 import L1_ITERATION, L1Settings, l1_refinement
from rpcblock.core.adjust.normal import solve_step
from rpcblock.core.adjust.planar import planar_adjustment
from rpcblock.core.adjust.start import initial_state
from rpcblock.core.data.block import BiasModel, build_problem
from rpcblock.core.errors import MeasurementError
from rpcblock.core.products.accuracy import check_accuracy
from rpcblock.core.simulate.block import subset, th1_like
from rpcblock.core.simulate.scenario import make_scenario


@pytest.fixture(scope="module")
def th1(presets):
    return presets["th1"]


@pytest.fixture(scope="module")
def zy3(presets):
    return presets["zy3"]


def _predicted(result, problem):
    chk = problem.role == 1
    s = result.point_sigma[chk]
    return float(np.sqrt(np.mean(s[:, 0] ** 2 + s[:, 1] ** 2))), float(np.sqrt(np.mean(s[:, 2] ** 2)))


@pytest.mark.parametrize("name", ["th1", "zy3"])
def test_bundle_on_well_converging_block_reaches_the_noise_bound(name, request):
    """All three views, 8 GCPs: check-point RMS close to what the measurement
    noise allows (the propagated a-posteriori sigmas)."""
    sc = make_scenario(request.getfixturevalue(name), 8, "srtm_like")
    r = bundle_adjustment(sc.problem, sc.dem)
    a = check_accuracy(sc.problem, r.state)
    pred_plane, pred_h = _predicted(r, sc.problem)
    assert r.converged and a.n >= 18
    assert 0.6 < a.rms_plane / pred_plane < 1.6, (a.rms_plane, pred_plane)
    assert 0.6 < a.rms_z / pred_h < 1.6, (a.rms_z, pred_h)


@pytest.mark.parametrize("name", ["th1", "zy3"])
def test_bundle_refuses_weak_convergence_and_names_the_remedy(name, request):
    sc = make_scenario(subset(request.getfixturevalue(name), cameras=("NAD",)), 8, "srtm_like")
    with pytest.raises(IllConditionedError, match="METHOD 3") as info:
        bundle_adjustment(sc.problem, sc.dem)
    assert "intersection angles below" in str(info.value)


def _baselines(block, sc):
    """Check-point plane RMS (m) of no adjustment (ray-traced start, vendor
    RPCs) and of the oracle (the planar adjustment with the true biases
    known: helpers.oracle_problem)."""
    start, _ = initial_state(sc.problem, sc.dem)
    oracle = planar_adjustment(oracle_problem(block, sc), sc.dem)
    return check_accuracy(sc.problem, start).rms_plane, \
        check_accuracy(sc.problem, oracle.state).rms_plane


def test_th1_nadir_8_gcps_srtm(th1):
    """Planar and L1 plane RMS between no adjustment and the oracle floor:
    below 0.75 x the unadjusted RMS and within 1.3 x the oracle's (measured
    3.05 and 3.06 m against 4.83 m unadjusted and 2.57 m oracle: ratios
    0.63 and 1.19). L1 heights below the DEM's own RMS error at the check
    points (3.59 against 4.33 m; the planar heights are the DEM's)."""
    block = subset(th1, cameras=("NAD",))
    sc = make_scenario(block, 8, "srtm_like")
    none, floor = _baselines(block, sc)
    planar = planar_adjustment(sc.problem, sc.dem)
    r = l1_refinement(sc.problem, sc.dem, planar.state, L1Settings(polish=True))
    a, p = check_accuracy(sc.problem, r.state), check_accuracy(sc.problem, planar.state)
    chk = sc.problem.role == 1
    dem_rms = float(np.sqrt(np.mean((sc.dem.sample(sc.truth[chk, 0], sc.truth[chk, 1])
                                     - sc.truth[chk, 2]) ** 2)))
    assert planar.converged and r.converged and planar.method == "planar"
    for rms in (p.rms_plane, a.rms_plane):
        assert rms < 0.75 * none and rms < 1.3 * floor, (rms, none, floor)
    assert a.rms_z < 0.9 * dem_rms, (a.rms_z, dem_rms)


@pytest.mark.parametrize("name", ["th1", "zy3"])
@pytest.mark.parametrize("dem", ["srtm_like", "aster_like"])
def test_l1_never_worse_than_planar(name, dem, request):
    """Over the paper's GCP layouts. Tolerance: 1 % + 2 cm, the run-to-run
    scatter of the polish on identical data is far below that."""
    block = subset(request.getfixturevalue(name), cameras=("NAD",))
    for n in (0, 2, 4, 8):
        sc = make_scenario(block, n, dem)
        p = planar_adjustment(sc.problem, sc.dem)
        r = l1_refinement(sc.problem, sc.dem, p.state, L1Settings(polish=True))
        a, b = check_accuracy(sc.problem, p.state), check_accuracy(sc.problem, r.state)
        assert b.rms_plane <= a.rms_plane * 1.01 + 0.02, (n, a.rms_plane, b.rms_plane)
        assert b.rms_z <= a.rms_z * 1.01 + 0.02, (n, a.rms_z, b.rms_z)


@pytest.mark.parametrize("intersect", [False, True])
def test_pure_l1_keeps_heights_on_the_dem(th1, intersect):
    """Without the DEM pseudo-observations heights would drift; with them
    (and no polish) the L1 heights stay on the corrected DEM (L1's vertices
    fit the DEM exactly: within 1 m), and the least-squares intersection's
    within half the DEM's sigma (the nearly parallel rays add little)."""
    sc = make_scenario(subset(th1, cameras=("NAD",)), 8, "srtm_like")
    p = planar_adjustment(sc.problem, sc.dem)
    r = l1_refinement(sc.problem, sc.dem, p.state, L1Settings(polish=False, intersect=intersect))
    gap = r.state.h - (sc.dem.sample(r.state.lon, r.state.lat) + r.state.dem_bias[0])
    free = sc.problem.role != 0      # GCP heights follow their survey, not the DEM
    assert np.max(np.abs(gap[free])) < (0.5 * sc.problem.sigmas.dem if intersect else 1.0)
    assert r.history and all("lp_seconds" in h for h in r.history)


def test_blunders_are_flagged_and_do_not_spoil_the_result(th1):
    block = subset(th1, cameras=("NAD",))
    sc = make_scenario(block, 8, "srtm_like")
    clean = l1_refinement(sc.problem, sc.dem, planar_adjustment(sc.problem, sc.dem).state)
    a_clean = check_accuracy(sc.problem, clean.state)
    dirty, bad = with_blunders(sc.problem, 0.05, seed=42, signed=True)
    r = l1_refinement(dirty, sc.dem, planar_adjustment(dirty, sc.dem).state)
    a = check_accuracy(dirty, r.state)
    assert a.rms_plane <= 1.10 * a_clean.rms_plane, (a.rms_plane, a_clean.rms_plane)
    assert set(bad.tolist()) <= set(np.nonzero(r.flagged)[0].tolist())


def test_predicted_sigmas_match_observed_errors(simulated):
    """Many check points (200 surveyed points), nadir block, 8 GCPs: the ratio
    of observed to predicted check-point RMS is within 0.7-1.4, planimetric for
    the planar adjustment and 3D for the bundle adjustment."""
    block = simulated(preset_spec(th1_like, n_gcp=200, n_tp=60))
    sc = make_scenario(subset(block, cameras=("NAD",)), 8, "srtm_like")
    r = planar_adjustment(sc.problem, sc.dem)
    a = check_accuracy(sc.problem, r.state)
    pred, _ = _predicted(r, sc.problem)
    assert a.n > 150
    assert 0.7 < a.rms_plane / pred < 1.4, (a.rms_plane, pred)
    sc3 = make_scenario(block, 8, "srtm_like")
    b = bundle_adjustment(sc3.problem, sc3.dem)
    a3 = check_accuracy(sc3.problem, b.state)
    p_plane, p_h = _predicted(b, sc3.problem)
    assert 0.7 < a3.rms_plane / p_plane < 1.4, (a3.rms_plane, p_plane)
    assert 0.7 < a3.rms_z / p_h < 1.4, (a3.rms_z, p_h)


def test_free_network_is_solved_but_not_moved(th1):
    """No GCP: the block is made consistent (its residuals fall below the
    unadjusted block's) and keeps the vendor's position: the mean error of
    the check points equals that of the vendor's RPCs (biases zero, the
    baseline) within 5 cm, where the vendor biases put it metres off."""
    from rpcblock.core.adjust.kernel import IterationSettings, PointModel
    from rpcblock.core.adjust.start import initial_state, vendor_solution
    sc = make_scenario(subset(th1, cameras=("NAD",)), 0, "srtm_like")
    r = planar_adjustment(sc.problem, sc.dem)
    start, _ = initial_state(sc.problem, sc.dem)
    before = vendor_solution(sc.problem, sc.dem, np.full(sc.problem.n_points, PointModel.ON_DEM),
                             start, IterationSettings())
    a, v = check_accuracy(sc.problem, r.state), check_accuracy(sc.problem, before.state)
    assert r.converged and r.sigma0 < 1.5
    # The relative biases (0.5 px RMS of residuals before) removed down to
    # the simulated measurement noise (0.3 px).
    rms = np.sqrt(np.mean(r.residuals ** 2))
    assert rms < 0.7 * np.sqrt(np.mean(before.residuals ** 2))
    assert rms < 1.1 * th1.spec.image_sigma_tp
    assert np.hypot(v.dx.mean(), v.dy.mean()) > 1.0
    assert abs(a.dx.mean() - v.dx.mean()) < 0.05 and abs(a.dy.mean() - v.dy.mean()) < 0.05
    assert "free network" in " ".join(r.warnings)


def test_free_network_l1_keeps_the_vendor_position_through_its_polish(th1):
    """Planar + L1 without GCPs: the linear programs alone moved the check
    points' mean by more than 0.5 m from the vendor's position (the
    baseline, datum=False); with the polish that free networks get, the
    mean stays within 5 cm of the vendor's."""
    from rpcblock.core.adjust.kernel import IterationSettings, PointModel
    from rpcblock.core.adjust.start import initial_state, vendor_solution
    sc = make_scenario(subset(th1, cameras=("NAD",)), 0, "srtm_like")
    start, _ = initial_state(sc.problem, sc.dem)
    vendor = check_accuracy(sc.problem, vendor_solution(
        sc.problem, sc.dem, np.full(sc.problem.n_points, PointModel.ON_DEM), start,
        IterationSettings()).state)
    planar = planar_adjustment(sc.problem, sc.dem)

    def shift(settings):
        a = check_accuracy(sc.problem, l1_refinement(sc.problem, sc.dem, planar.state,
                                                     settings).state)
        return np.hypot(a.dx.mean() - vendor.dx.mean(), a.dy.mean() - vendor.dy.mean())
    assert shift(L1Settings(iteration=replace(L1_ITERATION, datum=False))) > 0.5
    assert shift(L1Settings()) < 0.05


def test_bias_models(th1):
    """Each bias model estimates its terms only, and reaches a plane RMS
    below 0.75 x no adjustment and within 1.3 x its oracle (measured: shift
    2.93, shift and drift 3.15, affine 3.05 m against 4.83 m unadjusted and
    2.57 m oracle)."""
    block = subset(th1, cameras=("NAD",))
    sc = make_scenario(block, 8, "srtm_like")
    for model in BiasModel:
        msc = replace(sc, problem=replace(sc.problem, bias_model=model))
        none, floor = _baselines(block, msc)
        r = planar_adjustment(msc.problem, sc.dem)
        inactive = [k for k in range(6) if k not in model.active]
        assert r.converged and np.all(r.state.bias[:, inactive] == 0)
        assert np.all(np.abs(r.state.bias[:, list(model.active)]) > 0)
        rms = check_accuracy(msc.problem, r.state).rms_plane
        assert rms < 0.75 * none and rms < 1.3 * floor, (model, rms, none, floor)


def test_schur_solution_equals_dense_least_squares():
    rng = np.random.default_rng(3)
    I, P, k, d = 3, 7, 3, 2
    obs_i = np.repeat(np.arange(I), P)
    obs_p = np.tile(np.arange(P), I)
    M = obs_i.size
    A = rng.normal(size=(M, 2, k))
    B = rng.normal(size=(M, 2, d))
    r = rng.normal(size=(M, 2))
    w = rng.uniform(0.5, 2, size=(M, 2))
    Nee = np.tile(np.eye(k)[None] * 0.1, (I, 1, 1))
    Npp = np.tile(np.eye(d)[None] * 0.01, (P, 1, 1))
    sol = solve_step(r, w, A, B, obs_i, obs_p, I, P, Nee, np.zeros((I, k)), Npp, np.zeros((P, d)))
    x, _ = dense_step(r, w, A, B, obs_i, obs_p, I, P, Nee, np.zeros((I, k)), Npp, np.zeros((P, d)))
    assert np.allclose(sol.d_bias.ravel(), x[:I * k], atol=1e-10)
    assert np.allclose(sol.d_point.ravel(), x[I * k:], atol=1e-10)


def test_problem_inputs_are_checked(th1):
    m = th1.measurements
    with pytest.raises(MeasurementError, match="not given"):
        build_problem({k: v for k, v in th1.rpcs.items() if k != "P1_S01_NAD"}, m)
    with pytest.raises(MeasurementError, match="no image measurement"):
        build_problem(th1.rpcs, m, {"NOPE": (116.0, 38.0, 10.0)})
    with pytest.raises(MeasurementError, match="both a GCP and a check point"):
        build_problem(th1.rpcs, m, {"G001": (1, 2, 3)}, {"G001": (1, 2, 3)})


def test_the_planar_adjustment_warns_on_a_convergent_block(th1):
    """Nadir only (angles of 0.005 and 2.7 degrees): no warning; nadir and
    forward (about 25 degrees): a warning that names the angles and the
    adaptive method."""
    nadir = planar_adjustment(*_scenario(subset(th1, cameras=("NAD",))))
    stereo = planar_adjustment(*_scenario(subset(th1, cameras=("NAD", "FWD"))))
    assert not any("intersection angles above" in w for w in nadir.warnings)
    note = [w for w in stereo.warnings if "intersection angles above" in w]
    assert len(note) == 1 and "adaptive method" in note[0], note
    # Named as the dialog shows it, and as scripts give it.
    assert 'Method "Adaptive"' in note[0] and "METHOD 3 in scripts" in note[0], note
    import re
    wide, seen, median = re.search(r"(\d+) of (\d+) tie and check points.*median ([\d.]+)",
                                   note[0]).groups()
    assert wide == seen and 20.0 < float(median) < 35.0, note


def _scenario(block):
    sc = make_scenario(block, 8, "srtm_like")
    return sc.problem, sc.dem

