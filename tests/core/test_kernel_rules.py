"""The kernel's rules, each against a value written out from its definition:
the documented limits, the objective, the first iteration's figures, the
stopping rules replayed from the history, sigma0's degrees of freedom
counted by hand, the blunder flags and a free network's datum conditions.
No reference solver runs here (test_kernel.py has them), so these tests take
a second or two."""

from dataclasses import FrozenInstanceError, replace

import numpy as np
import pytest
import rpcblock.core.adjust.kernel as kernel
from helpers import mixed_block_case, point_models, with_blunders
from rpcblock.core.adjust.kernel import IterationSettings, PointModel, iterate, objective
from rpcblock.core.adjust.result import Status
from rpcblock.core.data.block import Role, linearise
from rpcblock.core.geometry.geodesy import metres_per_degree
from scipy.stats import norm


@pytest.fixture(scope="module")
def mixed(simulated):
    return mixed_block_case(simulated)


def test_the_limits_are_those_documented():
    """The module's named limits and the iteration's defaults (their
    docstrings and docs/method.md give the reasons)."""
    assert (kernel.FLAG_K, kernel.L1_FLAG_K, kernel.HUBER_K) == (4.0, 8.0, 3.0)
    assert (kernel.DIVERGENCE_FACTOR, kernel.DIVERGENCE_AFTER) == (10.0, 5)
    assert (kernel.OBJECTIVE_TOL, kernel.OBJECTIVE_STALL) == (1e-3, 2)
    assert (kernel.HUBER_CURVATURE_FLOOR, kernel.NEWTON_SWITCH) == (0.01, 0.02)
    # The MAD of a standard normal distribution is its 75 % quantile.
    assert kernel.MAD_TO_SIGMA == pytest.approx(1 / norm.ppf(0.75), rel=1e-4)
    # Three parametrisations, none an alias of another.
    assert [m.name for m in PointModel] == ["FREE", "ON_DEM", "DEM_WEIGHTED"]
    s = IterationSettings()
    assert (s.max_iterations, s.tol_plane, s.tol_height, s.tol_bias) == (30, 1e-3, 1e-3, 1e-4)
    assert (s.huber_k, s.precision, s.datum) == (3.0, True, True)
    # Immutable: every method's defaults (and NO_HOOKS) are shared objects.
    with pytest.raises(FrozenInstanceError):
        s.max_iterations = 3
    with pytest.raises(FrozenInstanceError):
        kernel.NO_HOOKS.reweigh = print


@pytest.mark.parametrize("huber_k", [None, 1.5])
def test_the_objective_is_the_loss_written_out(huber_k):
    """Half the squares of the standardised residuals of the used
    measurements (or Huber's loss beyond ``huber_k``), summed element by
    element, plus half the squared standardised DEM residuals."""
    rng = np.random.default_rng(5)
    r = rng.normal(0, 2, (40, 2))
    sigma = rng.uniform(0.3, 1.0, 40)
    used = rng.random(40) > 0.2
    v, sigma_dem = rng.normal(0, 3, 7), 2.5
    want = 0.0
    for m in np.nonzero(used)[0]:
        for a in range(2):
            z = abs(r[m, a]) / sigma[m]
            want += 0.5 * z * z if huber_k is None or z <= huber_k else \
                huber_k * z - 0.5 * huber_k * huber_k
    assert objective(r, sigma, used, huber_k) == pytest.approx(want, rel=1e-12)
    dem_part = sum(0.5 * (x / sigma_dem) ** 2 for x in v)
    assert objective(r, sigma, used, huber_k, v, sigma_dem) == pytest.approx(want + dem_part,
                                                                             rel=1e-12)


def test_the_first_iteration_reports_the_start(mixed):
    """DEM-weighted points (nothing is re-read from the DEM before the first
    step): the first iteration's RMS and objective are those of the start
    state, its residuals linearised independently and its DEM residuals read
    from the DEM at the start positions; the later iterations' objectives
    fall."""
    problem, dem, state = mixed
    models = point_models(problem, "dem_weighted")
    r = iterate(problem, dem, models, IterationSettings(precision=False), state, "test")
    res = linearise(problem, state, jacobians=False).r
    z = res / problem.obs_sigma()[:, None]
    free = problem.role != Role.CONTROL
    v = dem.sample(state.lon[free], state.lat[free]) - state.h[free]
    first = r.history[0]
    assert first["iteration"] == 1
    assert first["rms_px"] == pytest.approx(np.sqrt(np.mean(res ** 2)), rel=1e-12)
    want = 0.5 * np.sum(z ** 2) + 0.5 * np.sum((v / problem.sigmas.dem) ** 2)
    assert first["objective"] == pytest.approx(want, rel=1e-12)
    f = [h["objective"] for h in r.history]
    assert f[1] < f[0] and len(f) == r.iterations >= 3


def _replayed_stop(history, s, n_obs):
    """The iteration the documented rules stop at and the first words of its
    reason, replayed from the history with settings ``s``: all corrections
    below their tolerances; the objective falling by less than 1e-3 times
    sqrt(n_obs) in 2 iterations in a row with the largest point correction
    below 1,000 times the tolerance; after iteration 5, an RMS residual above
    10 times the first one."""
    stalled = 0
    for k, h in enumerate(history):
        it = k + 1
        stalled = stalled + 1 if k >= 2 and \
            history[k - 1]["objective"] - h["objective"] < 1e-3 * np.sqrt(n_obs) else 0
        if h["max_point_step_m"] < s.tol_plane and h["max_dh_m"] < s.tol_height and \
                h["max_bias_step_px"] < s.tol_bias:
            return it, "converged: point corrections below"
        if stalled >= 2 and h["max_point_step_m"] < 1e3 * s.tol_plane:
            return it, "converged: the objective fell by less than"
        if it > 5 and h["rms_px"] > 10 * history[0]["rms_px"]:
            return it, "diverging"
    return len(history), "iteration limit"


def _scripted_steps(monkeypatch, change):
    """The kernel's steps replaced by ``change(sol)`` (a new SchurSolution)."""
    real = kernel.robust_step

    def step(*args, **kwargs):
        sol, out = real(*args, **kwargs)
        return change(sol), out
    monkeypatch.setattr(kernel, "robust_step", step)


@pytest.mark.parametrize("kind,damping", [("planar", 1.0), ("planar", 0.5),
                                          ("dem_weighted", 1.0), ("dem_weighted", 0.5)])
def test_each_run_stops_where_the_rules_say(mixed, monkeypatch, kind, damping):
    """Full Gauss-Newton steps converge by the tolerances; steps cut to half
    creep towards the solution until the objective stalls: the iteration
    and the reason are those of the rules replayed from the history."""
    problem, dem, state = mixed
    _scripted_steps(monkeypatch, lambda sol: replace(
        sol, d_bias=damping * sol.d_bias, d_point=damping * sol.d_point,
        d_global=damping * sol.d_global))
    s = IterationSettings(max_iterations=60, precision=False)
    r = iterate(problem, dem, point_models(problem, kind), s, state, "test")
    it, reason = _replayed_stop(r.history, s, problem.n_obs)
    assert (r.iterations, r.status) == (it, Status.CONVERGED), (r.iterations, r.reason)
    assert r.reason.startswith(reason), r.reason
    if damping < 1:
        assert reason.startswith("converged: the objective")     # the rule under test


@pytest.mark.parametrize("metres", [1.5, 500.0])
def test_a_run_whose_residuals_grow_is_stopped_as_diverging(mixed, monkeypatch, metres):
    """Every point pushed east by ``metres`` in every step (the bias left
    alone): the residuals grow with each step, slowly (the tenfold RMS
    comes after iteration 5) or at once (it comes at iteration 2, the rule
    waits for iteration 6). The run stops diverging where the rule,
    replayed from the history, says."""
    problem, dem, state = mixed

    def push(sol):
        d_point = np.zeros_like(sol.d_point)
        d_point[:, 0] = metres
        return replace(sol, d_bias=np.zeros_like(sol.d_bias), d_point=d_point)
    _scripted_steps(monkeypatch, push)
    s = IterationSettings(max_iterations=60, precision=False)
    r = iterate(problem, dem, point_models(problem, "planar"), s, state, "test")
    it, reason = _replayed_stop(r.history, s, problem.n_obs)
    assert reason == "diverging" and (r.iterations, r.status) == (it, Status.DIVERGED)
    assert r.reason == "diverging: the residuals grow; check the measurements and the DEM"
    assert it == 6 if metres > 100 else it > 6


@pytest.mark.parametrize("kind", ["planar", "bundle", "dem_weighted"])
def test_sigma0_and_the_flags_from_their_definitions(mixed, kind):
    """sigma0 = sqrt(weighted squares / (observations - unknowns)), counted
    per configuration: two image coordinates per measurement not flagged, a
    prior per bias parameter, a GCP's two (planar) or three surveyed
    coordinates, a DEM height per DEM-weighted point where the DEM has one;
    two unknowns per point in the planar configuration (a GCP's height is
    its survey), three per point otherwise less one for each tie or check
    point on the DEM. The flags: standardised residuals (by the median
    absolute deviation, sigma0 at least 1) above 4, and the excluded
    measurements."""
    problem, dem, state = mixed
    models = point_models(problem, kind)
    exclude = np.zeros(problem.n_obs, dtype=bool)
    exclude[[3, 10]] = True
    r = iterate(problem, dem, models, IterationSettings(precision=False), state, kind,
                exclude=exclude)
    res = linearise(problem, r.state, jacobians=False).r
    sigma = problem.obs_sigma()
    s0 = max(1.4826 * np.median(np.abs(res) / sigma[:, None]), 1.0)
    z = np.max(np.abs(res), axis=1) / sigma / s0
    assert np.array_equal(r.flagged, (z > 4.0) | exclude)
    assert np.allclose(r.std_residual, z, rtol=1e-12)
    inl = ~r.flagged
    I, P, k = problem.n_images, problem.n_points, len(problem.bias_model.active)
    n_ctl = int(np.sum(problem.role == Role.CONTROL))
    vtpv = float(np.sum((res[inl] / sigma[inl, None]) ** 2))
    if kind == "planar":
        n_obs, n_unk = 2 * inl.sum() + I * k + 2 * n_ctl, I * k + 2 * P
    else:
        on = (models == PointModel.ON_DEM) & (problem.role != Role.CONTROL)
        n_obs, n_unk = 2 * inl.sum() + I * k + 3 * n_ctl, I * k + 3 * P - on.sum()
    if kind == "dem_weighted":
        free = problem.role != Role.CONTROL
        v = dem.sample(r.state.lon, r.state.lat) - r.state.h
        seen = free & np.isfinite(v)
        n_obs += seen.sum()
        vtpv += float(np.sum((v[seen] / problem.sigmas.dem) ** 2))
    assert r.sigma0 == pytest.approx(np.sqrt(vtpv / (n_obs - n_unk)), rel=1e-10)


@pytest.mark.parametrize("kind", ["planar", "dem_weighted"])
def test_a_free_network_keeps_its_datum(simulated, kind):
    """No GCP, the datum given as the start points: the adjusted points'
    corrections from them (east, north and, in 3D, up; metres) have no part
    along a shift or a linear function of the datum's east, north and (3D)
    height about its centroid; the heights of points on the DEM do not
    count, nor points seen in one image. The block still moves: the tie
    points change the images' biases."""
    problem, dem, state = mixed_block_case(simulated, n_gcp=0)
    ref = np.stack([state.lon, state.lat, state.h], axis=1)
    r = iterate(problem, dem, point_models(problem, kind), IterationSettings(precision=False), state,
                kind, datum=ref)
    assert r.converged
    mx, my = metres_per_degree(ref[:, 1])
    u = np.stack([(r.state.lon - ref[:, 0]) * mx, (r.state.lat - ref[:, 1]) * my,
                  r.state.h - ref[:, 2]], axis=1)
    x = (ref[:, 0] - ref[:, 0].mean()) * mx
    y = (ref[:, 1] - ref[:, 1].mean()) * my
    basis = [np.ones_like(x), x, y]
    dims = 2 if kind == "planar" else 3
    if dims == 3:
        basis.append(ref[:, 2] - ref[:, 2].mean())
    views = np.bincount(problem.obs_point, minlength=problem.n_points)
    kept = views >= 2
    for axis in range(dims):
        for f in basis:
            part = np.sum(u[kept, axis] * f[kept]) / np.sqrt(np.sum(f[kept] ** 2))
            assert abs(part) < 1e-3, (axis, part)
    assert np.max(np.abs(r.state.bias)) > 0.05


def test_the_newton_step_starts_once_the_outliers_settle():
    """``newton_ready``: the Huber outlier masks of two iterations differ in
    at most 2 % of the outliers (and there is a last mask)."""
    out = np.zeros((500, 2), dtype=bool)
    out[:100, 0] = True
    last = out.copy()
    assert not kernel.newton_ready(out, None) and not kernel.newton_ready(None, out)
    last[[0, 1], 0] = False                       # 2 of 100 changed
    assert kernel.newton_ready(out, last)
    last[2, 0] = False                            # 3 of 100
    assert not kernel.newton_ready(out, last)


def _step_inputs(monkeypatch, mixed, it, settled):
    """The residuals and weights ``robust_step`` hands ``solve_step`` in
    iteration ``it`` (3D points), for residuals of 5 sigmas on every third
    measurement and on every measurement of the first tie point, 0.5 sigmas
    elsewhere; ``settled``: the outlier mask is that of the last iteration."""
    problem, dem, state = mixed
    lin = linearise(problem, state)
    sigma = problem.obs_sigma()
    big = np.arange(problem.n_obs) % 3 == 0
    lone = int(np.nonzero(problem.role == Role.TIE)[0][0])
    big |= problem.obs_point == lone
    # Outliers in sample only, of both signs.
    r = np.stack([np.where(big, 5.0, -0.5) * np.where(np.arange(problem.n_obs) % 2, 1, -1),
                  np.full(problem.n_obs, -0.5)], axis=1) * sigma[:, None]
    out = np.abs(r) / sigma[:, None] > kernel.HUBER_K
    seen = {}

    def spy(r_, w, *args, **kwargs):
        seen["r"], seen["w"] = r_.copy(), w.copy()
        raise StopIteration
    monkeypatch.setattr(kernel, "solve_step", spy)
    with pytest.raises(StopIteration):
        kernel.robust_step(problem, state, replace(lin, r=r), lin.A, lin.B, sigma,
                           kernel.HUBER_K, it, out.copy() if settled else None, min_inside=2)
    return problem, r, sigma, out, lone, seen


def test_a_newton_step_clips_the_gradient_of_the_outliers(mixed, monkeypatch):
    """Once the mask has settled, an outlier of a point with at least two
    measurements inside the threshold is handed over as the residual
    sign(v) k sigma / 0.01 with weight 0.01 / sigma^2: its clipped gradient
    k / sigma with almost no curvature. A point with fewer measurements
    inside (the first tie point: all outside) keeps the re-weighting, k / |z|
    / sigma^2; the measurements inside keep 1 / sigma^2 and their residual."""
    problem, r, sigma, out, lone, seen = _step_inputs(monkeypatch, mixed, 2, True)
    w0 = np.repeat((1 / sigma ** 2)[:, None], 2, axis=1)
    z = np.abs(r) / sigma[:, None]
    inside = np.zeros(problem.n_points)
    for m in range(problem.n_obs):
        inside[problem.obs_point[m]] += not out[m].any()
    steady = out & (inside[problem.obs_point] >= 2)[:, None]
    assert steady.any() and (out & ~steady).any() and not steady[problem.obs_point == lone].any()
    want_r = np.where(steady, np.sign(r) * kernel.HUBER_K * sigma[:, None] / 0.01, r)
    want_w = np.where(steady, 0.01 * w0, np.where(out, w0 * kernel.HUBER_K / z, w0))
    assert np.allclose(seen["r"], want_r, rtol=1e-12)
    assert np.allclose(seen["w"], want_w, rtol=1e-12)


@pytest.mark.parametrize("it,settled", [(1, True), (2, False)])
def test_the_first_iteration_is_plain_and_an_unsettled_mask_reweighs(mixed, monkeypatch, it,
                                                                     settled):
    """Iteration 1: plain least squares whatever the residuals. Later, while
    the mask still changes: every outlier re-weighted by k / |z|, residuals
    as they are."""
    problem, r, sigma, out, _, seen = _step_inputs(monkeypatch, mixed, it, settled)
    w0 = np.repeat((1 / sigma ** 2)[:, None], 2, axis=1)
    z = np.abs(r) / sigma[:, None]
    assert np.array_equal(seen["r"], r)
    want = w0 if it == 1 else np.where(out, w0 * kernel.HUBER_K / z, w0)
    assert np.allclose(seen["w"], want, rtol=1e-12)


def test_points_intersected_with_the_images_held_are_least_squares_points(mixed):
    """``intersect_points``: with the biases of the state held, each point's
    coordinates minimise its own objective (its image measurements not left
    out, its DEM height where the DEM has one and the point is DEM-weighted,
    a GCP's survey), the DEM read where the point ends (the kernel's fixed
    point): a Gauss-Newton step from there, on residuals from an
    independent linearisation and their numerical Jacobian, moves no point
    by more than 0.1 mm, and the returned inverses are those of that
    Jacobian's normal matrix."""
    from scipy.optimize._numdiff import approx_derivative
    problem, dem, state = mixed
    out = np.zeros(problem.n_obs, dtype=bool)
    out[[2, 9]] = True
    weighted = problem.role != Role.CONTROL
    weighted[5] = False                                 # one point without its DEM height
    sigma_dem = 4.0
    got, Q = kernel.intersect_points(problem, dem, state, out, weighted, sigma_dem,
                                     tol_plane=1e-7, tol_height=1e-7, max_iterations=30)
    sigma = problem.obs_sigma()
    ctl = problem.role == Role.CONTROL
    checked = 0
    for p in range(problem.n_points):
        rows = np.nonzero((problem.obs_point == p) & ~out)[0]
        mx, my = metres_per_degree(got.lat[p])
        hd = dem.sample(got.lon[p:p + 1], got.lat[p:p + 1])[0]

        def fun(x, p=p, rows=rows, mx=mx, my=my, hd=hd):
            st = got.copy()
            st.lon[p] += x[0] / mx
            st.lat[p] += x[1] / my
            st.h[p] += x[2]
            r = linearise(problem, st, jacobians=False).r[rows] / sigma[rows, None]
            res = [r.ravel()]
            if weighted[p] and np.isfinite(hd):
                res.append([(hd - st.h[p]) / sigma_dem])
            if ctl[p]:
                s = problem.sigmas
                res.append([(problem.survey[p, 0] - st.lon[p]) * mx / s.gcp_plane,
                            (problem.survey[p, 1] - st.lat[p]) * my / s.gcp_plane,
                            (problem.survey[p, 2] - st.h[p]) / s.gcp_height])
            return np.concatenate(res)
        # Steps of 1 mm: smaller ones are lost in the rounding of degrees.
        J = approx_derivative(fun, np.zeros(3), method="3-point", abs_step=1e-3)
        Q_ref = np.linalg.inv(J.T @ J)
        step = -Q_ref @ J.T @ fun(np.zeros(3))        # Gauss-Newton from the point
        assert np.max(np.abs(step)) < 1e-4, (p, step)
        assert np.allclose(Q[p], Q_ref, rtol=1e-4, atol=1e-12), p
        checked += 1
    assert checked == problem.n_points
    # The points moved: the start is the vendor's ray-traced one.
    assert np.max(np.abs(got.h - state.h)) > 0.01


def test_points_pushed_off_the_dem_keep_their_last_height_and_are_named(mixed, monkeypatch):
    """A first step that moves every point 100 km east, off the DEM, then
    none: the points on the DEM keep the heights they had (read from the
    DEM at the start), the run converges, and one warning names the first
    five of them."""
    problem, dem, state = mixed
    calls = []

    def push(sol):
        calls.append(1)
        d_point = np.zeros_like(sol.d_point)
        if len(calls) == 1:
            d_point[:, 0] = 1e5
        return replace(sol, d_bias=np.zeros_like(sol.d_bias), d_point=d_point)
    _scripted_steps(monkeypatch, push)
    r = iterate(problem, dem, point_models(problem, "planar"), IterationSettings(precision=False),
                state, "test")
    on = problem.role != Role.CONTROL
    assert np.all(np.isnan(dem.sample(r.state.lon[on], r.state.lat[on])))
    assert np.array_equal(r.state.h[on], dem.sample(state.lon[on], state.lat[on]))
    assert r.converged and r.iterations == 2
    names = ", ".join(problem.point_ids[on][:5].tolist())
    assert r.warnings == (f"Point(s) {names} moved off the DEM; their last height is kept.",)


def test_the_history_reports_the_loss_each_step_was_computed_for(mixed, monkeypatch):
    """With 5 % of the tie-point measurements moved by 20-100 px: the
    objective in the history is, in the first iteration, half the sum of the
    squared standardised residuals at that iteration's state, and from the
    second on Huber's loss (k = 3) of them, written out element by element
    (the residuals as robust_step received them)."""
    problem, dem, state = mixed
    dirty, _ = with_blunders(problem, 0.05, seed=7)
    seen = []
    real = kernel.robust_step

    def spy(problem_, state_, lin, *args, **kwargs):
        seen.append(lin.r.copy())
        return real(problem_, state_, lin, *args, **kwargs)
    monkeypatch.setattr(kernel, "robust_step", spy)
    r = iterate(dirty, dem, point_models(dirty, "planar"), IterationSettings(precision=False), state,
                "test")
    sigma = dirty.obs_sigma()
    assert len(seen) == r.iterations >= 3
    for it, res in enumerate(seen, start=1):
        z = np.abs(res) / sigma[:, None]
        if it == 1:
            want = np.sum(0.5 * z * z)
        else:
            assert np.any(z > 3.0)
            want = np.sum(np.where(z <= 3.0, 0.5 * z * z, 3.0 * z - 4.5))
        assert r.history[it - 1]["objective"] == pytest.approx(want, rel=1e-12), it


def test_a_planar_gcp_height_has_its_survey_sigma(mixed):
    """In the planar configuration a GCP's height is its surveyed one, held:
    its sigma is the survey's (the simulated problem gives every GCP the
    common ``gcp_height``), the planimetric sigmas come from the
    adjustment."""
    problem, dem, state = mixed
    r = iterate(problem, dem, point_models(problem, "planar"), IterationSettings(), state, "planar")
    ctl = problem.role == Role.CONTROL
    assert np.all(r.point_sigma[ctl, 2] == problem.sigmas.gcp_height)
    assert np.all(np.isfinite(r.point_sigma[ctl, :2]))
    assert np.all(r.point_sigma[ctl, :2] != problem.sigmas.gcp_plane)
