"""Planar block adjustment (the seed paper's first estimator).

Unknowns: the bias parameters of every image and the planimetric coordinates
of every point (tie and check points; GCPs too, held by their surveyed
coordinates as weighted observations). The height of a tie or check point is
not estimated: it is re-read from the DEM after every iteration, and the DEM
slope enters the linearisation (moving a point moves its height). GCP heights
are their surveyed heights. The iteration stops when the point corrections,
the bias corrections and the height changes are all below their thresholds.

A configuration of the least-squares kernel (``kernel.iterate``): every point
``PointModel.ON_DEM``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from .. import checks
from ..data.block import Problem, Role, State
from ..geometry.dem import Dem
from .convergence import max_intersection_angles
from .kernel import IterationSettings, PointModel, iterate
from .result import AdjustmentResult
from .start import FREE_NETWORK_NOTE, initial_state, vendor_reference

#: Degrees: tie and check points seen under larger intersection angles see
#: their heights; when most are, the block is not one for this method.
CONVERGENT_ANGLE = 10.0

__all__ = ["PlanarSettings", "planar_adjustment"]


@dataclass(frozen=True)
class PlanarSettings:
    """Settings of the planar adjustment: the iteration's alone (the method
    has no choices of its own); a class like every method's settings, so
    that each carries its ``iteration`` the same way.

    Attributes
    ----------
    iteration : IterationSettings
    """

    iteration: IterationSettings = IterationSettings()

    def __post_init__(self):
        checks.instance(self, "iteration", IterationSettings)


def planar_adjustment(problem: Problem, dem: Dem, settings: PlanarSettings = PlanarSettings(),
                      state: Optional[State] = None,
                      progress: Optional[Callable[[float], bool]] = None,
                      exclude: Optional[np.ndarray] = None) -> AdjustmentResult:
    """Planar block adjustment; see the module docstring.

    Parameters
    ----------
    problem : Problem
    dem : Dem
        Heights in metres above the WGS84 ellipsoid.
    state : State, optional
        Start values (default: :func:`start.initial_state`).
    progress : callable(fraction) -> bool, optional
        Returning True cancels (:class:`CancelledError`).
    exclude : ndarray of bool, shape (M,), optional
        Measurements left out (flagged blunders).
    """
    if state is None:
        state, _ = initial_state(problem, dem)
    models = np.full(problem.n_points, PointModel.ON_DEM)
    datum = vendor_reference(problem, dem, models, state, settings.iteration)
    notes = (FREE_NETWORK_NOTE,) if datum is not None else ()
    notes += _convergence_note(problem)
    return iterate(problem, dem, models, settings.iteration, state, "planar", progress, exclude,
                   warnings=notes, datum=datum)


def _convergence_note(problem: Problem):
    """A warning when most multi-image tie and check points are seen under
    intersection angles above CONVERGENT_ANGLE: their rays see heights that
    this method takes from the DEM as exact, and with many tie points the
    DEM's errors then pull the block off its GCPs (docs/limitations.md)."""
    seen = (problem.role != Role.CONTROL) & (problem.images_of_point() >= 2)
    if not seen.any():
        return ()
    angles = max_intersection_angles(problem)[seen]
    wide = int(np.sum(angles > CONVERGENT_ANGLE))
    if wide <= 0.5 * angles.size:
        return ()
    return (f"{wide} of {angles.size} tie and check points are seen under intersection angles "
            f"above {CONVERGENT_ANGLE:g} degrees (median {float(np.median(angles)):.1f}): the "
            "planar adjustment takes their heights from the DEM as exact, and the more tie "
            "points there are, the more the DEM's errors pull the block off its GCPs. The "
            "adaptive method (Geo-position with Method \"Adaptive\", METHOD 3 in scripts) "
            "weighs rays and DEM for such blocks.",)
