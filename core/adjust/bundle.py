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

A configuration of the least-squares kernel (``kernel.iterate``): intersected
points ``PointModel.FREE``, the others ``PointModel.ON_DEM``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from .. import checks
from ..data.block import Problem, Role, State
from ..errors import RpcBlockError
from ..geometry.dem import Dem
from .convergence import Geometry, point_geometry
from .kernel import IterationSettings, PointModel, iterate
from .result import AdjustmentResult
from .start import FREE_NETWORK_NOTE, initial_state, vendor_reference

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
    iteration : IterationSettings
        The kernel's iteration as it is (``tol_height`` bounds the up
        corrections of the intersected points and the height changes of the
        points on the DEM).
    min_angle : float
        Smallest acceptable largest intersection angle of a tie or check
        point (degrees).
    max_condition : float
        Largest acceptable condition number of a point's 3 x 3 normal block
        (image measurements only, point corrections east, north, up in
        metres); infinity accepts every point the angle does.
    """

    iteration: IterationSettings = IterationSettings()
    min_angle: float = 5.0
    max_condition: float = 1e5

    def __post_init__(self):
        checks.instance(self, "iteration", IterationSettings)
        checks.non_negative_number(self, "min_angle")
        checks.positive_number(self, "max_condition", finite=False)


def weak_points(problem: Problem, geo: Geometry,
                settings: BundleSettings = BundleSettings()) -> np.ndarray:
    """(P,) True for the tie and check points whose rays do not intersect
    them: largest intersection angle below ``settings.min_angle`` or a normal
    block worse conditioned than ``settings.max_condition``
    (:func:`convergence.point_geometry`)."""
    free = problem.role != Role.CONTROL
    return free & ((geo.max_angle < settings.min_angle) | (geo.condition > settings.max_condition))


def intersection_models(weak: np.ndarray) -> np.ndarray:
    """The bundle's point models: intersected by their rays, or on the DEM
    where ``weak`` (:func:`weak_points`)."""
    return np.where(weak, PointModel.ON_DEM, PointModel.FREE)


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
    weak = weak_points(problem, geo, settings)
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
    models = intersection_models(weak)
    datum = vendor_reference(problem, dem, models, state, settings.iteration)
    if datum is not None:
        warnings.append(FREE_NETWORK_NOTE)
    return iterate(problem, dem, models, settings.iteration, state, "bundle", progress, exclude,
                   warnings=warnings, datum=datum)
