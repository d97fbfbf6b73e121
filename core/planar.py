"""Planar block adjustment (the seed paper's first estimator).

Unknowns: the bias parameters of every image and the planimetric coordinates
of every point (tie and check points; GCPs too, held by their surveyed
coordinates as weighted observations). The height of a tie or check point is
not estimated: it is re-read from the DEM after every iteration, and the DEM
slope enters the linearisation (moving a point moves its height). GCP heights
are their surveyed heights. The iteration stops when the point corrections,
the bias corrections and the height changes are all below their thresholds.

A configuration of the least-squares kernel (``lsq.iterate``): every point
``PointModel.ON_DEM``.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from .block import Problem, State
from .dem import Dem
from .lsq import (FREE_NETWORK_NOTE, AdjustmentResult, LsqSettings, PointModel, free_network,
                  initial_state, iterate, vendor_reference)

#: The planar adjustment's settings are the kernel's.
PlanarSettings = LsqSettings

__all__ = ["PlanarSettings", "planar_adjustment", "initial_state"]


def planar_adjustment(problem: Problem, dem: Dem, settings: LsqSettings = LsqSettings(),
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
        Start values (default: :func:`lsq.initial_state`).
    progress : callable(fraction) -> bool, optional
        Returning True cancels (:class:`CancelledError`).
    exclude : ndarray of bool, shape (M,), optional
        Measurements left out (flagged blunders).
    """
    if state is None:
        state, _ = initial_state(problem, dem)
    models = np.full(problem.n_points, PointModel.ON_DEM)
    datum = vendor_reference(problem, dem, models, state, settings)
    notes = (FREE_NETWORK_NOTE,) if datum is not None else ()
    return iterate(problem, dem, models, settings, state, "planar", progress, exclude,
                   warnings=notes, datum=datum)
