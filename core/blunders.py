"""Blunder removal by iterative data snooping.

After an adjustment, measurements whose standardised residual exceeds the
threshold are suspects. A blunder spreads into the other measurements of its
point, so each round removes only the worst suspect of every point and
adjusts again, until no suspect is left (or the round limit is reached).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .block import Problem


def remove_blunders(problem: Problem, adjust: Callable, threshold: float = 4.0,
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
        The last adjustment; ``flagged`` holds the removed measurements and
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
    # A tie point left with one measurement after its worst was removed had two:
    # which of them is the blunder cannot be told, so neither is trusted.
    left = np.bincount(problem.obs_point[~excluded], minlength=problem.n_points)
    tie = problem.role == 2
    ambiguous = tie & (left == 1) & (np.bincount(problem.obs_point[excluded],
                                                 minlength=problem.n_points) > 0)
    undecided = ambiguous[problem.obs_point] & ~excluded
    if undecided.any():
        excluded |= undecided
        result = adjust(excluded.copy())
    result.flagged = excluded | (np.where(excluded, 0.0, result.std_residual) > threshold)
    # Both measurements of such a point are removed, neither is named the
    # blunder: ``ambiguous`` marks them (a subset of ``flagged``).
    result.ambiguous = ambiguous[problem.obs_point] & result.flagged
    result.warnings.append(f"Blunder removal: {int(excluded.sum())} measurement(s) removed in "
                           f"{rounds} round(s) and the block adjusted again without them"
                           + (f"; {int(ambiguous.sum())} two-image tie point(s) removed whole "
                              "(which measurement was wrong cannot be told)"
                              if ambiguous.any() else "") + ".")
    return result
