"""Image measurements: which point is seen where in which image.

``Measurements`` holds one row per (point, image) observation, in pixels of
the RPC convention (centre of the first pixel = (0, 0)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MeasurementError


@dataclass(frozen=True, eq=False)
class Measurements:
    """Image measurements.

    Attributes
    ----------
    point_id, image_id : ndarray of str, shape (M,)
    sample, line : ndarray, shape (M,)
        Pixels, RPC convention (centre of first pixel = (0, 0)).
    row : ndarray of int, shape (M,)
        Row (feature) number in the source table, for messages (1-based).
    """

    point_id: np.ndarray
    image_id: np.ndarray
    sample: np.ndarray
    line: np.ndarray
    row: np.ndarray

    @classmethod
    def from_rows(cls, point_id, image_id, sample, line, row=None,
                  source: str = "measurements", allow_duplicates: bool = False
                  ) -> "Measurements":
        """Validate and build measurements.

        ``allow_duplicates`` keeps (point, image) pairs given twice, for the
        intake policy (:func:`intake.admit`) to resolve.

        Raises
        ------
        MeasurementError
            On an empty table, an empty id, a non-numeric or non-finite
            coordinate, or (unless ``allow_duplicates``) a (point, image) pair
            given twice; the message names the row, the point and the image.
        """
        point_id = np.asarray([str(p).strip() if p is not None else "" for p in point_id])
        image_id = np.asarray([str(i).strip() if i is not None else "" for i in image_id])
        m = point_id.size
        row = np.arange(1, m + 1) if row is None else np.asarray(row)
        if m == 0:
            raise MeasurementError(f"The {source} table holds no measurement.")
        s = _as_float(sample, "sample", point_id, image_id, row, source)
        l = _as_float(line, "line", point_id, image_id, row, source)
        for name, ids in (("point id", point_id), ("image id", image_id)):
            empty = np.nonzero((ids == "") | (ids == "NULL") | (ids == "None"))[0]
            if empty.size:
                raise MeasurementError(f"{source}: row {row[empty[0]]} has an empty {name}.")
        if allow_duplicates:
            return cls(point_id=point_id, image_id=image_id, sample=s, line=l, row=row)
        key = np.char.add(np.char.add(point_id, "\x00"), image_id)
        _, first, counts = np.unique(key, return_index=True, return_counts=True)
        if np.any(counts > 1):
            k = first[np.argmax(counts > 1)]
            raise MeasurementError(f"{source}: point '{point_id[k]}' is measured twice in image "
                                   f"'{image_id[k]}' (row {row[k]} and another row).")
        return cls(point_id=point_id, image_id=image_id, sample=s, line=l, row=row)

    def __len__(self):
        return int(self.point_id.size)

    @property
    def images(self):
        """Sorted unique image ids."""
        return sorted(set(self.image_id.tolist()))


def _as_float(values, name, point_id, image_id, row, source):
    out = np.empty(len(point_id))
    for k, v in enumerate(values):
        try:
            out[k] = float(v)
        except (TypeError, ValueError):
            raise MeasurementError(f"{source}: row {row[k]} (point '{point_id[k]}', image "
                                   f"'{image_id[k]}'): {name} = {v!r} is not a number.") from None
    bad = np.nonzero(~np.isfinite(out))[0]
    if bad.size:
        k = bad[0]
        raise MeasurementError(f"{source}: row {row[k]} (point '{point_id[k]}', image "
                               f"'{image_id[k]}'): {name} is not a finite number.")
    return out


def rows_by_value(codes: np.ndarray, n: int):
    """The row indices of each of ``n`` integer codes (``codes`` from
    ``np.unique(..., return_inverse=True)``), found with one sort instead of
    comparing every row with every value: a list of ``n`` index arrays, each
    in row order."""
    order = np.argsort(codes, kind="stable")
    bounds = np.searchsorted(codes[order], np.arange(n + 1))
    return [order[bounds[k]:bounds[k + 1]] for k in range(n)]

