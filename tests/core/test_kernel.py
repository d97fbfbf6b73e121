"""The least-squares kernel against independent references: each configuration
(planar, mixed bundle, DEM-weighted) against scipy.optimize.least_squares on
the same objective, and its covariances against a dense inverse."""

import numpy as np
import pytest
from helpers import mixed_block_case, point_models, remembered
from rpcblock.core.adjust.kernel import Hooks, IterationSettings, PointModel, iterate
from rpcblock.core.adjust.weights import step_components
from rpcblock.core.data.block import Role
from rpcblock.core.geometry.geodesy import metres_per_degree
from scipy.optimize import OptimizeResult, least_squares
from scipy.optimize._numdiff import approx_derivative

TIGHT = IterationSettings(max_iterations=60, tol_plane=1e-8, tol_height=1e-8, tol_bias=1e-8,
                          huber_k=None, precision=True)


@pytest.fixture(scope="module")
def mixed(simulated):
    """TH-1-like forward + nadir with 8 GCPs (helpers.mixed_block_case)."""
    return mixed_block_case(simulated)


def _reference(problem, dem, state, models, dem_at=None):
    """Minimise the configuration's objective with scipy (numerical Jacobian).

    Unknowns: the active normalised bias parameters and, per point, east /
    north (metres, at that point's start latitude) and up, or east / north
    only for points on the DEM and for GCPs of the planar configuration.
    ``dem_at`` (P, 2): lon, lat where the DEM height observations of the
    DEM-weighted points are read (the kernel's fixed point: the DEM observes
    the height at the adjusted position)."""
    I, P = problem.n_images, problem.n_points
    active = list(problem.bias_model.active)
    k = len(active)
    ctl = problem.role == Role.CONTROL
    on_dem = (models == PointModel.ON_DEM) & ~ctl
    weighted = (models == PointModel.DEM_WEIGHTED) & ~ctl
    planar = bool(np.all(on_dem | ctl))
    has_up = ~on_dem & ~(ctl & planar)
    mx0, my0 = metres_per_degree(state.lat)
    sigma = problem.obs_sigma()
    wb = 1.0 / problem.sigmas.bias_vector()[active]
    up_index = np.cumsum(has_up) - 1
    n_up = int(has_up.sum())

    def unpack(x):
        bias = np.zeros((I, 6))
        bias[:, active] = x[:I * k].reshape(I, k)
        en = x[I * k:I * k + 2 * P].reshape(P, 2)
        up = np.zeros(P)
        up[has_up] = x[I * k + 2 * P:]
        lon = state.lon + en[:, 0] / mx0
        lat = state.lat + en[:, 1] / my0
        h = state.h + up
        h = np.where(on_dem, dem.sample(lon, lat), h)
        return bias, lon, lat, h

    def fun(x):
        bias, lon, lat, h = unpack(x)
        res = []
        comp = np.empty((2, problem.n_obs))
        for j, rpc in enumerate(problem.rpcs):
            sel = problem.obs_image == j
            p = problem.obs_point[sel]
            comp[:, sel] = rpc.project(lon[p], lat[p], h[p])
        b = bias[problem.obs_image]
        # The correction at the projection (core/block.py's model).
        sn, ln = problem.normalised_image_coords(comp[0], comp[1])
        for axis, k0, coord in ((0, 0, problem.sample), (1, 3, problem.line)):
            corr = b[:, k0] + b[:, k0 + 1] * sn + b[:, k0 + 2] * ln
            res.append((coord - comp[axis] - corr) / sigma)
        res.append(-x[:I * k] * np.tile(wb, I))
        mx, my = metres_per_degree(lat[ctl])
        res.append((problem.survey[ctl, 0] - lon[ctl]) * mx / problem.sigmas.gcp_plane)
        res.append((problem.survey[ctl, 1] - lat[ctl]) * my / problem.sigmas.gcp_plane)
        if not planar:
            res.append((problem.survey[ctl, 2] - h[ctl]) / problem.sigmas.gcp_height)
        if weighted.any():
            hd = dem.sample(dem_at[weighted, 0], dem_at[weighted, 1])
            res.append((hd - h[weighted]) / problem.sigmas.dem)
        return np.concatenate(res)

    x0 = np.zeros(I * k + 2 * P + n_up)

    def solve():
        # Central differences: with forward differences the block's flat
        # directions (DEM-held heights) are resolved to 1e-4 m only.
        sol = least_squares(fun, x0, jac="3-point", method="trf", x_scale="jac", xtol=1e-15,
                            ftol=1e-15, gtol=1e-15, max_nfev=500)
        return OptimizeResult(x=sol.x, cost=sol.cost, success=sol.success)
    # The objective is made of the data and geometry stages alone, so the
    # solution is kept for the same inputs (helpers.remembered): each run
    # of the kernel's mutants would take seconds for it, the kernel
    # milliseconds.
    sol = remembered("kernel-reference", ("geometry", "data"),
                     (problem, dem, state, models, dem_at), solve)
    sol.objective = fun
    sol.inputs = (problem, dem, state, models, dem_at)

    def pack(st):
        en = np.stack([(st.lon - state.lon) * mx0, (st.lat - state.lat) * my0], axis=1)
        return np.concatenate([st.bias[:, active].ravel(), en.ravel(),
                               (st.h - state.h)[has_up]])
    sol.pack = pack
    return unpack(sol.x), sol, up_index, has_up


def _jacobian(sol, x):
    """The central-difference Jacobian of the reference's normalised
    residuals at ``x``, kept like the reference's solution."""
    return remembered("kernel-jacobian", ("geometry", "data"), (sol.inputs, x),
                      lambda: approx_derivative(sol.objective, x, method="3-point"))


def _compare(problem, result, ref):
    """Within 5e-6 m and 1e-6 px of the reference's solution, at the same
    objective value (1e-12 relative). Not closer: along the block's flattest
    direction (the DEM-weighted heights) the two solutions, 2e-6 m apart,
    have objectives equal to 2e-14 relative, the rounding of the sum."""
    (bias, lon, lat, h), sol, _, _ = ref
    cost = 0.5 * float(np.sum(sol.objective(sol.pack(result.state)) ** 2))
    assert cost == pytest.approx(sol.cost, rel=1e-12)
    mx, my = metres_per_degree(lat)
    de = (result.state.lon - lon) * mx
    dn = (result.state.lat - lat) * my
    dh = result.state.h - h
    assert np.max(np.abs(de)) < 5e-6 and np.max(np.abs(dn)) < 5e-6, (de, dn)
    assert np.max(np.abs(dh)) < 5e-6, dh
    assert np.max(np.abs(result.state.bias - bias)) < 1e-6


@pytest.fixture(scope="module")
def solved(mixed):
    """kind -> (models, kernel result, reference), each computed once: the
    reference costs seconds, the kernel milliseconds."""
    problem, dem, state = mixed
    cache = {}

    def get(kind):
        if kind not in cache:
            models = point_models(problem, kind)
            result = iterate(problem, dem, models, TIGHT, state, kind)
            dem_at = np.stack([result.state.lon, result.state.lat], axis=1)
            cache[kind] = models, result, _reference(problem, dem, state, models, dem_at)
        return cache[kind]
    return get


@pytest.mark.parametrize("kind", ["planar", "bundle", "dem_weighted"])
def test_kernel_reaches_the_least_squares_optimum(mixed, solved, kind):
    """Same objective and solution as an independent solver on the same
    observations (see ``_compare`` for the tolerance)."""
    problem, dem, state = mixed
    models, result, ref = solved(kind)
    if kind == "bundle":
        on = models == PointModel.ON_DEM
        assert on.any() and (models == PointModel.FREE).any()     # really mixed
    assert result.converged
    assert ref[1].success
    _compare(problem, result, ref)
    # The reference started from the kernel's start: a kernel that did not
    # move would fail (the biases are metres to tens of metres).
    assert np.max(np.abs(result.state.bias)) > 0.1


@pytest.mark.parametrize("kind", ["planar", "dem_weighted"])
def test_covariances_equal_a_dense_inverse(mixed, solved, kind):
    """Cofactors of the bias parameters and of the points from the Schur
    solver against the inverse of the dense normal matrix J^T J, J the
    central-difference Jacobian of the reference's normalised residuals at
    the kernel's solution. Tolerance 1e-4 relative: the central differences
    straddle DEM cell edges, where the bilinear surface bends (measured
    7e-6 at the kernel's solution, 1e-4 at the reference's, 3e-8 at a
    solution iterated to 1e-10 m); dropping the camera term of the point
    covariance changes the sigmas by percents. Not trf's returned Jacobian:
    that is of its last step (off by up to 7 %)."""
    problem, dem, state = mixed
    models, result, ref = solved(kind)
    _, sol, up_index, has_up = ref
    J = _jacobian(sol, sol.pack(result.state))
    Q = np.linalg.inv(J.T @ J)
    I, P = problem.n_images, problem.n_points
    k = len(problem.bias_model.active)
    s0 = result.sigma0
    q_bias = np.sqrt(np.diag(Q)[:I * k]).reshape(I, k)
    got = result.bias_sigma[:, list(problem.bias_model.active)] / s0
    assert np.allclose(got, q_bias, rtol=1e-4), np.max(np.abs(got / q_bias - 1))
    q_e = np.sqrt(np.diag(Q)[I * k:I * k + 2 * P:2])
    q_n = np.sqrt(np.diag(Q)[I * k + 1:I * k + 2 * P:2])
    assert np.allclose(result.point_sigma[:, 0] / s0, q_e, rtol=1e-4)
    assert np.allclose(result.point_sigma[:, 1] / s0, q_n, rtol=1e-4)
    if kind == "dem_weighted":
        q_u = np.sqrt(np.diag(Q)[I * k + 2 * P:])
        assert np.allclose(result.point_sigma[has_up, 2] / s0, q_u, rtol=1e-4)


def test_variance_components_equal_dense_redundancies(mixed, solved):
    """The redundancies of the observation groups (tie and surveyed image
    measurements, DEM heights, priors of the linear bias terms) and their
    weighted squares, from the kernel's block-wise cofactors, against
    n - sum of the leverages J_i (J^T J)^-1 J_i^T of the reference's dense
    Jacobian at the same solution."""
    from rpcblock.core.data.block import linearise
    problem, dem, state = mixed
    models = point_models(problem, "dem_weighted")
    seen = []

    def spy(prob, step):
        seen.append(step_components(step, with_groups=True))
        return prob, True
    result = iterate(problem, dem, models, TIGHT, state, "dem_weighted", hooks=Hooks(reweigh=spy))
    # The hook leaves the sigmas as they are, so the run is the plain one and
    # the plain run's reference applies.
    _, plain, (_, sol, _, _) = solved("dem_weighted")
    assert np.array_equal(result.state.lon, plain.state.lon)
    assert np.array_equal(result.state.h, plain.state.h)
    # The hook's last call saw the state before the final step; the
    # reference is evaluated there too.
    x = sol.pack(result.state)
    J = _jacobian(sol, x)
    lev = np.einsum("ij,jk,ik->i", J, np.linalg.inv(J.T @ J), J)
    M, I = problem.n_obs, problem.n_images
    active = list(problem.bias_model.active)
    k = len(active)
    surveyed = np.tile(problem.role[problem.obs_point] != Role.TIE, 2)
    img = lev[:2 * M]
    prior = lev[2 * M:2 * M + I * k].reshape(I, k)
    linear = np.isin(active, (1, 2, 4, 5))
    n_ctl = int(np.sum(problem.role == Role.CONTROL))
    dem_lev = lev[2 * M + I * k + 3 * n_ctl:]
    c = seen[-1]
    assert c.n_img == 2 * M and c.n_srv == int(surveyed.sum()) and c.n_lin == I * int(linear.sum())
    assert c.r_img == pytest.approx(2 * M - img.sum(), rel=1e-4)
    assert c.r_srv == pytest.approx(surveyed.sum() - img[surveyed].sum(), rel=1e-4)
    assert c.r_lin == pytest.approx(c.n_lin - prior[:, linear].sum(), rel=1e-4)
    assert c.r_dem == pytest.approx(dem_lev.size - dem_lev.sum(), rel=1e-4)
    r = linearise(problem, result.state, jacobians=False).r / problem.obs_sigma()[:, None]
    assert c.omega_img == pytest.approx(float(np.sum(r ** 2)), rel=1e-3)
    b = result.state.bias[:, active][:, linear] / problem.sigmas.bias_vector()[active][linear]
    assert c.omega_lin == pytest.approx(float(np.sum(b ** 2)), rel=1e-3)


def test_a_kept_linearisation_is_given_only_for_the_same_state(mixed):
    """linearise gives its last evaluation again only at a state of the same
    values (lon, lat, h, bias), against a fresh evaluation by the uncached
    function, and its arrays cannot be changed by a caller."""
    from rpcblock.core.data import block as block_mod
    problem, dem, state = mixed
    first = block_mod.linearise(problem, state)
    assert block_mod.linearise(problem, state.copy()) is first
    for name in ("lon", "lat", "h", "bias"):
        moved = state.copy()
        getattr(moved, name).flat[0] += 1e-7
        lin = block_mod.linearise(problem, moved)
        fresh = block_mod._linearise(problem, moved, True)
        assert lin is not first, name
        assert all(np.array_equal(a, b) for a, b in
                   ((lin.r, fresh.r), (lin.A, fresh.A), (lin.B, fresh.B))), name
        assert not np.array_equal(lin.r, first.r), name
    again = block_mod.linearise(problem, state, jacobians=False)
    assert again.A is None and np.array_equal(again.r, first.r)
    with pytest.raises(ValueError):
        again.r[0, 0] = 1.0
