"""What an adjustment returns: an immutable result with a status code, the
state, residuals (pixels), precision and flags."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace
from typing import Any, Optional, Tuple

import numpy as np

from ..data.block import Problem, Role, Sigmas, State


class Status(enum.IntEnum):
    """Why an adjustment stopped."""

    CONVERGED = 0
    ITERATION_LIMIT = 1
    DIVERGED = 2
    STOPPED = 3        #: a stage could not go on (e.g. an unsolved linear program)


@dataclass(frozen=True, eq=False)
class AdjustmentResult:
    """Outcome of an adjustment (immutable: later stages return new ones).

    Attributes
    ----------
    method : str
    state : State
        Final estimate (bias parameters normalised, see block.py).
    status : Status
    iterations : int
    reason : str
        Why the iteration stopped, in words.
    history : tuple of dict
        Per iteration: rms_px, max_point_step_m, max_dh_m, max_bias_step_px.
    residuals : ndarray, shape (M, 2)
        Pixels (observed minus adjusted).
    sigma0 : float
        A-posteriori standard deviation of unit weight.
    bias_sigma : ndarray, shape (I, 6) or None
        Standard deviations of the normalised bias parameters (pixels).
    point_sigma : ndarray, shape (P, 3) or None
        Standard deviations east, north, up (metres).
    flagged : ndarray of bool, shape (M,)
        Measurements flagged as blunders (standardised residual above
        FLAG_K) or left out.
    std_residual : ndarray, shape (M,)
        Largest standardised residual of each measurement.
    warnings : tuple of str
    timings : dict
    ambiguous : ndarray of bool, shape (M,) or None
        Flagged measurements of tie points that blunder removal left without
        redundancy and removed whole: which of them is wrong cannot be told.
    dem_share : ndarray, shape (P,) or None
        Share of each point's height that comes from the DEM: 1 for heights
        read from the DEM, 0 for heights from the rays or the survey, the
        influence of the DEM observation (1 minus its redundancy number)
        for DEM-weighted points, and that of the height prior (their DEM
        height) for reference GCPs that are not.
    sigma_px : float or None
        Estimated sigma of the tie-point image measurements (pixels), when
        variance components were estimated.
    sigma_dem : float or None
        Estimated sigma of the DEM heights (metres), likewise.
    dem_correction : dem_correction.DemCorrection or None
        The block's DEM correction, where the method estimated one.
    components : weights.VarianceComponents or None
        At the solution, for the DEM-weighted parametrisation.
    sigmas : Sigmas or None
        The a-priori sigmas in force at the end, when they were estimated.
    bias_choice : bias_choice.BiasChoice or None
        The bias model the method chose from the data, and why.
    """

    method: str
    state: State
    status: Status
    iterations: int
    reason: str
    history: Tuple[dict, ...]
    residuals: np.ndarray
    sigma0: float
    bias_sigma: Optional[np.ndarray]
    point_sigma: Optional[np.ndarray]
    flagged: np.ndarray
    std_residual: np.ndarray
    warnings: Tuple[str, ...] = ()
    timings: dict = field(default_factory=dict)
    ambiguous: Optional[np.ndarray] = None
    dem_share: Optional[np.ndarray] = None
    sigma_px: Optional[float] = None
    sigma_dem: Optional[float] = None
    dem_correction: Optional[Any] = None
    components: Optional[Any] = None
    sigmas: Optional[Sigmas] = None
    bias_choice: Optional[Any] = None

    @property
    def converged(self) -> bool:
        return self.status == Status.CONVERGED

    def unresolved(self) -> np.ndarray:
        """``ambiguous``, all False when blunder removal did not run."""
        if self.ambiguous is None:
            return np.zeros(self.flagged.shape, dtype=bool)
        return self.ambiguous

    def named(self) -> np.ndarray:
        """Measurements named as possible blunders (flagged, not unresolved)."""
        return self.flagged & ~self.unresolved()

    def with_warnings(self, first=(), last=()) -> "AdjustmentResult":
        """The same result with warnings put before and after its own."""
        return replace(self, warnings=tuple(first) + tuple(self.warnings) + tuple(last))


def height_source(problem: Problem, result: AdjustmentResult) -> np.ndarray:
    """Where each point's height came from, shape (P,) of str: "survey"
    (surveyed GCPs), "dem" (at least half of it from the DEM; a reference
    GCP's own height is the DEM's) or "rays"."""
    share = result.dem_share if result.dem_share is not None else np.ones(problem.n_points)
    out = np.where(share >= 0.5, "dem", "rays").astype(object)
    out[(problem.role == Role.CONTROL) & ~problem.is_reference()] = "survey"
    return out
