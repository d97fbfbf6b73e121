"""The bias model of a block chosen by the data: the candidate whose
leave-one-out prediction of the GCPs is best.

Each candidate (shift; shift + drift; affine, up to the model given) is
fitted once per fold with the fold's GCPs turned into check points, and
scored by the RMS of their 3D errors to their surveyed coordinates: the
error a GCP would have had, had it not been one. A model whose extra terms
only pass through the GCPs (four GCPs on one image with an affine model, a
cluster of GCPs in a corner of the block) predicts them badly and loses; one
whose terms the GCPs support wins, where its gain exceeds the standard
error of the paired differences of the GCPs' left-out errors (else the
simpler model stays). (The left-out residuals from leverages,
e / (1 - h), were tried first: they miss that a left-out point takes its
height from the DEM, and favoured the affine model where it extrapolates.)

Coordinates east, north, up in metres.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Dict, Optional

import numpy as np

from ..data.block import BiasModel, Problem, Role, State
from ..errors import CancelledError
from ..geometry.dem import Dem
from ..geometry.geodesy import metres_per_degree
from .kernel import HUBER_K, IterationSettings, PointModel, iterate
from .result import AdjustmentResult

#: Candidates, simplest first.
CANDIDATES = (BiasModel.SHIFT, BiasModel.SHIFT_DRIFT, BiasModel.AFFINE)
#: GCPs needed to choose by leave-one-out: with one or two the linear terms
#: of the block are not fixed by control at all, and the shift is taken.
MIN_GCPS = 3
#: Largest reduced camera system (images x 6 unknowns) for which the
#: candidates are fitted: above it the model as given is kept, with the
#: variance component of its linear terms (the folds' fits would cost
#: several times the adjustment; figures in docs/benchmarks.md).
MAX_CAMERA_UNKNOWNS = 600
#: At most this many folds: with more GCPs, fold k leaves out every
#: MAX_FOLDS-th GCP from the k-th on.
MAX_FOLDS = 5

NAMES = {BiasModel.SHIFT: "shift", BiasModel.SHIFT_DRIFT: "shift + drift",
         BiasModel.AFFINE: "affine"}


@dataclass(frozen=True)
class BiasChoice:
    """The chosen model and why.

    Attributes
    ----------
    model : BiasModel
    reason : str
        In words, for the log and the report.
    scores : dict
        Leave-one-out RMS of the GCPs (metres, 3D) per candidate's name,
        where they were fitted.
    """

    model: BiasModel
    reason: str
    scores: Dict[str, float]


#: The candidates' fits converge to this multiple of the default thresholds,
#: in at most QUICK_MAX_ITERATIONS: enough to compare their GCP errors.
QUICK_TOLERANCE = 10.0
QUICK_MAX_ITERATIONS = 10
#: Iterations of a fold's fit (see ``quick_fit``).
FOLD_ITERATIONS = 2


def quick_fit(dem: Dem, state: State, exclude: Optional[np.ndarray] = None,
              max_iterations: int = QUICK_MAX_ITERATIONS) -> Callable[..., AdjustmentResult]:
    """The fit the candidates are compared with, ``fit(problem, start=None)``:
    every point 3D with its DEM height (metres above the ellipsoid) observed
    at the problem's sigma, Huber weights, from ``start`` (default
    ``state``), ``exclude`` (M,) left out, loosely converged and without
    precision."""
    base = IterationSettings()
    ls = IterationSettings(max_iterations=min(max_iterations, QUICK_MAX_ITERATIONS),
                           tol_plane=base.tol_plane * QUICK_TOLERANCE,
                           tol_height=base.tol_height * QUICK_TOLERANCE,
                           tol_bias=base.tol_bias * QUICK_TOLERANCE, huber_k=HUBER_K,
                           precision=False)

    def fit(problem: Problem, start: Optional[State] = None) -> AdjustmentResult:
        models = np.full(problem.n_points, PointModel.DEM_WEIGHTED)
        # A fold starts from the fit with every GCP, one GCP's pull away:
        # FOLD_ITERATIONS Gauss-Newton steps bring its left-out GCPs to their
        # intersections within centimetres, against leave-one-out errors of
        # decimetres to metres.
        it = ls if start is None else replace(ls, max_iterations=min(
            ls.max_iterations, FOLD_ITERATIONS))
        return iterate(problem, dem, models, it, state if start is None else start,
                       "bias choice", None, exclude)
    return fit


def loo_rms(problem: Problem, fit: Callable[..., AdjustmentResult],
            stop: Optional[Callable[[], None]] = None) -> float:
    """Leave-one-out RMS (metres, 3D) of the GCPs of ``problem`` under
    ``fit(problem, start)``, over at most MAX_FOLDS folds, each started from
    the fit with every GCP (it differs from it by one GCP's pull).
    ``stop()`` is called before every fit (it raises to cancel)."""
    return float(np.sqrt(np.mean(loo_errors(problem, fit, stop))))


def loo_errors(problem: Problem, fit: Callable[..., AdjustmentResult],
               stop: Optional[Callable[[], None]] = None) -> np.ndarray:
    """Each GCP's squared 3D error (square metres) when left out, as in
    :func:`loo_rms`, in the order of the GCPs in ``problem``."""
    ctl = np.nonzero(problem.role == Role.CONTROL)[0]
    folds = min(ctl.size, MAX_FOLDS)
    sq = np.zeros(ctl.size)
    if stop is not None:
        stop()
    whole = fit(problem).state
    for k in range(folds):
        if stop is not None:
            stop()
        out = ctl[k::folds]
        role = problem.role.copy()
        role[out] = Role.CHECK
        s = fit(replace(problem, role=role), whole).state
        mx, my = metres_per_degree(s.lat[out])
        sq[k::folds] = (((problem.survey[out, 0] - s.lon[out]) * mx) ** 2
                        + ((problem.survey[out, 1] - s.lat[out]) * my) ** 2
                        + (problem.survey[out, 2] - s.h[out]) ** 2)
    return sq


def choose_bias_model(problem: Problem, fit: Callable[..., AdjustmentResult],
                      progress: Optional[Callable[[float], bool]] = None) -> BiasChoice:
    """The bias model for ``problem`` among the candidates no richer than
    ``problem.bias_model``; ``fit(problem, start=None)`` adjusts a problem
    (only its state is used). ``progress(0.0)`` is polled before every fit;
    True cancels (:class:`CancelledError`)."""
    given = problem.bias_model
    cands = [m for m in CANDIDATES if set(m.active) <= set(given.active)]
    n_gcp = int(np.sum(problem.role == Role.CONTROL))
    if len(cands) == 1:
        return BiasChoice(given, f"{NAMES[given]} (as given)", {})
    if n_gcp == 0:
        return BiasChoice(given, f"{NAMES[given]}: a free network, no GCP to choose by", {})
    if n_gcp < MIN_GCPS:
        return BiasChoice(BiasModel.SHIFT, f"shift: {n_gcp} GCP(s) cannot fix the linear "
                          "terms", {})
    if problem.n_images * 6 > MAX_CAMERA_UNKNOWNS:
        return BiasChoice(given, f"{NAMES[given]}: the block is too large to fit every "
                          f"candidate ({problem.n_images} images, {problem.n_images * 6} camera "
                          f"unknowns; at most {MAX_CAMERA_UNKNOWNS})", {})
    scores: Dict[str, float] = {}
    best: Optional[BiasModel] = None
    def stop():
        if progress is not None and progress(0.0):
            raise CancelledError("Cancelled while choosing the bias model.")
    sq_best = None
    for m in cands:
        sq = loo_errors(replace(problem, bias_model=m), fit, stop)
        scores[NAMES[m]] = float(np.sqrt(np.mean(sq)))
        # A richer model is taken only where it predicts the left-out GCPs
        # better by more than the standard error of the difference: with a
        # few GCPs a smaller score is as often the folds' noise as the
        # model's gain, and the richer model extrapolates.
        if best is None or _clearly_better(sq, sq_best):
            best, sq_best = m, sq
    listed = ", ".join(f"{k} {v:.2f} m" for k, v in scores.items())
    folds = f", left out in {MAX_FOLDS} folds" if n_gcp > MAX_FOLDS else ""
    return BiasChoice(best, f"{NAMES[best]}: the leave-one-out errors of the {n_gcp} GCPs "
                      f"({listed}{folds}; a richer model only where smaller by more than one "
                      "standard error)", scores)


def _clearly_better(sq: np.ndarray, sq_best: np.ndarray) -> bool:
    """Whether the left-out squared errors ``sq`` (square metres, one per
    GCP) are smaller on average than ``sq_best`` (the same GCPs) by more
    than one standard error of their paired differences."""
    diff = sq - sq_best
    if diff.size < 2:
        return False
    return float(np.mean(diff)) < -float(np.std(diff, ddof=1)) / np.sqrt(diff.size)
