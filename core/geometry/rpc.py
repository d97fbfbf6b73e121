"""RPC00B rational polynomial camera model.

Frames and units used throughout:

* ground: ``lon, lat`` in degrees (WGS84), ``h`` in metres above the WGS84
  ellipsoid (RPC heights are ellipsoidal);
* image: ``sample`` (column) and ``line`` (row) in pixels, in the RPC's own
  convention, where the *centre* of the first pixel is (0, 0). GDAL puts (0, 0)
  at the *corner* of the first pixel, so a GDAL pixel coordinate is the RPC one
  plus 0.5 (:func:`to_rpc_pixels` converts).

The twenty polynomial terms are in the order of the NITF RPC00B standard, which
is also GDAL's: 1, L, P, H, LP, LH, PH, L², P², H², PLH, L³, LP², LH², L²P, P³,
PH², L²H, P²H, H³, where L, P, H are the normalised longitude, latitude and
height.
"""

from __future__ import annotations

import enum
import os
from dataclasses import dataclass, field
from typing import Mapping, Optional, Tuple

import numpy as np

from ..errors import RpcError
from . import detmath as dm

#: Keys of GDAL's ``RPC`` metadata domain holding one number each.
SCALAR_KEYS = (
    "LINE_OFF", "SAMP_OFF", "LAT_OFF", "LONG_OFF", "HEIGHT_OFF",
    "LINE_SCALE", "SAMP_SCALE", "LAT_SCALE", "LONG_SCALE", "HEIGHT_SCALE",
)
#: Keys of GDAL's ``RPC`` metadata domain holding twenty coefficients each.
COEFF_KEYS = ("LINE_NUM_COEFF", "LINE_DEN_COEFF", "SAMP_NUM_COEFF", "SAMP_DEN_COEFF")

#: Normalised coordinates beyond this magnitude count as "far outside" the
#: RPC's domain; the fit is only guaranteed inside [-1, 1].
DOMAIN_LIMIT = 1.5


class PixelConvention(enum.Enum):
    """Where pixel coordinates put their origin.

    ``CENTER``: the centre of the first pixel is (0, 0) (RPC's and OpenCV's
    convention, the default everywhere in rpcblock). ``CORNER``: the top-left
    corner of the first pixel is (0, 0), so its centre is (0.5, 0.5) (GDAL's).
    """

    CENTER = 0
    CORNER = 1


def to_rpc_pixels(sample, line, convention: PixelConvention = PixelConvention.CENTER):
    """Convert pixel coordinates in ``convention`` to the RPC convention (pixels)."""
    sample = np.asarray(sample, dtype=float)
    line = np.asarray(line, dtype=float)
    if convention is PixelConvention.CORNER:
        return sample - 0.5, line - 0.5
    return sample, line


def from_rpc_pixels(sample, line, convention: PixelConvention = PixelConvention.CENTER):
    """Convert pixel coordinates in the RPC convention to ``convention`` (pixels)."""
    sample = np.asarray(sample, dtype=float)
    line = np.asarray(line, dtype=float)
    if convention is PixelConvention.CORNER:
        return sample + 0.5, line + 0.5
    return sample, line


def _terms(L, P, H):
    """The 20 RPC00B terms, shape (N, 20), of normalised coordinates of shape (N,)."""
    one = np.ones_like(L)
    return np.stack([
        one, L, P, H, L * P, L * H, P * H, L * L, P * P, H * H,
        P * L * H, L ** 3, L * P * P, L * H * H, L * L * P, P ** 3,
        P * H * H, L * L * H, P * P * H, H ** 3,
    ], axis=-1)


def _monomials(L, P, H):
    """The 20 RPC00B terms as a list of arrays (shape of L), in term order."""
    LL, PP, HH = L * L, P * P, H * H
    LP, LH, PH = L * P, L * H, P * H
    return [None, L, P, H, LP, LH, PH, LL, PP, HH, LP * H, LL * L, L * PP, L * HH, LL * P,
            PP * P, P * HH, LL * H, PP * H, HH * H]


def _poly(c, m):
    """Sum of c[k] * m[k] in term order (m[0] is the constant 1).

    Written out elementwise rather than as a matrix product: numpy's matmul
    takes a BLAS or a plain loop depending on memory alignment, whose roundings
    differ, and a fixed order keeps every evaluation reproducible. It is also
    faster than building an (N, 20) term matrix.
    """
    acc = m[1] * c[1]
    acc += c[0]
    tmp = np.empty_like(acc)
    for k in range(2, 20):
        if c[k] != 0.0:
            np.multiply(m[k], c[k], out=tmp)
            acc += tmp
    return acc


def _poly_partials(c, L, P, H, m):
    """Partial derivatives of the polynomial by L, P and H (see the term list)."""
    dL = c[1] + c[4] * P + c[5] * H + (2 * c[7]) * L + c[10] * m[6] + (3 * c[11]) * m[7] \
        + c[12] * m[8] + c[13] * m[9] + (2 * c[14]) * m[4] + (2 * c[17]) * m[5]
    dP = c[2] + c[4] * L + c[6] * H + (2 * c[8]) * P + c[10] * m[5] + (2 * c[12]) * m[4] \
        + c[14] * m[7] + (3 * c[15]) * m[8] + c[16] * m[9] + (2 * c[18]) * m[6]
    dH = c[3] + c[5] * L + c[6] * P + (2 * c[9]) * H + c[10] * m[4] + (2 * c[13]) * m[5] \
        + (2 * c[16]) * m[6] + c[17] * m[7] + c[18] * m[8] + (3 * c[19]) * m[9]
    return dL, dP, dH


def fit_rational(T, r, ridge=1e-6, iterations=3):
    """Least-squares fit of r ~ (T num) / (T den) with den[0] = 1.

    Linearised (r * den - num = 0) and re-weighted by 1 / den so that the
    misfit is that of r itself. Columns are scaled and a small ridge is
    appended as extra rows, which keeps the problem well posed when a term
    barely varies (small height ranges); lstsq runs LAPACK on a copy, whose
    result does not depend on memory alignment.

    Parameters
    ----------
    T : ndarray, shape (N, 20)
        RPC00B terms of the normalised ground coordinates.
    r : ndarray, shape (N,)
        Normalised image coordinate.

    Returns
    -------
    num, den : ndarray, shape (20,) each
    """
    den = np.zeros(20)
    den[0] = 1.0
    coef = None
    for _ in range(iterations):
        w = 1.0 / _poly(den, [None] + [T[:, k] for k in range(1, 20)])
        A = np.hstack([T, -r[:, None] * T[:, 1:]]) * w[:, None]
        b = r * w
        scale = np.sqrt(np.sum(A * A, axis=0))
        scale[scale == 0] = 1.0
        As = A / scale
        k = As.shape[1]
        coef = np.linalg.lstsq(np.vstack([As, ridge * np.eye(k)]), np.r_[b, np.zeros(k)],
                               rcond=None)[0] / scale
        den = np.r_[1.0, coef[20:]]
    return coef[:20], den


@dataclass(frozen=True)
class LocalizeResult:
    """Ground positions of image points at given heights.

    Attributes
    ----------
    lon, lat : ndarray, shape (N,)
        Degrees, WGS84.
    converged : ndarray of bool, shape (N,)
        False where the Newton iteration did not reach the tolerance; the
        coordinates of those points are the last iterate and must not be used.
    iterations : int
        Newton iterations done.
    """

    lon: np.ndarray
    lat: np.ndarray
    converged: np.ndarray
    iterations: int


@dataclass(frozen=True, eq=False)
class RpcModel:
    """An RPC00B model of one image.

    Attributes
    ----------
    image_id : str
        Identifier of the image (the raster file's base name without extension).
    line_off, samp_off, line_scale, samp_scale : float
        Image normalisation (pixels, RPC convention: centre of first pixel = 0).
    lat_off, lon_off, lat_scale, lon_scale : float
        Ground normalisation (degrees).
    height_off, height_scale : float
        Height normalisation (metres above the WGS84 ellipsoid).
    line_num, line_den, samp_num, samp_den : ndarray, shape (20,)
        Coefficients in RPC00B term order.
    width, height : int or None
        Image size in pixels when known (from the raster), else None.
    source : str
        File the model was read from, for messages.
    """

    image_id: str
    line_off: float
    samp_off: float
    lat_off: float
    lon_off: float
    height_off: float
    line_scale: float
    samp_scale: float
    lat_scale: float
    lon_scale: float
    height_scale: float
    line_num: np.ndarray
    line_den: np.ndarray
    samp_num: np.ndarray
    samp_den: np.ndarray
    width: Optional[int] = None
    height: Optional[int] = None
    source: str = ""
    extra: dict = field(default_factory=dict, compare=False)

    # ------------------------------------------------------------------ input
    @classmethod
    def from_metadata(cls, metadata: Mapping[str, str], image_id: str,
                      width: Optional[int] = None, height: Optional[int] = None,
                      source: str = "") -> "RpcModel":
        """Build a model from GDAL ``RPC`` domain metadata (strings).

        Raises
        ------
        RpcError
            When a key is missing, not a number, a coefficient list does not
            hold 20 numbers, a scale is zero, or the denominators vanish at the
            domain centre. The message names the image and the key.
        """
        where = source or image_id
        values = {}
        for key in SCALAR_KEYS:
            if key not in metadata:
                raise RpcError(f"Image '{image_id}': RPC field {key} is missing ({where}).")
            try:
                values[key] = float(str(metadata[key]).split()[0])
            except (ValueError, IndexError):
                raise RpcError(f"Image '{image_id}': RPC field {key} = {metadata[key]!r} "
                               f"is not a number ({where}).") from None
            if not np.isfinite(values[key]):
                raise RpcError(f"Image '{image_id}': RPC field {key} is not finite ({where}).")
        for key in SCALAR_KEYS[5:]:
            if values[key] == 0:
                raise RpcError(f"Image '{image_id}': RPC field {key} is zero ({where}).")
        coeffs = {}
        for key in COEFF_KEYS:
            if key not in metadata:
                raise RpcError(f"Image '{image_id}': RPC field {key} is missing ({where}).")
            try:
                arr = np.array([float(v) for v in str(metadata[key]).replace(",", " ").split()])
            except ValueError:
                raise RpcError(f"Image '{image_id}': RPC field {key} holds a value that is "
                               f"not a number ({where}).") from None
            if arr.size != 20:
                raise RpcError(f"Image '{image_id}': RPC field {key} holds {arr.size} "
                               f"coefficients, 20 expected ({where}).")
            if not np.all(np.isfinite(arr)):
                raise RpcError(f"Image '{image_id}': RPC field {key} holds a non-finite "
                               f"coefficient ({where}).")
            coeffs[key] = arr
        for key in ("LINE_DEN_COEFF", "SAMP_DEN_COEFF"):
            if coeffs[key][0] == 0:
                raise RpcError(f"Image '{image_id}': RPC field {key} has a zero constant term, "
                               f"the model is undefined at its centre ({where}).")
        extra = {k: metadata[k] for k in metadata if k not in SCALAR_KEYS and k not in COEFF_KEYS}
        return cls(
            image_id=image_id,
            line_off=values["LINE_OFF"], samp_off=values["SAMP_OFF"],
            lat_off=values["LAT_OFF"], lon_off=values["LONG_OFF"],
            height_off=values["HEIGHT_OFF"],
            line_scale=values["LINE_SCALE"], samp_scale=values["SAMP_SCALE"],
            lat_scale=values["LAT_SCALE"], lon_scale=values["LONG_SCALE"],
            height_scale=values["HEIGHT_SCALE"],
            line_num=coeffs["LINE_NUM_COEFF"], line_den=coeffs["LINE_DEN_COEFF"],
            samp_num=coeffs["SAMP_NUM_COEFF"], samp_den=coeffs["SAMP_DEN_COEFF"],
            width=width, height=height, source=source, extra=extra,
        )

    def to_metadata(self) -> dict:
        """GDAL ``RPC`` domain metadata (strings) of this model, full precision."""
        def fmt(v):
            return repr(float(v))
        md = {
            "LINE_OFF": fmt(self.line_off), "SAMP_OFF": fmt(self.samp_off),
            "LAT_OFF": fmt(self.lat_off), "LONG_OFF": fmt(self.lon_off),
            "HEIGHT_OFF": fmt(self.height_off),
            "LINE_SCALE": fmt(self.line_scale), "SAMP_SCALE": fmt(self.samp_scale),
            "LAT_SCALE": fmt(self.lat_scale), "LONG_SCALE": fmt(self.lon_scale),
            "HEIGHT_SCALE": fmt(self.height_scale),
        }
        for key, arr in zip(COEFF_KEYS, (self.line_num, self.line_den, self.samp_num, self.samp_den)):
            md[key] = " ".join(fmt(v) for v in arr)
        return md

    # ------------------------------------------------------------- evaluation
    def normalize(self, lon, lat, h):
        """Normalised (L, P, H) of ground coordinates (degrees, degrees, metres)."""
        L = (np.asarray(lon, dtype=float) - self.lon_off) / self.lon_scale
        P = (np.asarray(lat, dtype=float) - self.lat_off) / self.lat_scale
        H = (np.asarray(h, dtype=float) - self.height_off) / self.height_scale
        return np.broadcast_arrays(L, P, H)

    def project(self, lon, lat, h) -> Tuple[np.ndarray, np.ndarray]:
        """Ground to image.

        Parameters
        ----------
        lon, lat : array_like, shape (N,)
            Degrees, WGS84.
        h : array_like, shape (N,) or scalar
            Metres above the WGS84 ellipsoid.

        Returns
        -------
        sample, line : ndarray, shape (N,)
            Pixels, RPC convention (centre of first pixel = (0, 0)).
        """
        L, P, H = self.normalize(lon, lat, h)
        m = _monomials(L.ravel(), P.ravel(), H.ravel())
        s = _poly(self.samp_num, m) / _poly(self.samp_den, m) * self.samp_scale + self.samp_off
        l = _poly(self.line_num, m) / _poly(self.line_den, m) * self.line_scale + self.line_off
        return s.reshape(L.shape), l.reshape(L.shape)

    def project_with_partials(self, lon, lat, h):
        """Ground to image with analytic partial derivatives.

        Returns
        -------
        sample, line : ndarray, shape (N,)
            Pixels, RPC convention.
        jac : ndarray, shape (N, 2, 3)
            ``jac[:, 0]`` = d sample / d (lon, lat, h) and ``jac[:, 1]`` = d line /
            d (lon, lat, h), in pixels per degree, per degree and per metre.
        """
        L, P, H = self.normalize(lon, lat, h)
        L, P, H = L.ravel(), P.ravel(), H.ravel()
        m = _monomials(L, P, H)
        out_ = []
        jac = np.empty((L.size, 2, 3))
        gscale = (self.lon_scale, self.lat_scale, self.height_scale)
        for row, (num, den, scale, off) in enumerate((
                (self.samp_num, self.samp_den, self.samp_scale, self.samp_off),
                (self.line_num, self.line_den, self.line_scale, self.line_off))):
            n = _poly(num, m)
            d = _poly(den, m)
            q = n / d
            out_.append(q * scale + off)
            f = scale / d
            for col, (dn, dd) in enumerate(zip(_poly_partials(num, L, P, H, m),
                                               _poly_partials(den, L, P, H, m))):
                jac[:, row, col] = (dn - q * dd) * f / gscale[col]
        return out_[0], out_[1], jac

    def domain_excess(self, lon, lat, h) -> np.ndarray:
        """Largest normalised coordinate magnitude of each ground point.

        Values up to 1 are inside the RPC's fitted domain; above
        :data:`DOMAIN_LIMIT` the model extrapolates and should not be trusted.
        """
        L, P, H = self.normalize(lon, lat, h)
        return np.maximum(np.maximum(np.abs(L), np.abs(P)), np.abs(H))

    def pixel_domain_excess(self, sample, line, h=None) -> np.ndarray:
        """The RPC's domain test in ground space for image points.

        Each pixel (RPC convention) is localised at height ``h`` (metres
        above the WGS84 ellipsoid; HEIGHT_OFF by default) and its ground
        position normalised by the RPC's lon/lat offsets and scales. The
        image normalisation (LINE_OFF, SAMP_OFF, ...) takes no part: crop
        RPCs refitted for their crop normalise the crop's pixels far beyond
        1 and are valid there.

        Returns
        -------
        ndarray, shape (N,)
            Largest of |L| and |P| per point (dimensionless); inf where the
            localisation does not converge (no ground position in reach).
        """
        sample = np.asarray(sample, dtype=float).ravel()
        line = np.asarray(line, dtype=float).ravel()
        loc = self.localize(sample, line, self.height_off if h is None else h)
        L, P, _ = self.normalize(loc.lon, loc.lat, self.height_off)
        return np.where(loc.converged, np.maximum(np.abs(L), np.abs(P)), np.inf)

    def pixels_outside_domain(self, sample, line, h=None) -> np.ndarray:
        """Whether image points (pixels, RPC convention) lie outside the
        RPC's domain: :meth:`pixel_domain_excess` beyond DOMAIN_LIMIT, bool
        array of shape (N,). The one test of the intake and of the
        matching."""
        return self.pixel_domain_excess(sample, line, h) > DOMAIN_LIMIT

    def outline(self, heights, n: int = 5):
        """Ground outline of the image: lon, lat (degrees) of ``n`` pixels
        along each side of the raster (its size when known, else the image
        normalisation), localised at each of ``heights`` (metres above the
        WGS84 ellipsoid); the points that do not converge left out."""
        s, l = self.pixel_grid(n)
        k = int(round(np.sqrt(s.size)))
        border = np.zeros((k, k), dtype=bool)
        border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
        s, l = s[border.ravel()], l[border.ravel()]
        lon, lat = [], []
        for h in np.atleast_1d(np.asarray(heights, dtype=float)):
            loc = self.localize(s, l, float(h))
            lon.append(loc.lon[loc.converged])
            lat.append(loc.lat[loc.converged])
        return np.concatenate(lon), np.concatenate(lat)

    def pixel_grid(self, n: int):
        """Sample and line (pixels, RPC convention) of an n x n grid spanning
        the image (the raster when its size is known, else the RPC's image
        normalisation), shape (n * n,) each."""
        w = self.width or 2 * abs(self.samp_scale)
        h = self.height or 2 * abs(self.line_scale)
        s, l = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
        return s.ravel(), l.ravel()

    def localize(self, sample, line, h, tol: float = 1e-7, max_iter: int = 30,
                 lon0=None, lat0=None) -> LocalizeResult:
        """Image point and height to ground, by Newton's method on the projection.

        Parameters
        ----------
        sample, line : array_like, shape (N,)
            Pixels, RPC convention.
        h : array_like, shape (N,) or scalar
            Metres above the WGS84 ellipsoid.
        tol : float
            Stop when the image-space correction of every point is below this
            many pixels.
        lon0, lat0 : array_like, optional
            Starting ground position (degrees); defaults to the RPC's offsets.

        Returns
        -------
        LocalizeResult
        """
        sample = np.asarray(sample, dtype=float).ravel()
        line = np.asarray(line, dtype=float).ravel()
        n = sample.size
        h = np.broadcast_to(np.asarray(h, dtype=float).ravel() if np.ndim(h) else float(h), (n,)).copy()
        lon = np.full(n, self.lon_off) if lon0 is None else np.array(lon0, dtype=float).ravel().copy()
        lat = np.full(n, self.lat_off) if lat0 is None else np.array(lat0, dtype=float).ravel().copy()
        active = np.isfinite(sample) & np.isfinite(line) & np.isfinite(h)
        converged = np.zeros(n, dtype=bool)
        it = 0
        for it in range(1, max_iter + 1):
            idx = np.nonzero(active)[0]
            if idx.size == 0:
                break
            s, l, J = self.project_with_partials(lon[idx], lat[idx], h[idx])
            rs = sample[idx] - s
            rl = line[idx] - l
            dlon, dlat, bad = newton_step(J, rs, rl)
            # Keep each step within the RPC domain size so a poor start cannot
            # throw the iterate into the polynomial's wild extrapolation.
            dlon = np.clip(dlon, -abs(self.lon_scale), abs(self.lon_scale))
            dlat = np.clip(dlat, -abs(self.lat_scale), abs(self.lat_scale))
            lon[idx] += dlon
            lat[idx] += dlat
            step_px = dm.hypot(rs, rl)
            done = (step_px < tol) & ~bad
            converged[idx[done]] = True
            active[idx[done | bad | ~np.isfinite(step_px)]] = False
        return LocalizeResult(lon=lon, lat=lat, converged=converged, iterations=it)


def newton_step(J: np.ndarray, rs: np.ndarray, rl: np.ndarray):
    """The step (dlon, dlat), degrees, that solves J (dlon, dlat) = (rs, rl) by
    Cramer's rule, for ``J`` (n, 2, 2) the partials of (sample, line) by
    (lon, lat) in pixels per degree and ``rs``, ``rl`` (n,) the sample and
    line residuals in pixels; and the mask (n,) of the Jacobians that cannot
    be inverted (determinant zero or not finite), whose step is not a step."""
    a, b, c, d = J[:, 0, 0], J[:, 0, 1], J[:, 1, 0], J[:, 1, 1]
    det = a * d - b * c
    bad = ~np.isfinite(det) | (np.abs(det) < 1e-300)
    det = np.where(bad, 1.0, det)
    return (d * rs - b * rl) / det, (-c * rs + a * rl) / det, bad


def image_id_from_path(path: str) -> str:
    """Image id of a raster: its file's base name without extension."""
    base = os.path.basename(path.split("|")[0])
    return os.path.splitext(base)[0]


