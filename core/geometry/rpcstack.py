"""The RPC00B models of many images evaluated together.

A block's measurements are spread over hundreds or thousands of images, a
few hundred per image. Evaluating each image's model on its own runs a
couple of hundred numpy operations on arrays of that size, so the cost is
the interpreter's and numpy's per-call overhead, not the arithmetic.
:class:`RpcStack` holds the coefficients, offsets and scales of all models as
arrays and evaluates any mix of images at once, in chunks that stay in the
processor's cache, with each image's coefficients gathered per element.

Every element goes through exactly the operations, in the order, of
:meth:`RpcModel.project`, :meth:`RpcModel.project_with_partials` and
:meth:`RpcModel.localize` (a term whose coefficient is zero adds an exact
zero instead of being skipped), so the results are bit for bit those of the
single models. Frames and units as in :mod:`.rpc`: lon, lat in degrees
(WGS84), h in metres above the WGS84 ellipsoid, sample and line in pixels in
the RPC convention (centre of the first pixel at (0, 0)).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from . import detmath as dm
from .rpc import LocalizeResult, RpcModel, _monomials, _poly_partials, newton_step

#: Elements evaluated at once: the temporaries of one chunk (a few hundred
#: kilobytes each) stay in the cache.
CHUNK = 8192

_SCALARS = ("lon_off", "lat_off", "height_off", "lon_scale", "lat_scale", "height_scale",
            "samp_off", "line_off", "samp_scale", "line_scale")


class RpcStack:
    """The models of ``rpcs`` (a sequence of :class:`RpcModel`), image ``j``
    being ``rpcs[j]``; every method takes the image index of each element."""

    def __init__(self, rpcs: Sequence[RpcModel]):
        self.n = len(rpcs)
        for name in _SCALARS:
            setattr(self, name, np.array([float(getattr(r, name)) for r in rpcs]))
        # One row per coefficient (80 rows: samp_num, samp_den, line_num,
        # line_den, 20 terms each), one column per image: a single gather
        # gives every element's coefficients as contiguous rows.
        self.table = np.array([np.r_[r.samp_num, r.samp_den, r.line_num, r.line_den]
                               for r in rpcs], float).reshape(self.n, 80).T.copy()

    # ----------------------------------------------------------- internals

    def _normalize(self, idx, lon, lat, h):
        L = (lon - self.lon_off[idx]) / self.lon_scale[idx]
        P = (lat - self.lat_off[idx]) / self.lat_scale[idx]
        H = (h - self.height_off[idx]) / self.height_scale[idx]
        return L, P, H

    @staticmethod
    def _poly(c, m):
        # rpc._poly skips the zero coefficients of its one model; here each
        # element has its own, so every term is added (a zero adds exactly 0).
        acc = m[1] * c[1]
        acc += c[0]
        tmp = np.empty_like(acc)
        for k in range(2, 20):
            np.multiply(m[k], c[k], out=tmp)
            acc += tmp
        return acc

    def _project_chunk(self, idx, lon, lat, h, partials):
        L, P, H = self._normalize(idx, lon, lat, h)
        m = _monomials(L, P, H)
        out = []
        jac = np.empty((L.size, 2, 3)) if partials else None
        gscale = (self.lon_scale[idx], self.lat_scale[idx], self.height_scale[idx])
        c = np.take(self.table, idx, axis=1)
        for row, (first, scale, off) in enumerate((
                (0, self.samp_scale[idx], self.samp_off[idx]),
                (40, self.line_scale[idx], self.line_off[idx]))):
            cn, cd = c[first:first + 20], c[first + 20:first + 40]
            n = self._poly(cn, m)
            d = self._poly(cd, m)
            if not partials:
                out.append(n / d * scale + off)
                continue
            q = n / d
            out.append(q * scale + off)
            f = scale / d
            for col, (dn, dd) in enumerate(zip(_poly_partials(cn, L, P, H, m),
                                               _poly_partials(cd, L, P, H, m))):
                jac[:, row, col] = (dn - q * dd) * f / gscale[col]
        return out[0], out[1], jac

    # -------------------------------------------------------------- public
    def project(self, idx, lon, lat, h):
        """Ground to image: sample, line (pixels, RPC convention), shape (N,),
        of ground points lon, lat (degrees), h (metres above the ellipsoid),
        shape (N,), each in the image of index ``idx`` (N,)."""
        s, l, _ = self._project(idx, lon, lat, h, False)
        return s, l

    def project_with_partials(self, idx, lon, lat, h):
        """As :meth:`project`, with the partials (N, 2, 3) of sample and line
        by lon, lat (pixels per degree) and h (pixels per metre)."""
        return self._project(idx, lon, lat, h, True)

    def _project(self, idx, lon, lat, h, partials):
        idx = np.asarray(idx, np.int64).ravel()
        lon, lat, h = (np.broadcast_to(np.asarray(v, float).ravel() if np.ndim(v) else float(v),
                                       idx.shape) for v in (lon, lat, h))
        n = idx.size
        s, l = np.empty(n), np.empty(n)
        jac = np.empty((n, 2, 3)) if partials else None
        for a in range(0, n, CHUNK):
            b = min(n, a + CHUNK)
            cs, cl, cj = self._project_chunk(idx[a:b], lon[a:b], lat[a:b], h[a:b], partials)
            s[a:b], l[a:b] = cs, cl
            if partials:
                jac[a:b] = cj
        return s, l, jac

    def localize(self, idx, sample, line, h, tol: float = 1e-7, max_iter: int = 30,
                 lon0=None, lat0=None) -> LocalizeResult:
        """Image points (pixels, RPC convention) of images ``idx`` at heights
        ``h`` (metres above the ellipsoid) to ground (degrees), by the Newton
        iteration of :meth:`RpcModel.localize`, element by element;
        ``iterations`` is the most any element took."""
        idx = np.asarray(idx, np.int64).ravel()
        sample = np.asarray(sample, dtype=float).ravel()
        line = np.asarray(line, dtype=float).ravel()
        n = sample.size
        h = np.broadcast_to(np.asarray(h, dtype=float).ravel() if np.ndim(h) else float(h),
                            (n,)).copy()
        lon = self.lon_off[idx].copy() if lon0 is None else np.array(lon0, float).ravel().copy()
        lat = self.lat_off[idx].copy() if lat0 is None else np.array(lat0, float).ravel().copy()
        active = np.isfinite(sample) & np.isfinite(line) & np.isfinite(h)
        converged = np.zeros(n, dtype=bool)
        lon_lim, lat_lim = np.abs(self.lon_scale), np.abs(self.lat_scale)
        it = 0
        for it in range(1, max_iter + 1):
            sel = np.nonzero(active)[0]
            if sel.size == 0:
                break
            im = idx[sel]
            s, l, J = self._project(im, lon[sel], lat[sel], h[sel], True)
            rs = sample[sel] - s
            rl = line[sel] - l
            dlon, dlat, bad = newton_step(J, rs, rl)
            dlon = np.clip(dlon, -lon_lim[im], lon_lim[im])
            dlat = np.clip(dlat, -lat_lim[im], lat_lim[im])
            lon[sel] += dlon
            lat[sel] += dlat
            step_px = dm.hypot(rs, rl)
            done = (step_px < tol) & ~bad
            converged[sel[done]] = True
            active[sel[done | bad | ~np.isfinite(step_px)]] = False
        return LocalizeResult(lon=lon, lat=lat, converged=converged, iterations=it)


_last: dict = {}


def stack_of(rpcs: Sequence[RpcModel]) -> RpcStack:
    """The :class:`RpcStack` of ``rpcs``, kept for the last sequence of
    models asked for (an adjustment evaluates the same models in every
    iteration; the models are immutable, so their identities name them)."""
    key = tuple(id(r) for r in rpcs)
    hit = _last.get("key")
    if hit is not None and hit == key:
        return _last["stack"]
    stack = RpcStack(rpcs)
    _last.clear()
    # The models themselves are kept so that their ids stay theirs.
    _last.update(key=key, models=list(rpcs), stack=stack)
    return stack
