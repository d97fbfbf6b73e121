"""The variance components' rules at a kernel step of the kernel tests'
block (every point DEM-weighted), each group's weighted squares and
redundancy written out from its definition with the step's own blocks and
a dense inverse of the reduced camera system; the DEM correction's share;
the switches between the exact cofactors and the estimates, at their
limits; the seeded estimate of the diagonal of S^-1 against the exact one.
A few seconds."""

from dataclasses import FrozenInstanceError

import numpy as np
import pytest
import rpcblock.core.adjust.weights as wmod
from helpers import mixed_block_case
from rpcblock.core.adjust.kernel import (Hooks, IterationSettings, PointModel, dem_observations,
                                         iterate, point_priors)
from rpcblock.core.adjust.weights import VarianceComponents, variance_components
from rpcblock.core.data.block import Role


@pytest.fixture(scope="module", params=["dem_weighted", "some_on_dem"])
def step(simulated, request):
    """The last step the kernel hands its reweigh hook on the kernel
    tests' block, every point DEM-weighted (GCPs keep their survey), or
    every third tie and check point on the DEM and the others DEM-weighted."""
    problem, dem, state = mixed_block_case(simulated)
    models = np.full(problem.n_points, PointModel.DEM_WEIGHTED)
    if request.param == "some_on_dem":
        on = (problem.role != Role.CONTROL) & (np.arange(problem.n_points) % 3 == 0)
        models[on] = PointModel.ON_DEM
    seen = []

    def spy(prob, st):
        seen.append(st)
        return prob, True
    iterate(problem, dem, models, IterationSettings(max_iterations=4, precision=False), state,
            "dem_weighted", hooks=Hooks(reweigh=spy))
    assert seen[-1].on_dem.any() == (request.param == "some_on_dem")
    return seen[-1]


def _expected(st, correction=None):
    """Every group of the components without the surveyed points' group
    (no Jacobians given): the point blocks' own inverses and the exact
    diagonal of S^-1, by the formulas of the docstring."""
    p = st.problem
    sigma = p.obs_sigma()
    sd = p.sigmas.dem
    used = st.used
    omega_img = float(np.sum((st.r[used] / sigma[used, None]) ** 2))
    N_dem, _, v, _, ok = dem_observations(p, st.observed_dem, st.state, st.weighted, sd)
    Nprior, _ = point_priors(p, st.state, 3)
    Qpp = st.sol.Npp_inv
    t_points = t_dem = 0.0
    for i in range(p.n_points):
        Ni = Nprior[i] + N_dem[i]
        if st.on_dem[i]:
            Ni = Ni + np.diag([0.0, 0.0, 1.0])
        t_points += np.trace(Qpp[i] @ Ni)
        t_dem += np.trace(Qpp[i] @ N_dem[i])
    S = st.sol.S.toarray() if hasattr(st.sol.S, "toarray") else np.asarray(st.sol.S)
    q = np.diag(np.linalg.inv(S))
    active = list(p.bias_model.active)
    sb = p.sigmas.bias_vector()[active]
    wb = np.tile(1 / sb ** 2, p.n_images)
    lin = np.tile(np.isin(active, (1, 2, 4, 5)), p.n_images)
    b = st.state.bias[:, active].ravel()
    n_img, n_dem = 2 * int(used.sum()), int(ok.sum())
    n_unknowns = S.shape[0] + 3 * p.n_points
    out = dict(omega_img=omega_img, r_img=n_img - (n_unknowns - t_points - np.sum(wb * q)),
               omega_dem=float(np.sum((v[ok] / sd) ** 2)), r_dem=n_dem - t_dem, n_img=n_img,
               n_dem=n_dem, omega_lin=float(np.sum((b ** 2 * wb)[lin])),
               r_lin=int(lin.sum()) - float(np.sum((wb * q)[lin])), n_lin=int(lin.sum()),
               omega_shift=float(np.sum((b ** 2 * wb)[~lin])),
               r_shift=int((~lin).sum()) - float(np.sum((wb * q)[~lin])),
               n_shift=int((~lin).sum()))
    if correction is not None:
        d, t_pc, t_gcp = correction
        out["omega_dem"] += float(np.sum((d / sd) ** 2))
        out["r_dem"] += d.size - t_pc - t_gcp
        out["n_dem"] += d.size
    return out


def test_the_groups_without_jacobians_are_their_definitions(step):
    got = variance_components(step.problem, step.observed_dem, step.state, step.sol, step.r,
                              step.used, step.on_dem, step.weighted, step.problem.sigmas.dem)
    want = _expected(step)
    # Every group has observations, the shifts' and the linear terms' too.
    assert min(want["n_dem"], want["n_lin"], want["n_shift"]) > 0 and want["omega_shift"] > 0
    for k, v in want.items():
        assert getattr(got, k) == pytest.approx(v, rel=1e-9, abs=1e-9), k
    # No surveyed points' group without Jacobians.
    assert (got.omega_srv, got.r_srv, got.n_srv) == (0.0, 0.0, 0)
    assert wmod.step_components(step, with_groups=False) == got


def test_the_surveyed_group_from_the_points_own_blocks_when_s_is_large(step, monkeypatch):
    """With the Jacobians but without the exact cofactors (a block too
    large for them): the image group's redundancy as without Jacobians, and
    the surveyed points' measurements a group of their own, their leverages
    w b' Q_pp b with each point's own block, summed here row by row."""
    from rpcblock.core.data.block import Role
    monkeypatch.setattr(wmod, "EXACT_COFACTORS_MAX", 0)
    p = step.problem
    got = variance_components(p, step.observed_dem, step.state, step.sol, step.r, step.used,
                              step.on_dem, step.weighted, p.sigmas.dem, step.B, None, step.A)
    want = _expected(step)
    for k, v in want.items():
        assert getattr(got, k) == pytest.approx(v, rel=1e-9, abs=1e-9), k
    sigma = p.obs_sigma()
    surveyed = (p.role[p.obs_point] != Role.TIE) & step.used
    lev = 0.0
    for m in np.nonzero(surveyed)[0]:
        Q = step.sol.Npp_inv[p.obs_point[m]]
        for row in range(2):
            b = step.B[m, row]
            lev += b @ Q @ b / sigma[m] ** 2
    n_srv = 2 * int(surveyed.sum())
    assert n_srv > 0 and got.n_srv == n_srv
    assert got.omega_srv == pytest.approx(float(np.sum((step.r[surveyed]
                                                        / sigma[surveyed, None]) ** 2)), rel=1e-12)
    assert got.r_srv == pytest.approx(n_srv - lev, rel=1e-9)


def test_the_dem_correction_adds_its_gcp_differences_to_the_dem_group(step):
    rng = np.random.default_rng(2)
    d = rng.normal(0, 4, 6)
    correction = (d, 0.7, 0.4)
    got = variance_components(step.problem, step.observed_dem, step.state, step.sol, step.r,
                              step.used, step.on_dem, step.weighted, step.problem.sigmas.dem,
                              correction=correction)
    want = _expected(step, correction)
    for k in ("omega_dem", "r_dem", "n_dem"):
        assert getattr(got, k) == pytest.approx(want[k], rel=1e-12), k
    plain = _expected(step)
    assert got.omega_dem - plain["omega_dem"] == pytest.approx(
        float(np.sum(d ** 2)) / step.problem.sigmas.dem ** 2, rel=1e-12)


def test_components_default_to_empty_groups():
    c = VarianceComponents(omega_img=1.0, r_img=2.0, omega_dem=3.0, r_dem=4.0, n_img=5, n_dem=6)
    for name in ("omega_lin", "r_lin", "omega_shift", "r_shift", "omega_srv", "r_srv"):
        assert getattr(c, name) == 0.0 and isinstance(getattr(c, name), float), name
    for name in ("n_lin", "n_shift", "n_srv"):
        assert getattr(c, name) == 0 and isinstance(getattr(c, name), int), name
    with pytest.raises(FrozenInstanceError):
        c.r_img = 0.0


def test_the_exact_cofactors_stop_at_their_limits(step, monkeypatch):
    sol = step.sol
    n, P = sol.S.shape[0], sol.Npp_inv.shape[0]
    assert wmod.EXACT_INVERSE_MAX == 1500 and wmod.EXACT_COFACTORS_MAX == 20_000_000
    monkeypatch.setattr(wmod, "EXACT_INVERSE_MAX", n)
    exact = wmod._exact_cofactors(sol)
    assert exact is not None
    Sinv, Qpp, T = exact
    S = sol.S.toarray() if hasattr(sol.S, "toarray") else np.asarray(sol.S)
    assert np.allclose(Sinv, np.linalg.inv(S), rtol=1e-8, atol=1e-12)
    monkeypatch.setattr(wmod, "EXACT_INVERSE_MAX", n - 1)
    assert wmod._exact_cofactors(sol) is None
    monkeypatch.setattr(wmod, "EXACT_INVERSE_MAX", 1500)
    monkeypatch.setattr(wmod, "EXACT_COFACTORS_MAX", n * P * 3)
    assert wmod._exact_cofactors(sol) is not None
    monkeypatch.setattr(wmod, "EXACT_COFACTORS_MAX", n * P * 3 - 1)
    assert wmod._exact_cofactors(sol) is None


def test_the_seeded_estimate_of_the_diagonal_is_unbiased_and_repeatable(step, monkeypatch):
    """Above EXACT_INVERSE_MAX: the mean of z * S^-1 z over 64 Rademacher
    probes. Its sum estimates the trace of S^-1 (here within 10 %: the
    reduced system is diagonally dominant), every run the same."""
    sol = step.sol
    n = sol.S.shape[0]
    S = sol.S.toarray() if hasattr(sol.S, "toarray") else np.asarray(sol.S)
    exact = np.diag(np.linalg.inv(S))
    assert np.allclose(wmod.bias_variances(sol), exact, rtol=1e-9)
    monkeypatch.setattr(wmod, "EXACT_INVERSE_MAX", n)
    assert np.allclose(wmod.bias_variances(sol), exact, rtol=1e-9)
    monkeypatch.setattr(wmod, "EXACT_INVERSE_MAX", n - 1)
    est = wmod.bias_variances(sol)
    assert est.shape == (n,)
    assert not np.allclose(est, exact, rtol=1e-6)
    assert np.sum(est) == pytest.approx(np.sum(exact), rel=0.1)
    assert np.array_equal(wmod.bias_variances(sol), est)
    assert wmod.DIAGONAL_PROBES == 64
