"""Intersection angles between overlapping images (the seed paper's Table 1).

For two images that see the same point, the line of sight of each image is
the segment between the point's localisations at two heights (from the RPCs);
the intersection angle is the angle between the two lines in ECEF, a local
metric frame. The angle of an image pair is the mean over its common points.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, List, Optional

import numpy as np

from ..errors import CancelledError
from ..grouping import rows_by_value
from . import detmath as dm
from .geodesy import dot3, geodetic_to_ecef, unit3
from .rpc import RpcModel
from .rpcstack import RpcStack


@dataclass(frozen=True)
class AngleTable:
    """Mean intersection angles between image pairs.

    Attributes
    ----------
    image_ids : list of str
    angles : ndarray, shape (I, I)
        Degrees; NaN where two images share no point; 0 on the diagonal.
    counts : ndarray of int, shape (I, I)
        Common points of each pair.
    """

    image_ids: List[str]
    angles: np.ndarray
    counts: np.ndarray

    def pairs(self):
        """(image a, image b, mean angle in degrees, common points) for each
        overlapping pair, a < b."""
        out = []
        n = len(self.image_ids)
        for i in range(n):
            for j in range(i + 1, n):
                if self.counts[i, j] > 0:
                    out.append((self.image_ids[i], self.image_ids[j], float(self.angles[i, j]),
                                int(self.counts[i, j])))
        return out


def lines_of_sight(rpc: RpcModel, sample, line, h_low=None, h_high=None):
    """Unit line-of-sight vectors (ECEF), shape (N, 3), pointing down.

    The ray through each image point (pixels, RPC convention) is sampled at two
    heights (metres above the ellipsoid), by default the RPC's height domain
    HEIGHT_OFF ± HEIGHT_SCALE/2.
    """
    h_low = rpc.height_off - 0.5 * abs(rpc.height_scale) if h_low is None else h_low
    h_high = rpc.height_off + 0.5 * abs(rpc.height_scale) if h_high is None else h_high
    lo = rpc.localize(sample, line, h_low)
    hi = rpc.localize(sample, line, h_high, lon0=lo.lon, lat0=lo.lat)
    a = geodetic_to_ecef(lo.lon, lo.lat, np.full(lo.lon.shape, float(h_low)))
    b = geodetic_to_ecef(hi.lon, hi.lat, np.full(hi.lon.shape, float(h_high)))
    d = unit3(a - b)
    d[~(lo.converged & hi.converged)] = np.nan
    return d


def stacked_lines_of_sight(stack: RpcStack, idx, sample, line):
    """:func:`lines_of_sight` at each model's default heights for image
    points (pixels, RPC convention) of many images at once: element ``n``
    in image ``idx[n]`` of ``stack``. Shape (N, 3), ECEF unit vectors; the
    same values as image by image."""
    idx = np.asarray(idx, np.int64)
    h_low = stack.height_off[idx] - 0.5 * np.abs(stack.height_scale[idx])
    h_high = stack.height_off[idx] + 0.5 * np.abs(stack.height_scale[idx])
    lo = stack.localize(idx, sample, line, h_low)
    hi = stack.localize(idx, sample, line, h_high, lon0=lo.lon, lat0=lo.lat)
    a = geodetic_to_ecef(lo.lon, lo.lat, h_low)
    b = geodetic_to_ecef(hi.lon, hi.lat, h_high)
    d = unit3(a - b)
    d[~(lo.converged & hi.converged)] = np.nan
    return d


def intersection_angles(models: Dict[str, RpcModel], point_id, image_id, sample, line,
                        progress: Optional[Callable[[float], bool]] = None) -> AngleTable:
    """Mean intersection angle of every pair of images with common points.

    Parameters
    ----------
    models : dict image_id -> RpcModel
    point_id, image_id : array_like of str, shape (M,)
    sample, line : array_like, shape (M,)
        Pixels, RPC convention.
    progress : callable(fraction) -> bool, optional
        Polled after every image's lines of sight and every pair offset;
        returning True cancels (:class:`CancelledError`).
    """
    point_id = np.asarray(point_id).astype(str)
    image_id = np.asarray(image_id).astype(str)
    sample = np.asarray(sample, float)
    line = np.asarray(line, float)
    ids = sorted(set(image_id.tolist()) & set(models))
    n = len(ids)

    def poll(fraction):
        if progress is not None and progress(fraction):
            raise CancelledError("Intersection angles cancelled.")
    # Image index of every measurement; -1 (no part in the angles) for
    # images without a model.
    uniq, inv = np.unique(image_id, return_inverse=True)
    pos = {k: i for i, k in enumerate(ids)}
    img_idx = np.array([pos.get(u, -1) for u in uniq.tolist()], np.int64)[inv]
    rows_of = rows_by_value(np.where(img_idx >= 0, img_idx, n), n + 1)
    d = np.full((point_id.size, 3), np.nan)
    for k, img in enumerate(ids):
        sel = rows_of[k]
        d[sel] = lines_of_sight(models[img], sample[sel], line[sel])
        poll(0.8 * (k + 1) / max(n, 1))
    keep = np.nonzero(img_idx >= 0)[0]
    _, inv = np.unique(point_id[keep], return_inverse=True)
    order = keep[np.argsort(inv, kind="stable")]
    group = np.sort(inv, kind="stable")
    # Every pair of measurements of one point: rows t apart in the point's
    # run of the sorted order, for t = 1 .. (longest run - 1).
    flat = np.zeros(n * n)
    counts = np.zeros(n * n, np.int64)
    longest = int(np.max(np.bincount(group))) if group.size else 0
    for t in range(1, longest):
        same = np.nonzero(group[t:] == group[:-t])[0]
        a, b = order[same], order[same + t]
        cos = np.clip(np.abs(dot3(d[a], d[b])), 0.0, 1.0)
        ang = np.degrees(dm.arccos(cos))
        ok = np.isfinite(ang)
        ia, ib, ang = img_idx[a][ok], img_idx[b][ok], ang[ok]
        for key in (ia * n + ib, ib * n + ia):
            flat += np.bincount(key, weights=ang, minlength=n * n)
            counts += np.bincount(key, minlength=n * n)
        poll(0.8 + 0.2 * t / longest)
    total, counts = flat.reshape(n, n), counts.reshape(n, n)
    with np.errstate(invalid="ignore"):
        angles = np.where(counts > 0, total / np.maximum(counts, 1), np.nan)
    # A point measured twice in one image adds a pair of the image with
    # itself; the diagonal is 0 by definition.
    np.fill_diagonal(angles, 0.0)
    np.fill_diagonal(counts, 0)
    return AngleTable(image_ids=ids, angles=angles, counts=counts)
