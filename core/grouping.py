"""Grouping of rows by integer codes, shared by every stage (no dependencies
but numpy)."""

from __future__ import annotations

import numpy as np


def rows_by_value(codes: np.ndarray, n: int):
    """The row indices of each of ``n`` integer codes (``codes`` from
    ``np.unique(..., return_inverse=True)``), found with one sort instead of
    comparing every row with every value: a list of ``n`` index arrays, each
    in row order."""
    order = np.argsort(codes, kind="stable")
    bounds = np.searchsorted(codes[order], np.arange(n + 1))
    return [order[bounds[k]:bounds[k + 1]] for k in range(n)]
