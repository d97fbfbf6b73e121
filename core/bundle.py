"""Conventional 3D bundle adjustment (least squares, Gauss-Newton, sparse).

Unknowns: the bias parameters of every image and the 3D coordinates of every
point; GCP coordinates and the bias priors enter as weighted observations.
This is the right method for well-converging blocks (forward + nadir +
backward views). Before solving, the geometry of every point is checked (its
largest intersection angle and the condition of its 3 x 3 normal block).
Points the rays cannot intersect (weak convergence, a single image) are
placed on the DEM, as in the planar adjustment, and the others are
intersected: a mixed block (a stereo pair beside same-camera scenes) is
adjusted in one run. Only when too few points can be intersected to fix the
images (``MIN_INTERSECTED``) does the run stop and name the remedy.

A configuration of the least-squares kernel (``lsq.iterate``): intersected
points ``PointModel.FREE``, the others ``PointModel.ON_DEM``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from . import detmath as dm
from .angles import lines_of_sight
from .block import Problem, Role, State, linearise
from .dem import Dem
from .errors import RpcBlockError
from .lsq import (FREE_NETWORK_NOTE, HUBER_K, AdjustmentResult, LsqSettings, PointModel,
                  initial_state, iterate, vendor_reference)
from .normal import _accumulate, _outer_sum

#: Smallest share of the tie and check points that must be intersected by
#: their rays: below it the images are fixed by points on the DEM, which is
#: the adaptive method's job, not a bundle adjustment's.
MIN_INTERSECTED = 0.10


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
        (image measurements only, point corrections east, north, up in
        metres).
    huber_k : float or None
    datum : bool
        Hold a free network in the vendor's datum (``LsqSettings.datum``).
    precision : bool
    """

    max_iterations: int = 30
    tol_point: float = 1e-3
    tol_bias: float = 1e-4
    min_angle: float = 5.0
    max_condition: float = 1e5
    huber_k: Optional[float] = HUBER_K
    precision: bool = True
    datum: bool = True


@dataclass(frozen=True)
class Geometry:
    """Per-point geometry: largest intersection angle (degrees) between the
    point's lines of sight and the condition number of its 3 x 3 normal block."""

    max_angle: np.ndarray
    condition: np.ndarray


def point_geometry(problem: Problem, state: State) -> Geometry:
    """Intersection angles and normal-block conditions of every point."""
    P = problem.n_points
    max_angle = max_intersection_angles(problem)
    # Unweighted: the measurements of a point share one a-priori sigma (by
    # its role), and a condition number does not change with a common scale.
    lin = linearise(problem, state)
    Npp = _accumulate(problem.obs_point, _outer_sum(lin.B, np.ones((problem.n_obs, 2)), lin.B), P)
    ev = np.linalg.eigvalsh(Npp)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(ev[:, 0] > 0, ev[:, 2] / ev[:, 0], np.inf)
    return Geometry(max_angle=max_angle, condition=cond)


def max_intersection_angles(problem: Problem) -> np.ndarray:
    """The largest intersection angle (degrees) between the lines of sight of
    every point's measurements, shape (P,); 0 for a point in one image."""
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
    return max_angle


def bundle_adjustment(problem: Problem, dem: Dem, settings: BundleSettings = BundleSettings(),
                      state: Optional[State] = None,
                      progress: Optional[Callable[[float], bool]] = None,
                      exclude: Optional[np.ndarray] = None) -> AdjustmentResult:
    """3D least-squares bundle adjustment; see the module docstring.

    ``exclude`` (bool, shape (M,)) leaves measurements out (removed blunders).

    Raises
    ------
    IllConditionedError
        When fewer than MIN_INTERSECTED of the tie and check points are seen
        under the smallest acceptable intersection angle with a
        well-conditioned normal block; the message gives the figures and the
        remedy (the adaptive method).
    """
    if state is None:
        state, _ = initial_state(problem, dem)
    geo = point_geometry(problem, state)
    free = problem.role != Role.CONTROL
    weak = free & ((geo.max_angle < settings.min_angle) | (geo.condition > settings.max_condition))
    n_free, n_weak = int(free.sum()), int(weak.sum())
    warnings = []
    if n_weak:
        worst = float(np.min(geo.max_angle[free]))
        median = float(np.median(geo.max_angle[free]))
        if n_free - n_weak < MIN_INTERSECTED * n_free:
            raise IllConditionedError(
                f"Weak convergence geometry: {n_weak} of {n_free} tie/check points are seen "
                f"under intersection angles below {settings.min_angle:g} degrees (smallest "
                f"{worst:.4f}, median {median:.4f} degrees) or with an ill-conditioned normal "
                f"block; fewer than {MIN_INTERSECTED:.0%} can be intersected, too few to fix the "
                "images. Their heights are not observable: use the adaptive method (Geo-position "
                "with Method \"Adaptive\", METHOD 3 in scripts: 3D points with DEM heights as "
                "observations), or the planar adjustment, which takes heights from the DEM.")
        ids = problem.point_ids[weak]
        warnings.append(
            f"{n_weak} of {n_free} tie/check points are seen under intersection angles below "
            f"{settings.min_angle:g} degrees or by one image (e.g. {', '.join(ids[:5].tolist())}"
            f"{' ...' if ids.size > 5 else ''}); they are placed on the DEM, the other "
            f"{n_free - n_weak} are intersected.")
    models = np.where(weak, PointModel.ON_DEM, PointModel.FREE)
    lsq = LsqSettings(max_iterations=settings.max_iterations, tol_plane=settings.tol_point,
                      tol_height=settings.tol_point, tol_bias=settings.tol_bias,
                      huber_k=settings.huber_k, precision=settings.precision,
                      datum=settings.datum)
    datum = vendor_reference(problem, dem, models, state, lsq)
    if datum is not None:
        warnings.append(FREE_NETWORK_NOTE)
    return iterate(problem, dem, models, lsq, state, "bundle", progress, exclude,
                   warnings=warnings, datum=datum)
