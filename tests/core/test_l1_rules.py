"""The L1 refinement piece by piece, fast, on a small TH-1-like nadir block
(4 images, 30 points): its objective written out from the module's
definition, the linear program against that objective, the solution against
random moves, the DEM correction terms, the trust region's rule replayed
from the history, every stopping reason, left-out measurements, the
precision against a dense numerical Jacobian, cancellation, the free
network and the polish. The L1 solution itself is tested with the
least-squares intersection of its points off (``intersect=False``); that
intersection has tests of its own."""

from dataclasses import replace

import numpy as np
import pytest
import rpcblock.core.adjust.l1 as l1_mod
from helpers import th1_srtm_block
from rpcblock.core.adjust.kernel import HUBER_K
from rpcblock.core.adjust.l1 import L1_ITERATION, l1_refinement
from rpcblock.core.adjust.l1 import L1Settings as _L1Settings
from rpcblock.core.adjust.lp import LpSolver
from rpcblock.core.adjust.planar import planar_adjustment
from rpcblock.core.adjust.result import Status
from rpcblock.core.data.block import Role, apply_point_step, linearise
from rpcblock.core.errors import CancelledError, ConvergenceError
from rpcblock.core.geometry.geodesy import metres_per_degree
from rpcblock.core.simulate.scenario import make_scenario
from scipy.optimize._numdiff import approx_derivative


def L1Settings(**kw):
    """The module's settings with the least-squares intersection of the
    points off unless asked for: most tests here are of the L1 solution."""
    return _L1Settings(**{"intersect": False, **kw})


#: HiGHS where installed, otherwise the structured method: both solve the
#: programs to optimality, the stopping rules below do not depend on which.
SOLVER = LpSolver.AUTO
#: The refinement's iteration without the precision (most tests do not
#: look at it).
FAST = replace(L1_ITERATION, precision=False)


@pytest.fixture(scope="module")
def block(simulated):
    return th1_srtm_block(simulated, n_gcp=14, n_tp=16)


@pytest.fixture(scope="module")
def case(block):
    """Problem, DEM and planar start with 8 GCPs."""
    sc = make_scenario(block, 8, "srtm_like")
    return sc.problem, sc.dem, planar_adjustment(sc.problem, sc.dem).state


class Objective:
    """The refinement's objective, from the module docstring: the sum of the
    absolute weighted residuals of the image measurements (1 / sigma), of
    h = DEM(lon, lat) + c for every point (1 / sigma_DEM; c an offset and
    optionally a tilt in metres per km east and north of the start's mean
    position), of the GCPs' surveyed coordinates and of the bias priors.

    The unknowns z: the active bias parameters image by image, then east,
    north, up (metres) point by point, then the DEM correction terms."""

    def __init__(self, problem, dem, start, n_dem, exclude=None):
        self.problem, self.dem, self.start, self.n_dem = problem, dem, start, n_dem
        self.lon0, self.lat0 = float(np.mean(start.lon)), float(np.mean(start.lat))
        self.active = list(problem.bias_model.active)
        sigma = problem.obs_sigma()
        self.w_img = np.where(exclude, 0.0, 1.0 / sigma) if exclude is not None else 1.0 / sigma
        self.nb = problem.n_images * len(self.active)
        self.size = self.nb + 3 * problem.n_points + n_dem

    def moved(self, state, z):
        s = state.copy()
        s.bias[:, self.active] += z[:self.nb].reshape(self.problem.n_images, -1)
        d = z[self.nb:self.nb + 3 * self.problem.n_points].reshape(-1, 3)
        apply_point_step(s, d[:, 0], d[:, 1], d[:, 2])
        s.dem_bias[:self.n_dem] += z[self.size - self.n_dem:]
        return s

    def residuals(self, state):
        p, sg = self.problem, self.problem.sigmas
        img = linearise(p, state, jacobians=False).r * self.w_img[:, None]
        mx0, my0 = metres_per_degree(self.lat0)
        e = (state.lon - self.lon0) * mx0 / 1000.0
        n = (state.lat - self.lat0) * my0 / 1000.0
        c = sum(state.dem_bias[t] * v for t, v in enumerate((1.0, e, n)[:self.n_dem]))
        dem = (self.dem.sample(state.lon, state.lat) + c - state.h) / sg.dem
        ctl = p.role == Role.CONTROL
        mx, my = metres_per_degree(state.lat[ctl])
        gcp = np.concatenate([(p.survey[ctl, 0] - state.lon[ctl]) * mx / sg.gcp_plane,
                              (p.survey[ctl, 1] - state.lat[ctl]) * my / sg.gcp_plane,
                              (p.survey[ctl, 2] - state.h[ctl]) / sg.gcp_height])
        prior = (state.bias[:, self.active] / sg.bias_vector()[self.active]).ravel()
        return np.concatenate([img.ravel(), dem[np.isfinite(dem)], gcp, prior])

    def __call__(self, state):
        return float(np.sum(np.abs(self.residuals(state))))


#: A trust region far too small for the planar start's corrections (5 cm,
#: 0.01 px): every program is limited by it.
SMALL = L1Settings(iteration=FAST, solver=SOLVER, bound_plane=0.05, bound_height=0.05,
                   bound_bias=0.01)


def _replace_program(monkeypatch, n, instead):
    """The solver as it is, except that program ``n`` (counted from 1) is
    answered by ``instead(*args)``, which may also raise."""
    real = l1_mod.solve_l1
    calls = []

    def solve(*a, **kw):
        calls.append(1)
        return instead(*a) if len(calls) == n else real(*a, **kw)
    monkeypatch.setattr(l1_mod, "solve_l1", solve)


def _n_dem(result):
    return int(np.count_nonzero(result.state.dem_bias))


def test_the_history_reports_the_weighted_l1_objective(case):
    problem, dem, start = case
    for tilt, n_dem in ((False, 1), (True, 3)):
        r = l1_refinement(problem, dem, start, L1Settings(iteration=FAST, solver=SOLVER,
                                                          estimate_dem_tilt=tilt))
        assert _n_dem(r) == n_dem
        f = Objective(problem, dem, start, n_dem)
        assert r.history[-1]["objective"] == pytest.approx(f(r.state), rel=1e-9)
        assert r.history[-1]["objective"] < 0.99 * f(start)


def test_the_defaults_are_those_documented():
    s = L1Settings()
    it = s.iteration
    assert it is L1_ITERATION
    assert (it.max_iterations, it.tol_plane, it.tol_height, it.tol_bias, it.huber_k,
            it.precision, it.datum) == (25, 1e-3, 1e-3, 1e-4, HUBER_K, True, True)
    assert (s.bound_bias, s.bound_plane, s.bound_height, s.shrink, s.tol_objective,
            s.keep_region) == (2.0, 20.0, 20.0, 0.6, 1e-6, 0.75)
    assert (s.estimate_dem_bias, s.estimate_dem_tilt, s.time_limit, s.solver,
            s.min_gcps_dem_bias, s.polish, _L1Settings().intersect) == (
        True, False, 600.0, LpSolver.AUTO, 6, False, True)


@pytest.mark.parametrize("n_dem", [0, 1, 3])
def test_the_objective_of_any_state(case, n_dem):
    """Away from the solution (the planar start and random moves of it,
    where no residual is zero, the GCPs' included) and with measurements
    left out."""
    problem, dem, start = case
    frame = l1_mod._Frame(start.lon, start.lat)
    exclude = np.zeros(problem.n_obs, bool)
    exclude[::4] = True
    rng = np.random.default_rng(11)
    for left_out in (None, exclude):
        f = Objective(problem, dem, start, n_dem, exclude=left_out)
        sigma = problem.obs_sigma() if left_out is None else \
            np.where(left_out, np.inf, problem.obs_sigma())
        scale = np.r_[np.full(f.nb, 0.1), np.full(3 * problem.n_points, 1.0), np.full(n_dem, 2.0)]
        for state in [start] + [f.moved(start, scale * rng.standard_normal(f.size))
                                for _ in range(3)]:
            assert l1_mod._objective(problem, dem, state, frame, n_dem, sigma) == \
                pytest.approx(f(state), rel=1e-12)


def test_the_solution_is_an_l1_minimum(case):
    """No random move of every unknown (0.05 m, 0.01 px, 0.05 m of DEM
    offset) lowers the objective: the L1 optimum, not a step towards it."""
    problem, dem, start = case
    r = l1_refinement(problem, dem, start, L1Settings(iteration=FAST, solver=SOLVER))
    f = Objective(problem, dem, start, 1)
    best = f(r.state)
    rng = np.random.default_rng(5)
    scale = np.r_[np.full(f.nb, 0.01), np.full(3 * problem.n_points, 0.05), 0.05]
    worse = [f(f.moved(r.state, scale * rng.standard_normal(f.size))) for _ in range(100)]
    assert min(worse) > best * (1 - 1e-7)
    # Moves of single points: each point is at its own optimum too.
    for i in range(problem.n_points):
        for d in range(3):
            for sign in (-1, 1):
                z = np.zeros(f.size)
                z[f.nb + 3 * i + d] = 0.05 * sign
                assert f(f.moved(r.state, z)) > best * (1 - 1e-7)


def test_the_linear_program_is_the_objective_linearised(case):
    """At the planar start: sum |b| is the objective, sum |b - G z| the
    objective after a small step z, to second order in z."""
    problem, dem, start = case
    for n_dem in (0, 1, 3):
        frame = l1_mod._Frame(start.lon, start.lat)
        sigma = problem.obs_sigma()
        G, b = l1_mod._program(problem, dem, start, frame, n_dem, sigma,
                               list(problem.bias_model.active))
        f = Objective(problem, dem, start, n_dem)
        assert G.shape == (b.size, f.size)
        assert np.sum(np.abs(b)) == pytest.approx(f(start), rel=1e-12)
        rng = np.random.default_rng(n_dem)
        scale = np.r_[np.full(f.nb, 0.01), np.full(3 * problem.n_points, 0.1), np.full(n_dem, 0.1)]
        for _ in range(5):
            z = scale * rng.standard_normal(f.size)
            lin = np.sum(np.abs(b - G @ z))
            assert lin == pytest.approx(f(f.moved(start, z)), rel=1e-6)
            assert abs(lin - f(start)) > 1e-3 * f(start)    # the step is felt


@pytest.mark.parametrize("settings, n_gcp, n_dem", [
    (L1Settings(), 8, 1), (L1Settings(estimate_dem_tilt=True), 8, 3),
    (L1Settings(estimate_dem_bias=False, estimate_dem_tilt=True), 8, 0),
    (L1Settings(min_gcps_dem_bias=9), 8, 0), (L1Settings(min_gcps_dem_bias=8), 8, 1),
    (L1Settings(min_gcps_dem_bias=2, estimate_dem_tilt=True), 2, 1),
    (L1Settings(min_gcps_dem_bias=2, estimate_dem_tilt=True), 3, 3)])
def test_the_dem_correction_terms_follow_the_gcps(block, settings, n_gcp, n_dem):
    """An offset from min_gcps_dem_bias GCPs on, a tilt too when asked for
    and at least 3 GCPs."""
    sc = make_scenario(block, n_gcp, "srtm_like")
    start = planar_adjustment(sc.problem, sc.dem, state=None).state
    r = l1_refinement(sc.problem, sc.dem, start, replace(
        settings, solver=SOLVER, iteration=replace(FAST, max_iterations=2)))
    assert _n_dem(r) == n_dem


def _replay(history, settings):
    """The trust region of every program from the previous one's outcome:
    kept when accepted with a realised gain of at least keep_region times the
    predicted, shrunk by ``shrink`` when accepted with less, by 0.25 when
    rejected; never below a tenth of the tolerance."""
    bound = settings.bound_plane
    floor = 0.1 * settings.iteration.tol_plane
    out = [bound]
    f_cur = None
    for row in history:
        f_prev = f_cur if f_cur is not None else row["objective_before"]
        predicted = f_prev - row["lp_objective"]
        if row["accepted"]:
            agreement = (f_prev - row["objective"]) / predicted if predicted > 0 else 0.0
            factor = 1.0 if agreement >= settings.keep_region else settings.shrink
            f_cur = row["objective"]
        else:
            factor = 0.25
            f_cur = f_prev
        bound = max(bound * factor, floor)
        out.append(bound)
    return out


@pytest.mark.parametrize("keep_region, changes", [(0.75, False), (1.5, True)])
def test_the_trust_region_follows_the_gain_of_each_step(case, keep_region, changes):
    """A region far too small for the planar start's corrections (5 cm, 0.01
    px): every program is limited, and the region after each must be what
    the rule gives from the programs' objectives. The linear model of this
    block is nearly exact (gains agree to 1e-4), so with keep_region 0.75
    the region is kept and with 1.5 (more than any gain can agree) it
    shrinks after every program."""
    problem, dem, start = case
    s = replace(SMALL, iteration=replace(FAST, max_iterations=8), keep_region=keep_region,
                shrink=0.5)
    r = l1_refinement(problem, dem, start, s)
    f = Objective(problem, dem, start, 1)
    rows = [dict(h) for h in r.history]
    rows[0]["objective_before"] = f(start)
    bounds = _replay(rows, s)
    assert [h["bound_plane_m"] for h in r.history] == pytest.approx(bounds[:len(rows)], rel=1e-12)
    assert len(rows) >= 3 and (len(set(np.round(bounds[:len(rows)], 9))) > 1) == changes
    assert all(h["max_point_step_m"] <= h["bound_plane_m"] * np.sqrt(2) + 1e-9 for h in rows)


def test_each_stop_is_named(case):
    problem, dem, start = case
    base = L1Settings(iteration=FAST, solver=SOLVER)
    r = l1_refinement(problem, dem, start, replace(
        base, iteration=replace(FAST, max_iterations=1), bound_plane=0.01,
                                                   bound_height=0.01, bound_bias=0.001))
    assert r.status == Status.ITERATION_LIMIT and r.iterations == 1
    assert r.reason == "iteration limit of 1 linear programs reached"
    # Without the objective's rules (tol_objective 0) the steps decide.
    r = l1_refinement(problem, dem, start, replace(base, solver=LpSolver.SCIPY,
                                                   tol_objective=0.0))
    assert r.converged and r.reason == ("converged: steps below 0.001 m (plane), 0.001 m "
                                        "(height), 0.0001 px (bias)")

    def below(h):
        return (h["accepted"] and h["max_point_step_m"] < 1e-3 and h["max_dh_m"] < 1e-3
                and h["max_bias_step_px"] < 1e-4)
    # It stops at the first program whose steps are all below the tolerances.
    assert below(r.history[-1]) and not any(below(h) for h in r.history[:-1])
    # The structured method's last step is inside the region and its gain
    # as predicted (measured: after two programs; one with the correction at
    # the measured coordinates).
    r = l1_refinement(problem, dem, start, replace(base, solver=LpSolver.STRUCTURED))
    assert r.converged and r.reason == (
        "converged: the last step stayed inside the trust region and the linear model "
        "predicted its gain to 1e-06 of the objective")
    assert r.iterations == len(r.history) == 2
    # Tolerances on the steps that no step meets: the objective decides.
    r = l1_refinement(problem, dem, start, replace(
        base, solver=LpSolver.SCIPY,
        iteration=replace(FAST, tol_plane=1e-12, tol_height=1e-12, tol_bias=1e-12),
                                                   tol_objective=1e-6))
    assert r.converged and r.reason in (
        "converged: the last step stayed inside the trust region and the linear model "
        "predicted its gain to 1e-06 of the objective",
        "converged: the objective changed by less than 1e-06 (relative) in the last step")
    assert r.iterations >= 2
    r = l1_refinement(problem, dem, start, replace(
        base, bound_plane=1e-4, bound_height=1e-4, bound_bias=1e-5,
        iteration=replace(FAST, tol_plane=1e-3, tol_height=1e-3, tol_bias=1e-4), shrink=0.01,
        keep_region=2.0, tol_objective=0.0))
    assert r.converged


def _scripted(monkeypatch, step, claims=None):
    """Replace the solver by ``step(G, b, upper, k) -> z`` for program k; the
    program's objective is reported as sum |b - G z| (the linear model), or
    as ``claims(b)`` when given."""
    from rpcblock.core.adjust.lp import LpResult
    calls = []

    def solve(G, b, lower, upper, *a, **kw):
        calls.append(upper.copy())
        z = step(G, b, upper, len(calls))
        objective = float(np.sum(np.abs(b - G @ z))) if claims is None else claims(b)
        return LpResult(z=z, objective=objective, solver="scripted", seconds=0.0)
    monkeypatch.setattr(l1_mod, "solve_l1", solve)
    return calls


def test_a_harmful_step_is_rejected_and_the_region_shrinks_to_the_floor(case, monkeypatch):
    """Programs that claim a gain (objective 0) for steps that raise the true
    objective (every unknown at the edge of the region, against the
    residuals' gradient): each is rejected, the region shrinks by 4 down to
    a tenth of the tolerances, and the refinement stops there with the
    start kept."""
    problem, dem, start = case

    def harmful(G, b, upper, k):
        return -upper * np.sign(G.T @ np.sign(b))
    calls = _scripted(monkeypatch, harmful, claims=lambda b: 0.0)
    s = L1Settings(iteration=replace(FAST, max_iterations=25))
    r = l1_refinement(problem, dem, start, s)
    assert r.converged and r.reason == "converged: the trust region shrank to the thresholds"
    assert not any(h["accepted"] for h in r.history)
    f = Objective(problem, dem, start, 1)
    assert all(h["objective"] == pytest.approx(f(start), rel=1e-12) for h in r.history)
    planes = [c[f.nb] for c in calls]
    floor = 0.1 * s.iteration.tol_plane
    assert planes == pytest.approx([max(20.0 * 0.25 ** k, floor) for k in range(len(planes))])
    # The last program's region, shrunk once more, reaches the floor.
    assert 0.25 * planes[-1] < floor < planes[-1]
    assert np.array_equal(r.state.lon, start.lon) and np.array_equal(r.state.h, start.h)
    assert [h["iteration"] for h in r.history] == list(range(1, len(r.history) + 1))
    # A region 1.5 times the floor after the first rejection is not yet the
    # floor: a second program follows.
    r = l1_refinement(problem, dem, start, replace(s, bound_plane=6e-4, bound_height=6e-4,
                                                   bound_bias=6e-5))
    assert r.iterations == 2 and r.reason == "converged: the trust region shrank to the thresholds"


def test_a_step_that_gains_nothing_ends_the_refinement_at_the_second_program(case, monkeypatch):
    """A step of one bias parameter, downhill, by twice the tolerance, that
    lowers the objective by less than tol_objective: not a convergence of
    the steps, and on the first program not yet of the objective; on the
    second it is."""
    problem, dem, start = case

    def tiny(G, b, upper, k):
        # Downhill: against the gradient of sum |b - G z| at z = 0, along
        # the bias parameter where it is steepest (a point would move off
        # the DEM, where its height row has a kink at the planar start).
        g = G.T @ np.sign(b)
        j = int(np.argmax(np.abs(g[:6 * problem.n_images])))
        z = np.zeros(upper.size)
        z[j] = 2e-4 * np.sign(g[j])
        return z
    # The program promises twice tol_objective: the step is not "as
    # predicted" (that would end the refinement at once).
    _scripted(monkeypatch, tiny, claims=lambda b: float(np.sum(np.abs(b))) * (1 - 2e-3))
    r = l1_refinement(problem, dem, start, L1Settings(iteration=FAST, tol_objective=1e-3))
    assert r.converged and r.iterations == 2
    assert r.reason == ("converged: the objective changed by less than 0.001 (relative) in "
                        "the last step")
    assert r.history[0]["max_bias_step_px"] == pytest.approx(2e-4, rel=1e-12)
    assert all(h["accepted"] for h in r.history)
    assert r.history[1]["objective"] < r.history[0]["objective"]
    assert r.timings["solver"] == "scripted" and r.timings["lp_s"] == 0.0
    assert r.timings["per_iteration_s"] == pytest.approx(r.timings["iterations_s"] / 2)
    assert 0 < r.timings["iterations_s"] < 600


def test_a_zero_step_is_accepted(case, monkeypatch):
    """A program that finds nothing to change (z = 0: the start is its
    optimum) leaves the objective exactly as it was: that step is accepted
    and ends the refinement on its size."""
    problem, dem, start = case
    _scripted(monkeypatch, lambda G, b, upper, k: np.zeros(upper.size))
    r = l1_refinement(problem, dem, start, L1Settings(iteration=FAST))
    assert r.iterations == 1 and r.history[0]["accepted"]
    assert r.reason.startswith("converged: steps below")
    assert r.timings["per_iteration_s"] == r.timings["iterations_s"]


def test_the_history_gives_the_largest_steps_of_each_program(case):
    """One program from the planar start: the largest plane and height steps
    (metres) and bias step (pixels) are those between the start and the
    result."""
    problem, dem, start = case
    r = l1_refinement(problem, dem, start, L1Settings(iteration=replace(FAST, max_iterations=1),
                                                      solver=SOLVER))
    h = r.history[0]
    mx, my = metres_per_degree(start.lat)
    plane = np.hypot((r.state.lon - start.lon) * mx, (r.state.lat - start.lat) * my)
    assert h["max_point_step_m"] == pytest.approx(np.max(plane), rel=1e-6)
    assert h["max_dh_m"] == pytest.approx(np.max(np.abs(r.state.h - start.h)), rel=1e-6)
    assert h["max_bias_step_px"] == pytest.approx(np.max(np.abs(r.state.bias - start.bias)),
                                                  rel=1e-9)
    assert h["iteration"] == 1 and h["accepted"] and r.method == "planar+L1"


def _time_limit(*a):
    raise ConvergenceError("time limit reached")


def test_a_failed_program_keeps_the_last_accepted_state(case, monkeypatch):
    problem, dem, start = case
    s = SMALL
    one = l1_refinement(problem, dem, start,
                        replace(s, iteration=replace(s.iteration, max_iterations=1)))
    _replace_program(monkeypatch, 2, _time_limit)
    r = l1_refinement(problem, dem, start, s)
    reason = ("stopped: linear program 2 was not solved (time limit reached); the last "
              "accepted state (after 1 programs) is kept")
    assert r.status == Status.STOPPED and r.reason == reason
    assert r.warnings == (f"L1 refinement {reason}.",)
    for name in ("bias", "lon", "lat", "h", "dem_bias"):
        assert np.array_equal(getattr(r.state, name), getattr(one.state, name))
    # The first program failing: the start is kept, no solver has answered.
    _replace_program(monkeypatch, 1, _time_limit)
    r = l1_refinement(problem, dem, start, s)
    assert r.reason.endswith("the last accepted state (after 0 programs) is kept")
    assert r.timings["solver"] == "" and r.iterations == 0
    assert np.array_equal(r.state.lon, start.lon) and np.array_equal(r.state.h, start.h)


def test_each_program_gets_its_region_columns_and_target(case, monkeypatch):
    """What the solver is given: the trust region as bounds, where the
    point columns are, the time limit and solver asked for, and from the
    second program on the objective to beat (the current one less
    tol_objective, relative); the timings add up the programs'."""
    problem, dem, start = case
    real = l1_mod.solve_l1
    calls = []

    def recording(G, b, lower, upper, time_limit, prefer, stop, points=None, target=None):
        calls.append(dict(lower=lower.copy(), upper=upper.copy(), time_limit=time_limit,
                          prefer=prefer, points=points, target=target))
        return real(G, b, lower, upper, time_limit, prefer, stop, points=points, target=target)
    monkeypatch.setattr(l1_mod, "solve_l1", recording)
    s = L1Settings(iteration=replace(FAST, max_iterations=3), solver=LpSolver.SCIPY,
                   bound_plane=0.05, bound_height=0.04, bound_bias=0.01, time_limit=77.0,
                   tol_objective=1e-5)
    r = l1_refinement(problem, dem, start, s)
    f = Objective(problem, dem, start, 1)
    I, P, k = problem.n_images, problem.n_points, len(f.active)
    assert len(calls) == len(r.history) == 3
    first = calls[0]
    assert np.array_equal(first["upper"], np.r_[np.full(I * k, 0.01), np.tile([0.05, 0.05, 0.04], P),
                                                0.04])
    assert np.array_equal(first["lower"], -first["upper"])
    assert (first["time_limit"], first["prefer"], first["target"]) == (77.0, LpSolver.SCIPY, None)
    pc = first["points"]
    assert (pc.start, pc.count, pc.size, pc.camera_block) == (I * k, P, 3, k)
    for c, before in zip(calls[1:], r.history[:-1]):
        assert c["target"] == pytest.approx(before["objective"] * (1 - 1e-5), rel=1e-15)
    assert r.timings["solver"] == "scipy-highs"
    assert r.timings["lp_s"] == pytest.approx(sum(h["lp_seconds"] for h in r.history))
    assert r.timings["lp_s"] > 0


def test_a_program_that_proves_no_gain_ends_the_refinement(case, monkeypatch):
    """The structured method's proof that no step beats the target: the
    refinement stops converged, with that program in the history as not
    accepted and the state of the program before."""
    from rpcblock.core.adjust.lp import LpResult
    problem, dem, start = case
    s = SMALL
    one = l1_refinement(problem, dem, start,
                        replace(s, iteration=replace(s.iteration, max_iterations=1)))
    _replace_program(monkeypatch, 2, lambda G, *a: LpResult(
        z=np.zeros(G.shape[1]), objective=1.0, solver="structured-ipm", seconds=0.5,
        above_target=True))
    r = l1_refinement(problem, dem, start, s)
    assert r.converged and r.iterations == 2
    assert r.reason == ("converged: the linear program proved that no step lowers the objective "
                        "by 1e-06 (relative)")
    last = r.history[-1]
    assert not last["accepted"] and last["objective"] == one.history[0]["objective"]
    assert last["lp_seconds"] == 0.5 and r.timings["solver"] == "structured-ipm"
    assert (last["max_point_step_m"], last["max_dh_m"], last["max_bias_step_px"]) == (0, 0, 0)
    assert np.array_equal(r.state.lon, one.state.lon) and np.array_equal(r.state.h, one.state.h)


def test_left_out_measurements_weigh_nothing(case):
    """Leaving measurements out equals giving them weight zero in the
    objective: the solution is a minimum of that objective."""
    problem, dem, start = case
    exclude = np.zeros(problem.n_obs, bool)
    tie = np.nonzero(problem.role[problem.obs_point] == Role.TIE)[0]
    exclude[tie[::7]] = True
    r = l1_refinement(problem, dem, start, L1Settings(iteration=FAST, solver=SOLVER),
                      exclude=exclude)
    f = Objective(problem, dem, start, 1, exclude=exclude)
    assert r.history[-1]["objective"] == pytest.approx(f(r.state), rel=1e-9)
    assert np.all(r.flagged[exclude])
    full = Objective(problem, dem, start, 1)
    assert f(r.state) < full(r.state)
    rng = np.random.default_rng(3)
    scale = np.r_[np.full(f.nb, 0.01), np.full(3 * problem.n_points, 0.05), 0.05]
    assert min(f(f.moved(r.state, scale * rng.standard_normal(f.size)))
               for _ in range(50)) > f(r.state) * (1 - 1e-7)


@pytest.mark.parametrize("left_out", [False, True])
def test_the_precision_is_that_of_least_squares_at_the_solution(case, left_out):
    """Point and bias sigmas against the dense inverse of J^T J, J the
    numerical Jacobian of the weighted residuals (images, DEM heights with
    the DEM correction held, GCPs, priors), scaled by the result's sigma0,
    to 1e-6 (the DEM slopes are small here: a wrong sign of one is seen at
    1e-6, not at 1e-3).
    Measurements left out (and those the solution flags) are left out of J."""
    problem, dem, start = case
    exclude = None
    if left_out:
        exclude = np.zeros(problem.n_obs, bool)
        exclude[np.nonzero(problem.role[problem.obs_point] == Role.TIE)[0][::5]] = True
    r = l1_refinement(problem, dem, start, L1Settings(solver=SOLVER), exclude=exclude)
    if left_out:
        assert np.all(r.flagged[exclude])
    # Flagged measurements (left out, or beyond FLAG_K) carry no weight.
    f = Objective(problem, dem, start, 1, exclude=r.flagged)
    fixed = f.size - 1          # the DEM offset is held

    def res(x):
        return f.residuals(f.moved(r.state, np.r_[x, 0.0]))
    J = approx_derivative(res, np.zeros(fixed), method="3-point",
                          abs_step=np.r_[np.full(f.nb, 1e-4), np.full(3 * problem.n_points, 1e-3)])
    assert np.any(r.flagged) == left_out
    C = np.linalg.inv(J.T @ J) * r.sigma0 ** 2
    sd = np.sqrt(np.diag(C))
    assert np.allclose(r.point_sigma.ravel(), sd[f.nb:], rtol=1e-6)
    k = len(f.active)
    assert np.allclose(r.bias_sigma[:, f.active].ravel(), sd[:f.nb], rtol=1e-6)
    assert np.all(np.isnan(r.bias_sigma[:, [i for i in range(6) if i not in f.active]]))
    assert k == 6


def test_cancellation_is_polled_during_and_after_every_program(case):
    """During program k (the structured method polls while it iterates) the
    fraction done is (k - 1) / max_iterations, after it k / max_iterations;
    a request after the second program stops the refinement."""
    problem, dem, start = case
    seen = []

    def progress(x):
        seen.append(x)
        return x >= 2 / 25
    with pytest.raises(CancelledError, match="^L1 refinement cancelled.$"):
        l1_refinement(problem, dem, start, replace(SMALL, solver=LpSolver.STRUCTURED), progress)
    assert seen[0] == 0.0 and seen[-1] == 2 / 25 and max(seen) == 2 / 25
    during_second = seen[seen.index(1 / 25) + 1:-1]
    assert during_second and set(during_second) == {1 / 25}
    # A request during a program stops it there.
    polls = []

    def early(x):
        polls.append(x)
        return len(polls) == 3
    with pytest.raises(CancelledError):
        l1_refinement(problem, dem, start, L1Settings(iteration=FAST, solver=LpSolver.STRUCTURED),
                      early)
    assert polls == [0.0, 0.0, 0.0]


def test_a_free_network_is_polished_in_the_vendor_datum(block):
    sc = make_scenario(block, 0, "srtm_like")
    start = planar_adjustment(sc.problem, sc.dem).state
    r = l1_refinement(sc.problem, sc.dem, start, L1Settings(iteration=FAST, solver=SOLVER))
    assert r.warnings[0] == (
        "No GCP: the L1 programs do not hold a free network's datum, so the planar polish "
        "(with its inner constraints) follows on the measurements L1 did not flag.")
    assert r.method == "planar+L1" and any(h.get("stage") == "polish" for h in r.history)
    loose = l1_refinement(sc.problem, sc.dem, start, L1Settings(
        iteration=replace(FAST, datum=False), solver=SOLVER))
    assert not loose.warnings and all("stage" not in h for h in loose.history)


def test_the_polish_is_a_planar_adjustment_on_the_unflagged_measurements(case):
    problem, dem, start = case
    exclude = np.zeros(problem.n_obs, bool)
    exclude[[0, 5]] = True
    s = L1Settings(iteration=FAST, solver=SOLVER, polish=True)
    r = l1_refinement(problem, dem, start, s, exclude=exclude)
    plain = l1_refinement(problem, dem, start, replace(s, polish=False), exclude=exclude)
    n_l1 = plain.iterations
    polish = [h for h in r.history if h.get("stage") == "polish"]
    assert len(r.history) == n_l1 + len(polish) == r.iterations and polish
    assert np.all(r.flagged[exclude])
    assert r.reason.startswith(f"L1 {plain.reason} after {n_l1} linear programs; planar polish "
                               f"on {problem.n_obs - 2} unflagged measurements: converged")
    assert np.array_equal(r.state.dem_bias, plain.state.dem_bias)
    assert r.method == "planar+L1" and "polish_s" in r.timings
    # The polished points: a planar adjustment from the L1 solution on the
    # DEM corrected by the L1 offset.
    from rpcblock.core.adjust.kernel import IterationSettings
    from rpcblock.core.adjust.planar import PlanarSettings
    from rpcblock.core.geometry.dem import CorrectedDem
    frame = l1_mod._Frame(start.lon, start.lat)
    ref = planar_adjustment(problem, CorrectedDem(dem, frame.lon0, frame.lat0,
                                                  plain.state.dem_bias[:1]),
                            PlanarSettings(IterationSettings(precision=False)), state=plain.state,
                            exclude=exclude)
    assert np.allclose(r.state.h, ref.state.h, atol=1e-9)
    assert np.allclose(r.state.lon, ref.state.lon, atol=1e-12)


def test_the_points_are_intersected_by_least_squares_with_the_l1_images_held(case):
    """``intersect`` (the default) keeps the L1 image parameters and DEM
    correction exactly and moves only the points: each to the minimum of its
    own least-squares objective (its measurements / sigma, its height minus
    the corrected DEM read there / sigma_DEM, a GCP's survey), found here
    independently by SciPy's least_squares from the L1 vertex."""
    from scipy.optimize import least_squares
    problem, dem, start = case
    raw = l1_refinement(problem, dem, start, L1Settings(iteration=FAST, solver=SOLVER))
    r = l1_refinement(problem, dem, start, L1Settings(iteration=FAST, solver=SOLVER,
                                                      intersect=True))
    assert np.array_equal(r.state.bias, raw.state.bias)
    assert np.array_equal(r.state.dem_bias, raw.state.dem_bias)
    assert not r.flagged.any() and not raw.flagged.any()
    sg = problem.sigmas
    sigma = problem.obs_sigma()
    moved = 0.0
    for p in range(problem.n_points):
        rows = problem.obs_point == p
        h_dem = float(dem.sample(r.state.lon[p:p + 1], r.state.lat[p:p + 1])[0]) \
            + raw.state.dem_bias[0]
        mx, my = (float(v) for v in metres_per_degree(raw.state.lat[p]))

        def res(x):
            s = raw.state.copy()
            mask = np.arange(problem.n_points) == p
            apply_point_step(s, x[0], x[1], x[2], mask=mask)
            out = [(linearise(problem, s, jacobians=False).r[rows] / sigma[rows, None]).ravel(),
                   [(s.h[p] - h_dem) / sg.dem]]
            if problem.role[p] == Role.CONTROL:
                out.append([(problem.survey[p, 0] - s.lon[p]) * mx / sg.gcp_plane,
                            (problem.survey[p, 1] - s.lat[p]) * my / sg.gcp_plane,
                            (problem.survey[p, 2] - s.h[p]) / sg.gcp_height])
            return np.concatenate(out)

        x = least_squares(res, np.zeros(3), x_scale=1.0, xtol=1e-12, ftol=1e-12).x
        east = (r.state.lon[p] - raw.state.lon[p]) * mx
        north = (r.state.lat[p] - raw.state.lat[p]) * my
        up = r.state.h[p] - raw.state.h[p]
        # The intersection stops once its steps are below 1 mm (tol_plane,
        # tol_height): where the DEM read at the moving point couples the
        # height, the last step leaves up to a few mm (0.8 mm here, 2.5 mm
        # with QGIS 3.40's numpy 2 / SciPy 1.15).
        assert np.allclose([east, north], x[:2], atol=2e-3), (p, [east, north, up], x)
        assert abs(up - x[2]) <= 5e-3, (p, [east, north, up], x)
        moved = max(moved, float(np.hypot(x[0], x[1])))
    assert moved > 0.1      # the vertices were not already the minima


def test_a_blunder_of_a_two_image_point_takes_both_measurements_out(case):
    """A 30 px blunder in a two-image tie point cannot be told from its good
    measurement: both are flagged and marked ambiguous. One in a tie point of
    four images, or in a GCP of two, is flagged alone (named)."""
    problem, dem, start = case
    n = np.bincount(problem.obs_point, minlength=problem.n_points)
    tie = problem.role == Role.TIE
    # The block's points of four images are its check points: one becomes a
    # tie point.
    two = np.nonzero(tie & (n == 2))[0][0]
    many = np.nonzero((problem.role == Role.CHECK) & (n == 4))[0][0]
    gcp = np.nonzero((problem.role == Role.CONTROL) & (n == 2))[0][0]
    bad = [np.nonzero(problem.obs_point == two)[0][0],
           np.nonzero(problem.obs_point == many)[0][0],
           np.nonzero(problem.obs_point == gcp)[0][0]]
    role = problem.role.copy()
    role[many] = Role.TIE
    dirty = replace(problem, sample=problem.sample.copy(), role=role)
    dirty.sample[bad] += 30.0
    r = l1_refinement(dirty, dem, start, L1Settings(iteration=FAST, solver=SOLVER,
                                                    intersect=True))
    pair = problem.obs_point == two
    assert r.flagged[pair].all() and r.unresolved()[pair].all()
    rest = (problem.obs_point == many)
    assert r.named()[bad[1]] and r.flagged[rest].sum() == 1 and not r.unresolved()[rest].any()
    # A two-image GCP: its survey tells which measurement is wrong.
    rest = problem.obs_point == gcp
    assert r.named()[bad[2]] and r.flagged[rest].sum() == 1
