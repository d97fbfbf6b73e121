"""Intersection angles between overlapping images (the seed paper's Table 1).

For two images that see the same point, the line of sight of each image is
the segment between the point's localisations at two heights (from the RPCs);
the intersection angle is the angle between the two lines in ECEF, a local
metric frame. The angle of an image pair is the mean over its common points.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List

import numpy as np

from . import detmath as dm
from .geodesy import geodetic_to_ecef, unit3
from .rpc import RpcModel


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


def intersection_angles(models: Dict[str, RpcModel], point_id, image_id, sample, line) -> AngleTable:
    """Mean intersection angle of every pair of images with common points.

    Parameters
    ----------
    models : dict image_id -> RpcModel
    point_id, image_id : array_like of str, shape (M,)
    sample, line : array_like, shape (M,)
        Pixels, RPC convention.
    """
    point_id = np.asarray(point_id).astype(str)
    image_id = np.asarray(image_id).astype(str)
    sample = np.asarray(sample, float)
    line = np.asarray(line, float)
    ids = sorted(set(image_id.tolist()) & set(models))
    index = {k: i for i, k in enumerate(ids)}
    d = np.full((point_id.size, 3), np.nan)
    for img in ids:
        sel = np.nonzero(image_id == img)[0]
        d[sel] = lines_of_sight(models[img], sample[sel], line[sel])
    n = len(ids)
    total = np.zeros((n, n))
    counts = np.zeros((n, n), dtype=int)
    uid, inv = np.unique(point_id, return_inverse=True)
    order = np.argsort(inv, kind="stable")
    bounds = np.searchsorted(inv[order], np.arange(uid.size + 1))
    img_idx = np.array([index.get(i, -1) for i in image_id.tolist()])
    for p in range(uid.size):
        rows = order[bounds[p]:bounds[p + 1]]
        rows = rows[img_idx[rows] >= 0]
        if rows.size < 2:
            continue
        v = d[rows]
        cos = np.clip(np.abs(v @ v.T), 0.0, 1.0)
        ang = np.degrees(dm.arccos(cos))
        ii = img_idx[rows]
        ok = np.isfinite(ang)
        np.add.at(total, (ii[:, None].repeat(len(ii), 1)[ok], ii[None, :].repeat(len(ii), 0)[ok]),
                  ang[ok])
        np.add.at(counts, (ii[:, None].repeat(len(ii), 1)[ok], ii[None, :].repeat(len(ii), 0)[ok]), 1)
    with np.errstate(invalid="ignore"):
        angles = np.where(counts > 0, total / np.maximum(counts, 1), np.nan)
    np.fill_diagonal(angles, 0.0)
    np.fill_diagonal(counts, 0)
    return AngleTable(image_ids=ids, angles=angles, counts=counts)
