"""Bias-compensated (refined) RPCs that other tools use.

The adjusted model of an image is the RPC plus the affine correction evaluated
at the RPC's projection (s, l) = RPC(X) (pixels, RPC convention; the block's
observation model, :mod:`block`):

    s' = s + e0 + e1 s + e2 l,    l' = l + f0 + f1 s + f2 l

that is (s', l') = F ((s, l) + F^-1 (e0, f0)) with F = [[1 + e1, e2],
[f1, 1 + f2]]. The refined RPC is folded in exactly where RPC00B can express
it:

* no cross terms (e2 = f1 = 0: shift, or shift with same-axis scale): new
  SAMP_OFF/SAMP_SCALE and LINE_OFF/LINE_SCALE;
* cross terms with equal sample and line denominators: new numerators, the
  same denominator, SAMP_OFF and LINE_OFF the old image centre through the
  correction;
* otherwise the model is re-fitted on a 3D grid over the image and its height
  range (FIT_GRID), and the fit error is reported.

The re-fit is one weighted linear least-squares solve per image coordinate,
for all the images of a block at once (:class:`rpcstack.RpcStack` evaluates
their RPCs together, numpy's batched QR solves their fits). Every refined model is
checked against the adjusted projection at the centres of the cells of a
second grid (CHECK_GRID).

Writers: a GDAL ``_RPC.TXT`` sidecar and a VRT that points at the original
raster and carries the refined RPCs in its RPC metadata domain.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from ..errors import RpcError
from ..geometry import detmath as dm
from ..geometry.rpc import COEFF_KEYS, RpcModel, _terms
from ..geometry.rpcstack import RpcStack


@dataclass(frozen=True)
class RefinedRpc:
    """A refined RPC and how it was made.

    Attributes
    ----------
    model : RpcModel
    method : str
        "offsets" or "numerators" (exact) or "refit".
    max_error, rms_error : float
        Pixels: the refined model against the adjusted one at the centres of
        a 15 x 15 x 7 grid of cells spanning the image (without a raster
        size, 2 SAMP_OFF + 1 by 2 LINE_OFF + 1 pixels) and the height range
        (``h_range``, by default HEIGHT_OFF +- HEIGHT_SCALE, metres above the
        ellipsoid), CHECK_GRID: mostly points between the nodes of the
        re-fit's grid.
    """

    model: RpcModel
    method: str
    max_error: float
    rms_error: float


def corrected_projection(rpc: RpcModel, params):
    """A function (lon, lat, h) -> (sample, line) of the adjusted model; params
    are e0, e1, e2, f0, f1, f2 in pixels and pixels per pixel."""
    e0, e1, e2, f0, f1, f2 = (float(v) for v in params)

    def project(lon, lat, h):
        s, l = rpc.project(lon, lat, h)
        return s + e0 + e1 * s + e2 * l, l + f0 + f1 * s + f2 * l
    return project


#: The re-fit's grid: nodes along the sample and line axes and the height
#: range. Ten intervals resolve a cubic in each pixel axis and four in
#: height with the rows several times the 39 unknowns; the cost of the fit
#: grows with the rows.
FIT_GRID = (11, 5)
#: The check grid: the centres of 15 x 15 x 7 cells between 16 x 16 x 8
#: nodes (all but 25 of them off the fit's grid).
CHECK_GRID = (16, 8)
#: How close (pixels) a check point's projection comes to its cell's
#: centre; far below the scale on which the re-fit's error varies.
CHECK_TOL = 1e-2
#: Images refined together: bounds the memory of the stacked grids and the
#: time between two progress reports.
_CHUNK = 128


def _rows(rpcs, name):
    """The attribute ``name`` of each model, shape (I, 1) or (I, 20)."""
    return np.array([np.atleast_1d(np.asarray(getattr(r, name), dtype=float)) for r in rpcs])


def _project(stack, lon, lat, h):
    """sample, line (pixels), shape (I, N), of ground points of shape
    (I, N) (degrees, metres above the ellipsoid), row i through the stack's
    image i."""
    idx = np.repeat(np.arange(lon.shape[0]), lon.shape[1])
    s, l = stack.project(idx, lon.ravel(), lat.ravel(), h.ravel())
    return s.reshape(lon.shape), l.reshape(lon.shape)


def _localize(stack, rpcs, sample, line, h, tol=1e-7, lon0=None, lat0=None):
    """lon, lat (degrees) and converged, shape (I, N), of pixels of shape
    (I, N) (row i in image i) at heights h (metres above the ellipsoid);
    Newton from (lon0, lat0) where given and finite, else from the RPCs'
    ground offsets."""
    shape = np.broadcast(sample, line, h).shape
    sample, line, h = (np.broadcast_to(a, shape) for a in (sample, line, h))
    start_lon = np.broadcast_to(_rows(rpcs, "lon_off"), shape)
    start_lat = np.broadcast_to(_rows(rpcs, "lat_off"), shape)
    if lon0 is not None:
        given = np.isfinite(lon0) & np.isfinite(lat0)
        start_lon, start_lat = np.where(given, lon0, start_lon), np.where(given, lat0, start_lat)
    idx = np.repeat(np.arange(shape[0]), shape[1])
    loc = stack.localize(idx, sample.ravel(), line.ravel(), h.ravel(), tol=tol,
                         lon0=start_lon.ravel(), lat0=start_lat.ravel())
    return loc.lon.reshape(shape), loc.lat.reshape(shape), loc.converged.reshape(shape)


def _pixel_grid(rpcs, n_xy, n_h, offset, h_range):
    """Each image's grid of pixels (over its raster, else 2 SAMP_OFF + 1 by
    2 LINE_OFF + 1 pixels) and heights (``h_range``, else HEIGHT_OFF +-
    HEIGHT_SCALE, metres above the ellipsoid): ``n_xy`` x ``n_xy`` x ``n_h``
    nodes or, with ``offset``, the centres of the cells between them.

    Returns u (fractions of the pixel axes, shape (n,)), the images' sizes
    w, ht (pixels, shape (I, 1)), the height layers (shape (I, n_layers))
    and, per point in (sample, line, layer) order, U, V (fractions) and K
    (layer index), shape (N,)."""
    n_img = len(rpcs)
    w = np.array([[r.width if r.width else 2 * r.samp_off + 1] for r in rpcs], dtype=float)
    ht = np.array([[r.height if r.height else 2 * r.line_off + 1] for r in rpcs], dtype=float)
    if h_range:
        lo = np.full((n_img, 1), float(h_range[0]))
        hi = np.full((n_img, 1), float(h_range[1]))
    else:
        lo = np.array([[r.height_off - abs(r.height_scale)] for r in rpcs])
        hi = np.array([[r.height_off + abs(r.height_scale)] for r in rpcs])
    u, v = np.linspace(0.0, 1.0, n_xy), np.linspace(0.0, 1.0, n_h)
    if offset:
        u, v = 0.5 * (u[:-1] + u[1:]), 0.5 * (v[:-1] + v[1:])
    layers = lo + v * (hi - lo)
    U, V, K = (a.ravel() for a in np.meshgrid(u, u, np.arange(v.size), indexing="ij"))
    return u, w, ht, layers, U, V, K


def _interpolated_ground(stack, rpcs, u, w, ht, layers):
    """lon, lat (degrees), shape (I, u.size ** 2 * n_layers) in (sample,
    line, layer) order, of the pixel grid u x u on each height layer:
    the ground points of a 3 x 3 grid of pixels localised, the others
    interpolated between them, biquadratic in the pixel coordinates (an
    image's ground is smooth at that scale). NaN on a layer where one of
    the nine did not converge."""
    n_img, n_layers = layers.shape
    c = np.array([0.0, 0.5, 1.0])
    cu, cv = (a.ravel() for a in np.meshgrid(c, c, indexing="ij"))
    lon_c, lat_c, ok_c = _localize(stack, rpcs, np.tile(cu, n_layers) * (w - 1),
                                   np.tile(cv, n_layers) * (ht - 1), np.repeat(layers, 9, axis=1))
    B = np.stack([2 * (u - 0.5) * (u - 1), -4 * u * (u - 1), 2 * u * (u - 0.5)], axis=1)

    def interpolated(a):
        a = np.where(ok_c, a, np.nan).reshape(n_img, n_layers, 3, 3)
        along_u = sum(B[:, j, None] * a[:, :, None, j, :] for j in range(3))
        both = sum(B[:, j] * along_u[:, :, :, None, j] for j in range(3))
        return both.transpose(0, 2, 3, 1).reshape(n_img, -1)
    return interpolated(lon_c), interpolated(lat_c)


def _grid(stack, rpcs, n_xy, n_h, offset=False, h_range=None, exact=True):
    """The ground points of each image's pixel grid (:func:`_pixel_grid`)
    through the original RPCs (``stack``).

    Without ``exact`` the interpolated points (:func:`_interpolated_ground`)
    are taken as they are, a few pixels at most from their nodes on the
    largest scenes, which is as good a grid for a fit. With ``exact``, and
    where the interpolation failed, Newton's method goes on from there until
    a step starts closer than CHECK_TOL to the node (after one step from an
    interpolated point, where the RPC's ground offsets take three or more).

    Returns lon, lat, h (degrees, metres) and sample, line (pixels: the
    original RPCs' projection of the ground points), shape (I, N) each, and
    ``ok``, the points that could be put on the ground.
    """
    u, w, ht, layers, U, V, K = _pixel_grid(rpcs, n_xy, n_h, offset, h_range)
    H = layers[:, K]
    lon, lat = _interpolated_ground(stack, rpcs, u, w, ht, layers)
    if exact or not np.all(np.isfinite(lon) & np.isfinite(lat)):
        lon, lat, ok = _localize(stack, rpcs, U * (w - 1), V * (ht - 1), H, tol=CHECK_TOL,
                                 lon0=lon, lat0=lat)
        lon = np.where(ok, lon, _rows(rpcs, "lon_off"))
        lat = np.where(ok, lat, _rows(rpcs, "lat_off"))
        s, l = _project(stack, lon, lat, H)
        return lon, lat, H, s, l, ok
    ok = np.isfinite(lon) & np.isfinite(lat)
    lon = np.where(ok, lon, _rows(rpcs, "lon_off"))
    lat = np.where(ok, lat, _rows(rpcs, "lat_off"))
    s, l = _project(stack, lon, lat, H)
    return lon, lat, H, s, l, ok & np.isfinite(s) & np.isfinite(l)


def _fold_exactly(rpc, params):
    """The refined model where RPC00B holds the correction exactly, with its
    method ("offsets" or "numerators"); None where it must be re-fitted."""
    e0, e1, e2, f0, f1, f2 = (float(v) for v in params)
    F = np.array([[1 + e1, e2], [f1, 1 + f2]])
    if abs(np.linalg.det(F)) < 1e-6:
        raise RpcError(f"Image '{rpc.image_id}': the bias correction is singular "
                       "(1 + e1)(1 + f2) - e2 f1 = 0; it cannot be folded into RPCs.")
    # (s', l') = F ((s, l) + pre): the shift before the linear map.
    s_pre, l_pre = (float(v) for v in np.linalg.solve(F, [e0, f0]))
    if e2 == 0.0 and f1 == 0.0:
        return replace(rpc, samp_off=(rpc.samp_off + s_pre) * (1 + e1),
                       samp_scale=rpc.samp_scale * (1 + e1),
                       line_off=(rpc.line_off + l_pre) * (1 + f2),
                       line_scale=rpc.line_scale * (1 + f2)), "offsets"
    if not np.array_equal(rpc.samp_den, rpc.line_den):
        return None
    # s' = a (SS ns/d + SO + s_pre) + b (LS nl/d + LO + l_pre) = (num')/d with the
    # same denominator; then renormalise with new offsets and scales.
    d = rpc.samp_den
    rows = []
    for a, b in (F[0], F[1]):
        const = a * (rpc.samp_off + s_pre) + b * (rpc.line_off + l_pre)
        rows.append((a * rpc.samp_scale * rpc.samp_num + b * rpc.line_scale * rpc.line_num
                     + const * d))
    s_off = F[0, 0] * (rpc.samp_off + s_pre) + F[0, 1] * (rpc.line_off + l_pre)
    l_off = F[1, 0] * (rpc.samp_off + s_pre) + F[1, 1] * (rpc.line_off + l_pre)
    sn = (rows[0] - s_off * d) / rpc.samp_scale
    ln = (rows[1] - l_off * d) / rpc.line_scale
    return replace(rpc, samp_off=s_off, line_off=l_off, samp_num=sn, line_num=ln,
                   samp_den=d.copy(), line_den=d.copy()), "numerators"


def _affine(params, s, l):
    """The corrected (s', l') of RPC pixels (s, l), params of shape (I, 6)."""
    e0, e1, e2, f0, f1, f2 = (params[:, k:k + 1] for k in range(6))
    return s + e0 + e1 * s + e2 * l, l + f0 + f1 * s + f2 * l


def _fit_rational(T, r, den0, ok, ridge=1e-9):
    """Numerators and denominators (I, 20) each with r ~ (T num) / (T den),
    den[0] = 1, for each of I images at once: T of shape (I, N, 20) (RPC00B
    terms of the normalised ground coordinates), r of shape (I, N)
    (normalised image coordinate), only the points ``ok``.

    The equations r den - num = 0 are weighted by 1 / (T den0), with den0
    the original RPC's denominator: the fitted denominator differs from it
    by terms of the order of the correction's cross terms, so the weighted
    misfit is that of r itself and one linear solve replaces the
    re-weighted iterations a fit from den = 1 needs. Columns are scaled and
    a small ridge is appended as rows, which keeps the problem well posed
    when a term barely varies (small height ranges). Solved by QR: the
    normal equations would square the condition of these near-collinear
    columns and lose the fit's digits.
    """
    n_img, n, _ = T.shape
    k = 39
    den = T[:, :, 0] * den0[:, 0:1]
    for j in range(1, 20):
        den += T[:, :, j] * den0[:, j:j + 1]
    w = np.where(ok, 1.0 / den, 0.0)
    rw = np.where(ok, r, 0.0) * w
    # [A b] over the ridge rows [ridge I 0], built in place.
    M = np.empty((n_img, n + k, k + 1))
    np.multiply(T, w[:, :, None], out=M[:, :n, :20])
    np.multiply(T[:, :, 1:], -rw[:, :, None], out=M[:, :n, 20:k])
    M[:, :n, k] = rw
    scale = np.sqrt(np.sum(np.square(M[:, :n, :k]), axis=1))
    scale[scale == 0] = 1.0
    M[:, :n, :k] /= scale[:, None, :]
    M[:, n:, :k] = ridge * np.eye(k)
    M[:, n:, k] = 0.0
    # R of [A b]: R[:k, :k] x = R[:k, k] is the least-squares solution.
    R = np.linalg.qr(M, mode="r")
    coef = np.linalg.solve(R[:, :k, :k], R[:, :k, k:k + 1])[:, :, 0] / scale
    return coef[:, :20], np.concatenate([np.ones((n_img, 1)), coef[:, 20:]], axis=1)


def _refit(rpcs, params, h_range):
    """Re-fitted models of ``rpcs`` (their corrections ``params``, shape
    (I, 6)) on the FIT_GRID nodes; see the module docstring."""
    stack = RpcStack(rpcs)
    lon, lat, h, s, l, ok = _grid(stack, rpcs, *FIT_GRID, h_range=h_range, exact=False)
    for rpc, n in zip(rpcs, ok.sum(axis=1)):
        if n < 39:
            raise RpcError(f"Image '{rpc.image_id}': the refined RPC cannot be fitted (only "
                           f"{n} of its grid's pixels could be localised).")
    s, l = _affine(params, np.where(ok, s, 0.0), np.where(ok, l, 0.0))
    T = _terms((lon - _rows(rpcs, "lon_off")) / _rows(rpcs, "lon_scale"),
               (lat - _rows(rpcs, "lat_off")) / _rows(rpcs, "lat_scale"),
               (h - _rows(rpcs, "height_off")) / _rows(rpcs, "height_scale"))
    s_off = _rows(rpcs, "samp_off") + params[:, 0:1]
    l_off = _rows(rpcs, "line_off") + params[:, 3:4]
    sn, sd = _fit_rational(T, (s - s_off) / _rows(rpcs, "samp_scale"), _rows(rpcs, "samp_den"),
                           ok)
    ln, ld = _fit_rational(T, (l - l_off) / _rows(rpcs, "line_scale"), _rows(rpcs, "line_den"),
                           ok)
    return [replace(rpc, samp_off=float(s_off[i, 0]), line_off=float(l_off[i, 0]),
                    samp_num=sn[i], samp_den=sd[i], line_num=ln[i], line_den=ld[i])
            for i, rpc in enumerate(rpcs)]


def refine_rpcs(rpcs, params, h_range=None) -> list:
    """Fold the affine corrections ``params`` (one e0..f2 per model, pixels
    and pixels per pixel) into the models ``rpcs``; see the module
    docstring. The images are refined and checked together (numpy over all
    of them); each image's result is what it would be alone. Returns one
    RefinedRpc per model, in their order."""
    rpcs = list(rpcs)
    params = np.array([[float(v) for v in p] for p in params]).reshape(len(rpcs), 6)
    models, methods = [None] * len(rpcs), [None] * len(rpcs)
    for i, (rpc, p) in enumerate(zip(rpcs, params)):
        folded = _fold_exactly(rpc, p)
        if folded is not None:
            models[i], methods[i] = folded
    todo = [i for i, m in enumerate(models) if m is None]
    if todo:
        for i, model in zip(todo, _refit([rpcs[i] for i in todo], params[todo], h_range)):
            models[i], methods[i] = model, "refit"
    lon, lat, h, s, l, ok = _grid(RpcStack(rpcs), rpcs, *CHECK_GRID, offset=True,
                                  h_range=h_range)
    ts, tl = _affine(params, s, l)
    ms, ml = _project(RpcStack(models), lon, lat, h)
    err = np.where(ok, dm.hypot(ms - ts, ml - tl), np.nan)
    out = []
    for i, rpc in enumerate(rpcs):
        e = err[i][ok[i]]
        if e.size == 0:
            raise RpcError(f"Image '{rpc.image_id}': no pixel of its check grid could be "
                           "localised; the refined RPC cannot be checked.")
        out.append(RefinedRpc(model=models[i], method=methods[i], max_error=float(e.max()),
                              rms_error=float(np.sqrt(np.mean(e ** 2)))))
    return out


def refine_rpc(rpc: RpcModel, params, h_range=None) -> RefinedRpc:
    """Fold the affine correction ``params`` (e0..f2, pixels and pixels per
    pixel) into ``rpc``; see the module docstring and :func:`refine_rpcs`."""
    return refine_rpcs([rpc], [params], h_range)[0]


def write_rpc_txt(path: str, rpc: RpcModel) -> None:
    """GDAL's ``_RPC.TXT`` sidecar format (``KEY: value`` lines, coefficients
    ``LINE_NUM_COEFF_1`` ... ``_20``), full precision."""
    md = rpc.to_metadata()
    lines = [f"{k}: {md[k]}" for k in ("LINE_OFF", "SAMP_OFF", "LAT_OFF", "LONG_OFF", "HEIGHT_OFF",
                                          "LINE_SCALE", "SAMP_SCALE", "LAT_SCALE", "LONG_SCALE",
                                          "HEIGHT_SCALE")]
    for key in COEFF_KEYS:
        lines += [f"{key}_{i + 1}: {v}" for i, v in enumerate(md[key].split(" "))]
    _atomic_write(path, "\n".join(lines) + "\n")


def write_vrt(path: str, rpc: RpcModel, source: str) -> None:
    """A VRT over ``source`` (every band, same size) carrying ``rpc`` in its RPC
    metadata domain; GDAL, QGIS and ``gdalwarp -rpc`` read it. The source is
    named by its absolute path: the output folder is usually not next to the
    originals, and the VRT must keep working when moved."""
    import uuid

    from osgeo import gdal

    gdal.UseExceptions()
    try:
        src = gdal.Open(source)
    except RuntimeError as exc:
        raise RpcError(f"Image '{rpc.image_id}': cannot open the original raster {source} "
                       f"({exc}).") from None
    # Made in memory, where GDAL names a source file by its absolute path,
    # and written by Python, whose errors name the file.
    tmp = f"/vsimem/rpcblock-{uuid.uuid4().hex}.vrt"
    try:
        try:
            vrt = gdal.Translate(tmp, src, format="VRT")
        except RuntimeError as exc:
            vrt, reason = None, str(exc)
        else:
            reason = gdal.GetLastErrorMsg()
        if vrt is None:
            raise RpcError(f"Image '{rpc.image_id}': GDAL could not write the refined VRT "
                           f"{path} ({reason or 'no reason given'}).")
        vrt.SetMetadata(rpc.to_metadata(), "RPC")
        vrt = None
        f = gdal.VSIFOpenL(tmp, "rb")
        try:
            text = gdal.VSIFReadL(1, gdal.VSIStatL(tmp).size, f).decode("utf-8")
        finally:
            gdal.VSIFCloseL(f)
    finally:
        src = None
        if gdal.VSIStatL(tmp) is not None:
            gdal.Unlink(tmp)
    if "</VRTDataset>" not in text:
        raise RpcError(f"Image '{rpc.image_id}': GDAL wrote an incomplete VRT for {path}.")
    _atomic_write(path, text)


class Staging:
    """A scratch folder inside ``folder`` for files that must appear
    together or not at all: write them to :meth:`path`, then :meth:`commit`
    moves them in; leaving the ``with`` block removes the scratch folder and
    whatever was not committed."""

    def __init__(self, folder: str):
        import tempfile
        os.makedirs(folder, exist_ok=True)
        self.folder = folder
        self.scratch = tempfile.mkdtemp(prefix=".rpcblock-", dir=folder)

    def path(self, name: str) -> str:
        return os.path.join(self.scratch, name)

    def commit(self, names) -> list:
        """Move the files ``names`` into the folder; their final paths."""
        out = []
        for name in names:
            final = os.path.join(self.folder, name)
            os.replace(self.path(name), final)
            out.append(final)
        return out

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        import shutil
        shutil.rmtree(self.scratch, ignore_errors=True)
        return False


def _atomic_write(path, text):
    """``text`` into ``path`` through a temporary file; an OSError names
    ``path`` (a failed write or close names no file by itself)."""
    tmp = path + ".part"
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise OSError(exc.errno, exc.strerror, path) from None


def _refine_chunk(ids, models, params, h_range):
    """refine_rpcs of the images ``ids``; a fit that fails is named by its
    image."""
    try:
        return refine_rpcs([models[i] for i in ids], [params[i] for i in ids], h_range)
    except np.linalg.LinAlgError:
        for image_id in ids:
            try:
                refine_rpcs([models[image_id]], [params[image_id]], h_range)
            except np.linalg.LinAlgError as exc:
                raise RpcError(f"Image '{image_id}': the refined RPC cannot be fitted "
                               f"({exc}).") from None
        raise


def export_refined(models: dict, params: dict, folder: str, sources: Optional[dict] = None,
                   h_range=None, progress=None) -> dict:
    """Refine and write every image: ``<id>_RPC.TXT`` and ``<id>.vrt`` in
    ``folder``. ``params``: image_id -> (e0..f2); ``sources``: image_id ->
    original raster path (defaults to the model's source). ``progress`` is
    called with the fraction done after every image (refined, then
    written); returning True stops with CancelledError and nothing written.
    Returns image_id -> (RefinedRpc, vrt path, txt path)."""
    from ..errors import CancelledError

    def step(k):
        if progress is not None and progress(k / (2.0 * max(len(params), 1))):
            raise CancelledError("Writing the refined RPCs was cancelled; nothing was written.")
    ids = list(params)
    for image_id in ids:
        if image_id not in models:
            raise RpcError(f"Image '{image_id}' has parameters but no RPC model.")
        if not np.all(np.isfinite(np.asarray(params[image_id], dtype=float))):
            raise RpcError(f"Image '{image_id}': a bias parameter is not finite.")
    refined = {}
    for start in range(0, len(ids), _CHUNK):
        chunk = ids[start:start + _CHUNK]
        for k in range(start, start + len(chunk)):
            step(k)
        refined.update(zip(chunk, _refine_chunk(chunk, models, params, h_range)))
    # A failure while writing leaves no file behind.
    out = {}
    with Staging(folder) as staging:
        for k, (image_id, ref) in enumerate(refined.items()):
            step(len(params) + k)
            src = (sources or {}).get(image_id, models[image_id].source)
            write_vrt(staging.path(image_id + ".vrt"), ref.model, src)
            write_rpc_txt(staging.path(image_id + "_RPC.TXT"), ref.model)
        for image_id, ref in refined.items():
            vrt, txt = staging.commit([image_id + ".vrt", image_id + "_RPC.TXT"])
            out[image_id] = (ref, vrt, txt)
    return out
