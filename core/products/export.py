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
  range, and the fit error is reported.

Writers: a GDAL ``_RPC.TXT`` sidecar and a VRT that points at the original
raster and carries the refined RPCs in its RPC metadata domain.
"""

from __future__ import annotations

import contextlib
import os
import re
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from ..errors import RpcError
from ..geometry import detmath as dm
from ..geometry.rpc import COEFF_KEYS, RpcModel, _terms, fit_rational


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
        ellipsoid): points between the nodes of the re-fit's grid.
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


def _grid(rpc, n_xy=15, n_h=7, offset=False, h_range=None):
    """Ground points (lon, lat, h) covering the image and height range, from the
    original RPC's localisation."""
    w = rpc.width if rpc.width else 2 * rpc.samp_off + 1
    ht = rpc.height if rpc.height else 2 * rpc.line_off + 1
    s = np.linspace(0, w - 1, n_xy)
    l = np.linspace(0, ht - 1, n_xy)
    lo, hi = h_range if h_range else (rpc.height_off - abs(rpc.height_scale),
                                      rpc.height_off + abs(rpc.height_scale))
    h = np.linspace(lo, hi, n_h)
    if offset:
        s, l, h = 0.5 * (s[:-1] + s[1:]), 0.5 * (l[:-1] + l[1:]), 0.5 * (h[:-1] + h[1:])
    S, L, H = (v.ravel() for v in np.meshgrid(s, l, h, indexing="ij"))
    loc = rpc.localize(S, L, H)
    ok = loc.converged
    return loc.lon[ok], loc.lat[ok], H[ok]


def refine_rpc(rpc: RpcModel, params, h_range=None) -> RefinedRpc:
    """Fold the affine correction ``params`` (e0..f2, pixels and pixels per
    pixel) into ``rpc``; see the module docstring."""
    e0, e1, e2, f0, f1, f2 = (float(v) for v in params)
    F = np.array([[1 + e1, e2], [f1, 1 + f2]])
    if abs(np.linalg.det(F)) < 1e-6:
        raise RpcError(f"Image '{rpc.image_id}': the bias correction is singular "
                       "(1 + e1)(1 + f2) - e2 f1 = 0; it cannot be folded into RPCs.")
    # (s', l') = F ((s, l) + pre): the shift before the linear map.
    s_pre, l_pre = (float(v) for v in np.linalg.solve(F, [e0, f0]))
    target = corrected_projection(rpc, params)
    if e2 == 0.0 and f1 == 0.0:
        model = replace(rpc, samp_off=(rpc.samp_off + s_pre) * (1 + e1),
                        samp_scale=rpc.samp_scale * (1 + e1),
                        line_off=(rpc.line_off + l_pre) * (1 + f2),
                        line_scale=rpc.line_scale * (1 + f2))
        method = "offsets"
    elif np.array_equal(rpc.samp_den, rpc.line_den):
        # s' = a (SS ns/d + SO + s_pre) + b (LS nl/d + LO + l_pre) = (num')/d with the
        # same denominator; then renormalise with new offsets and scales.
        d = rpc.samp_den
        rows = []
        for a, b in (F[0], F[1]):
            const = a * (rpc.samp_off + s_pre) + b * (rpc.line_off + l_pre)
            rows.append((a * rpc.samp_scale * rpc.samp_num + b * rpc.line_scale * rpc.line_num
                         + const * d))
        s_scale, l_scale = rpc.samp_scale, rpc.line_scale
        s_off = F[0, 0] * (rpc.samp_off + s_pre) + F[0, 1] * (rpc.line_off + l_pre)
        l_off = F[1, 0] * (rpc.samp_off + s_pre) + F[1, 1] * (rpc.line_off + l_pre)
        sn = (rows[0] - s_off * d) / s_scale
        ln = (rows[1] - l_off * d) / l_scale
        model = replace(rpc, samp_off=s_off, line_off=l_off, samp_num=sn, line_num=ln,
                        samp_den=d.copy(), line_den=d.copy())
        method = "numerators"
    else:
        lon, lat, h = _grid(rpc, 21, 9, h_range=h_range)
        s, l = target(lon, lat, h)
        T = _terms((lon - rpc.lon_off) / rpc.lon_scale, (lat - rpc.lat_off) / rpc.lat_scale,
                   (h - rpc.height_off) / rpc.height_scale)
        s_off, l_off = rpc.samp_off + e0, rpc.line_off + f0
        sn, sd = fit_rational(T, (s - s_off) / rpc.samp_scale, ridge=1e-9)
        ln, ld = fit_rational(T, (l - l_off) / rpc.line_scale, ridge=1e-9)
        model = replace(rpc, samp_off=s_off, line_off=l_off, samp_num=sn, samp_den=sd,
                        line_num=ln, line_den=ld)
        method = "refit"
    lon, lat, h = _grid(rpc, 16, 8, offset=True, h_range=h_range)
    ts, tl = target(lon, lat, h)
    ms, ml = model.project(lon, lat, h)
    err = dm.hypot(ms - ts, ml - tl)
    return RefinedRpc(model=model, method=method, max_error=float(err.max()),
                      rms_error=float(np.sqrt(np.mean(err ** 2))))


def write_rpc_txt(path: str, rpc: RpcModel) -> None:
    """GDAL's ``_RPC.TXT`` sidecar format (``KEY: value`` lines, coefficients
    ``LINE_NUM_COEFF_1`` ... ``_20``), full precision."""
    md = rpc.to_metadata()
    lines = [f"{k}: {md[k]}" for k in ("LINE_OFF", "SAMP_OFF", "LAT_OFF", "LONG_OFF", "HEIGHT_OFF",
                                          "LINE_SCALE", "SAMP_SCALE", "LAT_SCALE", "LONG_SCALE",
                                          "HEIGHT_SCALE")]
    for key, arr in zip(COEFF_KEYS, (rpc.line_num, rpc.line_den, rpc.samp_num, rpc.samp_den)):
        lines += [f"{key}_{i + 1}: {float(v)!r}" for i, v in enumerate(arr)]
    _atomic_write(path, "\n".join(lines) + "\n")


def write_vrt(path: str, rpc: RpcModel, source: str) -> None:
    """A VRT over ``source`` (every band, same size) carrying ``rpc`` in its RPC
    metadata domain; GDAL, QGIS and ``gdalwarp -rpc`` read it."""
    from osgeo import gdal

    gdal.UseExceptions()
    try:
        src = gdal.Open(source)
    except RuntimeError as exc:
        raise RpcError(f"Image '{rpc.image_id}': cannot open the original raster {source} "
                       f"({exc}).") from None
    tmp = path + ".part.vrt"
    try:
        vrt = gdal.Translate(tmp, src, format="VRT")
    except RuntimeError as exc:
        vrt, reason = None, str(exc)
    else:
        reason = gdal.GetLastErrorMsg()
    if vrt is None:
        # GDAL returns no dataset (or raises) when it cannot create the
        # file: a full disk, a folder it may not write.
        raise RpcError(f"Image '{rpc.image_id}': GDAL could not write the refined VRT {path}"
                       f" ({reason or 'no reason given'}).")
    vrt.SetMetadata(rpc.to_metadata(), "RPC")
    vrt.FlushCache()
    vrt = None
    src = None
    with open(tmp, encoding="utf-8") as f:
        text = f.read()
    os.remove(tmp)
    if "</VRTDataset>" not in text:
        raise RpcError(f"Image '{rpc.image_id}': GDAL wrote an incomplete VRT for {path} "
                       "(a full disk?).")
    # Absolute source paths: the output folder is usually not next to the
    # originals, and the VRT must keep working when moved.
    base = os.path.dirname(os.path.abspath(tmp))

    def absolute(match):
        name = match.group(1)
        return f'<SourceFilename relativeToVRT="0">{os.path.normpath(os.path.join(base, name))}<'
    text = re.sub(r'<SourceFilename relativeToVRT="1">([^<]*)<', absolute, text)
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
    refined = {}
    for k, (image_id, p) in enumerate(params.items()):
        step(k)
        if image_id not in models:
            raise RpcError(f"Image '{image_id}' has parameters but no RPC model.")
        if not np.all(np.isfinite(np.asarray(p, dtype=float))):
            raise RpcError(f"Image '{image_id}': a bias parameter is not finite.")
        try:
            refined[image_id] = refine_rpc(models[image_id], p, h_range)
        except np.linalg.LinAlgError as exc:
            raise RpcError(f"Image '{image_id}': the refined RPC cannot be fitted ({exc}).") \
                from None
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
