"""Image measurements: which point is seen where in which image.

``Measurements`` holds one row per (point, image) observation, in pixels of
the RPC convention (centre of the first pixel = (0, 0)).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass

import numpy as np

from ..errors import CancelledError, MeasurementError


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
        point_id = _id_array(point_id)
        image_id = _id_array(image_id)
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


def _id_array(values):
    """Ids as an array of str without surrounding spaces (None -> "")."""
    try:
        return np.asarray(list(map(str.strip, values)))
    except TypeError:                     # not all str: the general case
        return np.asarray([str(v).strip() if v is not None else "" for v in values])


def _as_float(values, name, point_id, image_id, row, source):
    try:
        out = np.fromiter(map(float, values), dtype=float, count=len(point_id))
    except (TypeError, ValueError):
        out = None
    if out is None or not np.all(np.isfinite(out)):
        _refuse_value(values, name, point_id, image_id, row, source)
    return out


def _refuse_value(values, name, point_id, image_id, row, source):
    """Raise MeasurementError naming the first row whose ``name`` is empty,
    not a number or not finite (the slow search after a failed parse)."""
    for k, v in enumerate(values):
        where = f"{source}: row {row[k]} (point '{point_id[k]}', image '{image_id[k]}')"
        if v is None or (isinstance(v, str) and not v.strip()):
            raise MeasurementError(f"{where}: {name} is empty.")
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise MeasurementError(f"{where}: {name} = {v!r} is not a number.") from None
        if not np.isfinite(x):
            raise MeasurementError(f"{where}: {name} is not a finite number.")
    raise MeasurementError(f"{source}: the {name} column has fewer values than rows.")


def read_csv_columns(path, choose, cancelled=None):
    """The point id, image id, sample and line columns of a comma-separated
    table with a header row (UTF-8, with or without a byte-order mark), as
    four lists of str.

    ``choose(header)`` gets the header's names (stripped of spaces) and
    returns the indices of the four columns. Blank lines are skipped; cells
    missing from a short row are empty strings. ``cancelled()`` is polled
    every 65,536 rows; returning True raises CancelledError.

    Raises MeasurementError on a file without a header row.
    """
    with open(path, newline="", encoding="utf-8-sig") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise MeasurementError(f"The measurements file {path} is empty.")
        ip, ii, isa, il = choose([h.strip() for h in header])
        width = max(ip, ii, isa, il) + 1
        columns = pid, iid, smp, lin = [], [], [], []
        # One pass with bound appends: this loop runs once per row (10^6
        # rows for large blocks) and is most of the reading time.
        add_p, add_i, add_s, add_l = pid.append, iid.append, smp.append, lin.append
        for k, row in enumerate(reader):
            if not k & 0xFFFF and cancelled is not None and cancelled():
                raise CancelledError("Cancelled while reading the measurements.")
            if len(row) < width:
                if not row:
                    continue
                row = row + [""] * (width - len(row))
            add_p(row[ip])
            add_i(row[ii])
            add_s(row[isa])
            add_l(row[il])
    return columns


