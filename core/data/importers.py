"""Image measurements written by other tools, read into rpcblock's table.

Formats:

* **multiple points** (MicMac MMVII): one CSV per image, header
  ``Pt.x,Pt.y,Id`` (column, row, point id); the same id in several files is
  the same ground point. The image id is the file name without ``.csv`` and
  without the image's own extension (``PMUL-SPOT_1A.tif.csv`` ->
  ``PMUL-SPOT_1A``).
* **pairs** (OTB HomologousPointsExtraction's text output, or any match
  list): one file per image pair, one match per line, ``x1 y1 x2 y2``
  (whitespace, comma or semicolon separated; ``#`` comments). The pair's
  image ids are given, or read from a file name ``<id1>__<id2>.<ext>``.
  Matches of all pairs are linked into multi-image tracks: two matches that
  share a pixel in an image (within ``LINK_TOLERANCE``) are the same point.

Pixels are returned in the convention of the file; the caller converts them
to the RPC convention (centre of the first pixel = (0, 0)).
"""

from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ..errors import MeasurementError
from ..geometry.rpc import image_id_from_path

#: Pixels of two matches closer than this in an image are one measurement
#: (pixels): matchers write the same keypoint with the same coordinates.
LINK_TOLERANCE = 1e-3


@dataclass(frozen=True)
class Imported:
    """Measurements read from files (pixels in the files' convention).

    Attributes
    ----------
    point_id, image_id : ndarray of str, shape (M,)
    sample, line : ndarray, shape (M,)
    notes : tuple of str
        What was merged or dropped, with counts.
    track_lengths : ndarray of int
        Histogram: ``track_lengths[n]`` tracks are seen in n images.
    """

    point_id: np.ndarray
    image_id: np.ndarray
    sample: np.ndarray
    line: np.ndarray
    notes: Tuple[str, ...] = ()
    track_lengths: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))


def image_id_of_points_file(path: str) -> str:
    """Image id of a multiple-points CSV: ``a/IMG.tif.csv`` -> ``IMG``."""
    base = os.path.basename(path)
    if base.lower().endswith(".csv"):
        base = base[:-4]
    return image_id_from_path(base)


def read_multiple_points(paths: Sequence[str]) -> Imported:
    """Read MMVII multiple-point CSVs (module docstring), one per image.

    Raises
    ------
    MeasurementError
        On a missing file, a file without the ``Pt.x``, ``Pt.y`` and ``Id``
        columns, or a value that is not a number (naming file and line).
    """
    pid, iid, s, l = [], [], [], []
    for path in paths:
        image = image_id_of_points_file(path)
        rows = _rows(path)
        header = [h.strip() for h in rows[0]] if rows else []
        cols = {h.lower(): k for k, h in enumerate(header)}
        try:
            cx, cy, ci = cols["pt.x"], cols["pt.y"], cols["id"]
        except KeyError:
            raise MeasurementError(f"{path}: a multiple-points file needs the columns Pt.x, Pt.y "
                                   f"and Id; its first line is {','.join(header)!r}.") from None
        for n, r in enumerate(rows[1:], start=2):
            if not r or not "".join(r).strip():
                continue
            try:
                x, y = float(r[cx]), float(r[cy])
            except (ValueError, IndexError):
                raise MeasurementError(f"{path}, line {n}: {r!r} has no numeric Pt.x, Pt.y."
                                       ) from None
            pid.append(r[ci].strip())
            iid.append(image)
            s.append(x)
            l.append(y)
    if not pid:
        raise MeasurementError("The multiple-points files hold no measurement.")
    p = np.asarray(pid)
    _, counts = np.unique(p, return_counts=True)
    return Imported(p, np.asarray(iid), np.asarray(s), np.asarray(l),
                    track_lengths=np.bincount(counts))


def pair_of_file(path: str, first: Optional[str] = None, second: Optional[str] = None):
    """The two image ids of a pairs file: given, or from ``<id1>__<id2>.<ext>``."""
    if first and second:
        return first, second
    stem = os.path.splitext(os.path.basename(path))[0]
    parts = stem.split("__")
    if len(parts) != 2 or not all(parts):
        raise MeasurementError(
            f"{path}: give the two image ids of this pairs file, or name it "
            "<image1>__<image2>.txt (two underscores).")
    return parts[0], parts[1]


def read_pairs(path: str) -> np.ndarray:
    """Matches ``x1 y1 x2 y2`` of one pairs file, shape (n, 4) (pixels).

    Raises
    ------
    MeasurementError
        On a missing file or a line without four numbers (naming the line).
    """
    out = []
    for n, r in enumerate(_text_lines(path), start=1):
        text = r.split("#", 1)[0].strip()
        if not text:
            continue
        fields = [f for f in re.split(r"[\s,;]+", text) if f]
        try:
            vals = [float(f) for f in fields[:4]]
        except ValueError:
            if not out and n == 1:
                continue           # a header line
            raise MeasurementError(f"{path}, line {n}: {text!r} is not x1 y1 x2 y2.") from None
        if len(vals) < 4:
            raise MeasurementError(f"{path}, line {n}: {text!r} holds {len(vals)} numbers, "
                                   "4 expected (x1 y1 x2 y2).")
        out.append(vals)
    if not out:
        raise MeasurementError(f"{path} holds no match.")
    return np.asarray(out)


def link_pairs(pairs: List[Tuple[str, str, np.ndarray]], prefix: str = "M") -> Imported:
    """Link the matches of image pairs into multi-image tracks.

    Parameters
    ----------
    pairs : list of (image1, image2, matches (n, 4) x1 y1 x2 y2 in pixels)
    prefix : str
        Point ids are ``prefix`` + a track number (in order of first match).

    Tracks are the connected components of the graph whose nodes are
    (image, pixel) and whose edges are the matches. A track that lands twice
    in one image at different pixels is ambiguous and dropped; a match of an
    image with itself is dropped too.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    keys = {}
    node_img, node_s, node_l = [], [], []

    def node(img, x, y):
        k = (img, round(x / LINK_TOLERANCE), round(y / LINK_TOLERANCE))
        n = keys.get(k)
        if n is None:
            n = keys[k] = len(node_img)
            node_img.append(img)
            node_s.append(x)
            node_l.append(y)
        return n

    a, b, self_matches = [], [], 0
    for im1, im2, m in pairs:
        if im1 == im2:
            self_matches += len(m)
            continue
        for x1, y1, x2, y2 in m:
            a.append(node(im1, x1, y1))
            b.append(node(im2, x2, y2))
    n = len(node_img)
    if not a:
        raise MeasurementError("No match between two different images.")
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    n_tracks, label = connected_components(graph, directed=False)
    imgs = np.asarray(node_img)
    # First appearance order, so that the ids do not depend on the graph's labelling.
    first = np.full(n_tracks, n)
    np.minimum.at(first, label, np.arange(n))
    rank = np.empty(n_tracks, dtype=int)
    rank[np.argsort(first, kind="stable")] = np.arange(n_tracks)
    label = rank[label]
    names, code = np.unique(imgs, return_inverse=True)
    keys, counts = np.unique(label.astype(np.int64) * names.size + code, return_counts=True)
    ambiguous = np.unique(keys[counts > 1] // names.size)
    keep = ~np.isin(label, ambiguous)
    notes = []
    if ambiguous.size:
        notes.append(f"{ambiguous.size} track(s) land twice in one image at different pixels "
                     "and were dropped")
    if self_matches:
        notes.append(f"{self_matches} match(es) of an image with itself were dropped")
    order = np.lexsort((imgs[keep], label[keep]))
    lab = label[keep][order]
    width = len(str(n_tracks))
    _, counts = np.unique(lab, return_counts=True)
    return Imported(point_id=np.array([f"{prefix}{v:0{width}d}" for v in lab.tolist()]),
                    image_id=imgs[keep][order], sample=np.asarray(node_s)[keep][order],
                    line=np.asarray(node_l)[keep][order], notes=tuple(notes),
                    track_lengths=np.bincount(counts) if counts.size else np.zeros(0, int))


def _text_lines(path):
    if not os.path.isfile(path):
        raise MeasurementError(f"Measurement file {path} does not exist.")
    with open(path, encoding="utf-8", errors="replace") as f:
        return f.read().splitlines()


def _rows(path):
    return list(csv.reader(_text_lines(path)))
