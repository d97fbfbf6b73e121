"""Conventional 3D bundle adjustment (least squares, Gauss-Newton, sparse).

Unknowns: the bias parameters of every image and the 3D coordinates of every
point; GCP coordinates and the bias priors enter as weighted observations. No
DEM is used except for the start values. This is the right method for
well-converging blocks (forward + nadir + backward views). On weak-convergence
blocks heights are unobservable: before solving, the geometry of every point is
checked (its largest intersection angle and the condition of its 3 x 3 normal
block) and the run stops with a message naming the remedy instead of
returning nonsense.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, List, Optional

import numpy as np

from . import detmath as dm
from .angles import lines_of_sight
from .block import Problem, Role, State, apply_point_step, linearise
from .dem import Dem
from .errors import CancelledError, ConvergenceError, RpcBlockError
from .normal import _accumulate, _outer_sum
from .planar import AdjustmentResult, _finish, initial_state, robust_step


class IllConditionedError(RpcBlockError):
    """The block's geometry does not determine 3D points (weak convergence)."""


@dataclass(frozen=True)
class BundleSettings:
    """Settings of the 3D bundle adjustment.

    Attributes
    ----------
    max_iterations : int
    tol_point : float
        Largest point correction (metres) for convergence.
    tol_bias : float
        Largest bias correction (pixels).
    min_angle : float
        Smallest acceptable largest intersection angle of a tie or check
        point (degrees).
    max_condition : float
        Largest acceptable condition number of a point's 3 x 3 normal block
        (image measurements only, in metres).
    huber_k : float or None
    precision : bool
    """

    max_iterations: int = 30
    tol_point: float = 1e-3
    tol_bias: float = 1e-4
    min_angle: float = 5.0
    max_condition: float = 1e5
    huber_k: Optional[float] = 3.0
    precision: bool = True


@dataclass(frozen=True)
class Geometry:
    """Per-point geometry: largest intersection angle (degrees) between the
    point's lines of sight and the condition number of its 3 x 3 normal block."""

    max_angle: np.ndarray
    condition: np.ndarray


def point_geometry(problem: Problem, state: State) -> Geometry:
    """Intersection angles and normal-block conditions of every point."""
    P = problem.n_points
    d = np.full((problem.n_obs, 3), np.nan)
    for j, rpc in enumerate(problem.rpcs):
        sel = np.nonzero(problem.obs_image == j)[0]
        d[sel] = lines_of_sight(rpc, problem.sample[sel], problem.line[sel])
    # The largest pairwise angle, vectorised over points: take each point's
    # ray farthest from its mean direction, then the largest angle to it (exact
    # for two rays, at least half the largest pairwise angle otherwise).
    mean = np.zeros((P, 3))
    for c in range(3):
        mean[:, c] = np.bincount(problem.obs_point, weights=np.nan_to_num(d[:, c]), minlength=P)
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-300)
    cos_to_mean = np.clip(np.sum(d * mean[problem.obs_point], axis=1), -1, 1)
    cos_to_mean = np.where(np.isfinite(cos_to_mean), cos_to_mean, 2.0)
    order = np.lexsort((cos_to_mean, problem.obs_point))
    first = np.searchsorted(problem.obs_point[order], np.arange(P))
    far = order[np.minimum(first, order.size - 1)]
    cos_far = np.clip(np.sum(d * d[far[problem.obs_point]], axis=1), -1, 1)
    ang = np.degrees(dm.arccos(cos_far))
    max_angle = np.zeros(P)
    np.maximum.at(max_angle, problem.obs_point, np.where(np.isfinite(ang), ang, 0.0))
    lin = linearise(problem, state)
    w = np.repeat((1.0 / problem.obs_sigma() ** 2)[:, None], 2, axis=1)
    Npp = _accumulate(problem.obs_point, _outer_sum(lin.B, w, lin.B), P)
    ev = np.linalg.eigvalsh(Npp)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(ev[:, 0] > 0, ev[:, 2] / ev[:, 0], np.inf)
    return Geometry(max_angle=max_angle, condition=cond)


def bundle_adjustment(problem: Problem, dem: Dem, settings: BundleSettings = BundleSettings(),
                      state: Optional[State] = None,
                      progress: Optional[Callable[[float], bool]] = None,
                      exclude: Optional[np.ndarray] = None) -> AdjustmentResult:
    """3D least-squares bundle adjustment; see the module docstring.

    ``exclude`` (bool, shape (M,)) leaves measurements out (removed blunders).

    Raises
    ------
    IllConditionedError
        When tie or check points are seen under too small intersection angles
        or their normal blocks are ill-conditioned; the message gives the
        figures and the remedy (the planar or planar + L1 method).
    """
    t0 = time.perf_counter()
    if state is None:
        state, _ = initial_state(problem, dem)
    state = state.copy()
    geo = point_geometry(problem, state)
    free = problem.role != Role.CONTROL
    weak = free & ((geo.max_angle < settings.min_angle) | (geo.condition > settings.max_condition))
    if weak.any():
        n = int(weak.sum())
        worst = float(np.min(geo.max_angle[free])) if free.any() else 0.0
        median = float(np.median(geo.max_angle[free])) if free.any() else 0.0
        cond = float(np.max(geo.condition[free])) if free.any() else 0.0
        raise IllConditionedError(
            f"Weak convergence geometry: {n} of {int(free.sum())} tie/check points are seen under "
            f"intersection angles below {settings.min_angle:g} degrees (smallest {worst:.4f}, "
            f"median {median:.4f} degrees; largest point condition number {cond:.3g}). Their "
            "heights are not observable and a 3D bundle adjustment would return nonsense. Use the "
            "planar or planar + L1 method (METHOD 0 or 1), which take heights from the DEM.")
    active = list(problem.bias_model.active)
    sigma = problem.obs_sigma()
    history: List[dict] = []
    converged = False
    reason = "iteration limit reached"
    sol = None
    last_out = None
    t_it = time.perf_counter()
    for it in range(1, settings.max_iterations + 1):
        frac = (it - 1) / settings.max_iterations
        stop = (lambda: bool(progress(frac))) if progress is not None else None
        lin = linearise(problem, state)
        if stop is not None and stop():
            raise CancelledError("Bundle adjustment cancelled.")
        sol, last_out = robust_step(problem, state, lin, lin.A[:, :, active], lin.B, sigma,
                                    settings.huber_k, it, last_out, exclude, stop, min_inside=2)
        if not (np.all(np.isfinite(sol.d_point)) and np.all(np.isfinite(sol.d_bias))):
            raise ConvergenceError("The bundle adjustment became singular; the block geometry "
                                   "does not determine every point. Use the planar method.")
        state.bias[:, active] += sol.d_bias
        apply_point_step(state, sol.d_point[:, 0], sol.d_point[:, 1], sol.d_point[:, 2])
        step = float(np.max(np.linalg.norm(sol.d_point, axis=1)))
        bias_step = float(np.max(np.abs(sol.d_bias))) if sol.d_bias.size else 0.0
        rms = float(np.sqrt(np.mean(lin.r ** 2)))
        history.append({"iteration": it, "rms_px": rms, "max_point_step_m": step,
                        "max_bias_step_px": bias_step})
        if progress is not None and progress(it / settings.max_iterations):
            raise CancelledError("Bundle adjustment cancelled.")
        if step < settings.tol_point and bias_step < settings.tol_bias:
            converged = True
            reason = (f"converged: point corrections < {settings.tol_point} m, bias corrections "
                      f"< {settings.tol_bias} px")
            break
        if it > 5 and rms > 10 * history[0]["rms_px"]:
            reason = "diverging: the residuals grow"
            break
    timings = {"initial_values_s": t_it - t0, "iterations_s": time.perf_counter() - t_it}
    timings["per_iteration_s"] = timings["iterations_s"] / max(len(history), 1)
    return _finish("bundle", problem, dem, state, sol, history, converged, reason, [], timings,
                   settings.precision, dims=3)
