"""Variance components of the observation groups (image measurements, DEM
heights, priors of the linear bias terms, surveyed points' measurements) at
a least-squares solution: the weighted squares and redundancies from which
the adaptive method re-estimates its a-priori sigmas."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.block import Role
from .dem_correction import correction_terms
from .kernel import dem_observations, point_priors
from .normal import _block_diag, covariances


@dataclass(frozen=True)
class VarianceComponents:
    """Weighted squares and redundancies of the observation groups at a
    least-squares solution (Foerstner's variance component estimation).

    Attributes
    ----------
    omega_img, omega_dem, omega_lin, omega_srv, omega_shift : float
        Sum of squared normalised residuals of the image measurements used,
        of the DEM height observations, of the priors of the linear bias
        terms (E1, E2, F1, F2), of the priors of the shifts (e0, f0) and of
        the image measurements of surveyed
        points (GCPs and check points; a part of the first group, zero when
        not split off).
    r_img, r_dem, r_lin, r_srv, r_shift : float
        Their redundancies (sums of redundancy numbers). Each point's
        covariance is taken as the inverse of its own normal block (the
        camera part of its uncertainty left out: small where every image
        has many points); the bias covariances are the diagonal of the
        inverse reduced camera system (``prior_traces``).
    n_img, n_dem, n_lin, n_srv, n_shift : int
        Number of observations of each group.
    """

    omega_img: float
    r_img: float
    omega_dem: float
    r_dem: float
    n_img: int
    n_dem: int
    omega_lin: float = 0.0
    r_lin: float = 0.0
    n_lin: int = 0
    omega_shift: float = 0.0
    r_shift: float = 0.0
    n_shift: int = 0
    omega_srv: float = 0.0
    r_srv: float = 0.0
    n_srv: int = 0


def variance_components(problem, dem, state, sol, r, used, on_dem, weighted, sigma_dem, B=None,
                correction=None, A=None):
    """:class:`VarianceComponents` of a 3D solution ``sol`` at ``state``;
    with the point Jacobians ``B`` (M, 2, 3) and the bias Jacobians ``A``
    (M, 2, 6) the surveyed points' image measurements get a group of their
    own. ``correction`` (from
    ``dem_correction.correction_terms``) adds the GCP height differences to the DEM group
    and takes the correction's share of its redundancy.

    Redundancies are n - tr(Q N_g) per group g (Q the inverse normal
    matrix). Where the camera system and the points are small enough
    (``_exact_cofactors``) Q is exact; else each point's covariance is the
    inverse of its own normal block and the bias variances are the
    diagonal of S^-1 (``bias_variances``), the image group getting the
    remainder of the unknowns."""
    sigma = problem.obs_sigma()
    omega_img = float(np.sum((r[used] / sigma[used, None]) ** 2))
    surveyed = (problem.role[problem.obs_point] != Role.TIE) & used
    N_dem, _, v, g, ok = dem_observations(problem, dem, state, weighted, sigma_dem)
    omega_dem = float(np.sum((v[ok] / sigma_dem) ** 2))
    Nprior, _ = point_priors(problem, state, 3, weighted)
    Nprior = Nprior + N_dem
    Nprior[on_dem, 2, 2] += 1.0
    active = list(problem.bias_model.active)
    k = len(active)
    exact = _exact_cofactors(sol) if B is not None else None
    if exact is not None:
        Sinv, Qpp, T = exact
        q = np.diag(Sinv).copy()
    else:
        Qpp, q = sol.Npp_inv, bias_variances(sol)
    # A block whose points are all on the DEM or GCPs has east and north
    # unknowns only (kernel.point_layout): the normals' first two axes.
    dims = Qpp.shape[1]
    t_points = float(np.einsum("pij,pji->", Qpp, Nprior[:, :dims, :dims]))
    t_dem = float(np.einsum("pij,pji->", Qpp, N_dem[:, :dims, :dims]))
    sb = problem.sigmas.bias_vector()[active]
    wb = np.tile(1.0 / sb ** 2, problem.n_images)
    linear = np.tile(np.isin(active, (1, 2, 4, 5)), problem.n_images)
    t_bias = float(np.sum(wb * q))
    t_lin = float(np.sum((wb * q)[linear]))
    b = state.bias[:, active].ravel()
    omega_lin = float(np.sum((b ** 2 * wb)[linear]))
    n_lin = int(linear.sum())
    shift = ~linear
    t_shift = float(np.sum((wb * q)[shift]))
    omega_shift = float(np.sum((b ** 2 * wb)[shift]))
    n_shift = int(shift.sum())
    n_unknowns = sol.S.shape[0] + dims * problem.n_points
    n_img = 2 * int(used.sum())
    n_dem = int(ok.sum())
    r_img = n_img - (n_unknowns - t_points - t_bias)
    omega_srv = r_srv = 0.0
    n_srv = 0
    if B is not None:
        # The leverages of every measurement where the image group's
        # redundancy is taken from them; else only the surveyed points'
        # (a few hundred rows of a block's hundreds of thousands).
        rows = np.arange(problem.n_obs) if exact is not None else np.nonzero(surveyed)[0]
        pt, im = problem.obs_point[rows], problem.obs_image[rows]
        w = 1.0 / sigma[rows] ** 2
        lev = np.zeros(problem.n_obs)
        part = np.zeros(rows.size)
        Q_obs = Qpp[pt]
        if exact is not None:
            S_jj = Sinv.reshape(problem.n_images, k, problem.n_images, k)[im, :, im, :]
            T_pj = T.reshape(problem.n_points, 3, problem.n_images, k)[pt, :, im, :]
        for row in range(2):
            b_r = B[rows, row]
            part += w * np.einsum("mi,mij,mj->m", b_r, Q_obs, b_r)
            if exact is not None:
                # Partials of this row by the active bias parameters.
                a_r = A[rows, row][:, active]
                part += w * (np.einsum("mi,mij,mj->m", a_r, S_jj, a_r)
                             - 2.0 * np.einsum("mi,mij,mj->m", b_r, T_pj, a_r))
        lev[rows] = part
        if exact is not None:
            r_img = n_img - float(np.sum(lev[used]))
        if surveyed.any():
            n_srv = 2 * int(surveyed.sum())
            omega_srv = float(np.sum((r[surveyed] / sigma[surveyed, None]) ** 2))
            r_srv = n_srv - float(np.sum(lev[surveyed]))
    r_dem = n_dem - t_dem
    if correction is not None:
        d, t_pc, t_gcp = correction
        omega_dem += float(np.sum((d / sigma_dem) ** 2))
        r_dem += d.size - t_pc - t_gcp
        n_dem += d.size
    return VarianceComponents(omega_img=omega_img, r_img=r_img,
                              omega_dem=omega_dem, r_dem=r_dem, n_img=n_img, n_dem=n_dem,
                              omega_lin=omega_lin, r_lin=n_lin - t_lin, n_lin=n_lin,
                              omega_shift=omega_shift, r_shift=n_shift - t_shift,
                              n_shift=n_shift,
                              omega_srv=omega_srv, r_srv=r_srv, n_srv=n_srv)


#: Largest product (camera unknowns) x (point unknowns) for which the
#: redundancies use the exact inverse normal matrix (a dense camera-point
#: block of that many values, 160 MB at the limit).
EXACT_COFACTORS_MAX = 20_000_000


def _exact_cofactors(sol):
    """Exact cofactor blocks of a 3D solution, or None when too large:
    S^-1 (n, n), the point blocks Q_pp (P, 3, 3) and T = G S^-1 (3P, n),
    with G = Npp^-1 Npe, so that the camera-point cofactors are -T^T."""
    n = sol.S.shape[0]
    P, d, _ = sol.Npp_inv.shape
    if d != 3 or n > EXACT_INVERSE_MAX or n * P * d > EXACT_COFACTORS_MAX:
        return None
    Sinv, Qpp = covariances(sol, 1.0)
    G = (_block_diag(sol.Npp_inv) @ sol.Nep.T).tocsr()
    T = np.asarray(G @ Sinv)
    return Sinv, Qpp, T


#: Reduced camera systems up to this size get the exact diagonal of their
#: inverse; larger ones a stochastic estimate.
EXACT_INVERSE_MAX = 1500


#: Probes of the stochastic estimate (seeded: the same figures every run).
DIAGONAL_PROBES = 64


def bias_variances(sol) -> np.ndarray:
    """Diagonal of the inverse reduced camera system S^-1 (cofactors of the
    bias parameters, pixels^2 per unit weight), shape (I*k,).

    Exact (one solve per unknown) up to EXACT_INVERSE_MAX unknowns; above,
    the unbiased estimate mean(z * S^-1 z) over DIAGONAL_PROBES seeded
    Rademacher vectors z (one solve per probe). Only its weighted sums over many
    parameters are used (the redundancies), where the estimate's scatter
    averages out."""
    n = sol.S.shape[0]
    if n <= EXACT_INVERSE_MAX:
        return np.diag(sol.lu.solve(np.eye(n))).copy()
    rng = np.random.default_rng(0)
    Z = rng.choice([-1.0, 1.0], size=(n, DIAGONAL_PROBES))
    return np.mean(Z * sol.lu.solve(Z), axis=1)


def step_components(step, with_groups: bool) -> "VarianceComponents":
    """The :class:`VarianceComponents` of a kernel step (``kernel.Step``):
    with the surveyed points' group and the DEM correction's share when
    ``with_groups`` (between steps), without them at the solution."""
    if not with_groups:
        return variance_components(step.problem, step.observed_dem, step.state, step.sol, step.r,
                                   step.used, step.on_dem, step.weighted, step.problem.sigmas.dem)
    return variance_components(
        step.problem, step.observed_dem, step.state, step.sol, step.r, step.used, step.on_dem,
        step.weighted, step.problem.sigmas.dem, step.B,
        correction_terms(step.problem, step.dem, step.state, step.global_terms, step.weighted,
                         step.sol), step.A)
