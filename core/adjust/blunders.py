"""Blunder removal by iterative data snooping.

After an adjustment, measurements whose standardised residual exceeds the
threshold are suspects. A blunder spreads into the other measurements of its
point, so each round removes only the worst suspect of every point and
adjusts again, until no suspect is left (or the round limit is reached).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from ..data.block import Problem, Role
from .kernel import FLAG_K


def remove_blunders(problem: Problem, adjust: Callable, threshold: float = FLAG_K,
                    max_rounds: int = 10):
    """Adjust, remove the worst suspect per point, repeat.

    Parameters
    ----------
    adjust : callable(exclude) -> AdjustmentResult
        Runs the adjustment leaving out the measurements in the boolean mask
        ``exclude`` (shape (M,)).

    Returns
    -------
    AdjustmentResult
        A new result from the last adjustment; ``flagged`` holds the removed measurements and
        any suspect left, ``ambiguous`` those of them that belong to a
        two-image tie point removed whole; a warning says how many were
        removed in how many rounds.
    """
    excluded = np.zeros(problem.n_obs, dtype=bool)
    result = adjust(excluded.copy())
    rounds = 0
    for rounds in range(1, max_rounds + 1):
        z = np.where(excluded, 0.0, result.std_residual)
        suspects = np.nonzero(z > threshold)[0]
        if suspects.size == 0:
            rounds -= 1
            break
        # The worst suspect of each point.
        order = suspects[np.lexsort((-z[suspects], problem.obs_point[suspects]))]
        pts = problem.obs_point[order]
        first = np.r_[True, pts[1:] != pts[:-1]]
        excluded[order[first]] = True
        result = adjust(excluded.copy())
    tie = problem.role == Role.TIE
    excluded = _settle_three_ray_points(problem, adjust, excluded, threshold, tie)
    # A tie point left with one measurement after its worst was removed had two:
    # which of them is the blunder cannot be told, so neither is trusted.
    left = np.bincount(problem.obs_point[~excluded], minlength=problem.n_points)
    ambiguous = tie & (left == 1) & (np.bincount(problem.obs_point[excluded],
                                                 minlength=problem.n_points) > 0)
    undecided = ambiguous[problem.obs_point] & ~excluded
    if undecided.any():
        excluded |= undecided
        result = adjust(excluded.copy())
    flagged = excluded | (np.where(excluded, 0.0, result.std_residual) > threshold)
    # Both measurements of such a point are removed, neither is named the
    # blunder: ``ambiguous`` marks them (a subset of ``flagged``).
    note = (f"Blunder removal: {int(excluded.sum())} measurement(s) removed in {rounds} round(s) "
            "and the block adjusted again without them"
            + (f"; {int(ambiguous.sum())} two-image tie point(s) removed whole (which "
               "measurement was wrong cannot be told)" if ambiguous.any() else "") + ".")
    return replace(result, flagged=flagged, ambiguous=ambiguous[problem.obs_point] & flagged,
                   warnings=tuple(result.warnings) + (note,))


def _settle_three_ray_points(problem: Problem, adjust: Callable, excluded: np.ndarray,
                             threshold: float, tie: np.ndarray) -> np.ndarray:
    """Tie points of three measurements that removal left with one: the
    worst residual is not always the blunder (in a bundle adjustment of
    forward, nadir and backward views, a blunder's along-track part moves the
    point's height and shows on a good ray). Each of the three pairs is
    adjusted (all such points at once: three more adjustments); a point keeps
    the one pair whose residuals are all within ``threshold`` and only the
    third measurement stays removed. With no such pair, or more than one, the
    point is left as it was (unresolved)."""
    n_obs = np.bincount(problem.obs_point, minlength=problem.n_points)
    left = np.bincount(problem.obs_point[~excluded], minlength=problem.n_points)
    cand = tie & (n_obs == 3) & (left == 1)
    if not cand.any():
        return excluded
    rows = np.nonzero(cand[problem.obs_point])[0]
    rows = rows[np.argsort(problem.obs_point[rows], kind="stable")]
    trio = rows.reshape(-1, 3)                  # the three rows of each point
    worst = np.empty((trio.shape[0], 3))
    for j in range(3):
        mask = excluded.copy()
        mask[trio[:, j]] = True
        keep = np.delete(trio, j, axis=1)
        mask[keep.ravel()] = False
        res = adjust(mask)
        worst[:, j] = np.max(res.std_residual[keep], axis=1)
    good = worst <= threshold
    settled = good.sum(axis=1) == 1
    out = excluded.copy()
    if settled.any():
        j = np.argmax(good[settled], axis=1)
        t = trio[settled]
        out[t.ravel()] = False
        out[t[np.arange(t.shape[0]), j]] = True
    return out
