"""Intake policy: what happens to the anomalies real datasets carry.

Every anomaly has a case, an action, a count and the first ids involved
(:class:`Anomaly`). The data that remain form a consistent block for
:func:`block.build_problem`; what was left out keeps a status, so the outputs
can list it. The cases and their actions:

========================================================  ==========================
case                                                      action
========================================================  ==========================
identical duplicate rows (same point, image and pixel)    one kept
conflicting duplicates (same point and image, other px)   all excluded
measurements of images not given                          ignored (error if none is)
measurement outside the raster, inside the RPC domain     used
measurement outside the RPC domain (in ground space)     excluded
tie point measured in one image                           excluded
GCP or check point without a measurement                  ignored
check point measured in one image                         placed on the DEM
image without a measurement                               left out
========================================================  ==========================

Errors remain errors: a point that is both GCP and check point, non-finite
coordinates, no usable measurement at all. With ``strict`` every anomaly is
an error, for pipelines that must not go on with altered data.

A measurement is inside the RPC's domain when its pixel, localised at
HEIGHT_OFF, lands within DOMAIN_LIMIT of the RPC's ground normalisation (lon,
lat offsets and scales: :meth:`RpcModel.pixels_outside_domain`); the image
normalisation is not a domain, crop RPCs put their raster far beyond it.

Pixels are in the RPC convention (centre of the first pixel = (0, 0)).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Dict, Tuple

import numpy as np

from ..errors import MeasurementError
from ..geometry.rpc import DOMAIN_LIMIT, RpcModel
from ..grouping import rows_by_value
from .measurements import Measurements

#: Pixel coordinates that differ by less than this are the same measurement
#: (pixels): rows written twice by a tool, possibly through a decimal text.
SAME_PIXEL = 1e-6
#: How many ids a message names.
FIRST = 5

#: Statuses of measurements and points in the outputs.
USED = "used"
USED_OUTSIDE = "used: outside the raster"
EXCLUDED_DUPLICATE = "excluded: conflicting duplicate"
DROPPED_DUPLICATE = "dropped: identical duplicate"
IGNORED_IMAGE = "ignored: image not given"
EXCLUDED_DOMAIN = "excluded: outside the RPC domain"
EXCLUDED_ONE_VIEW = "excluded: tie point in one image"
IGNORED_NO_MEASUREMENT = "ignored: no measurement"
ADJUSTED = "adjusted"
ONE_VIEW_ON_DEM = "adjusted: one image, height from the DEM"


@dataclass(frozen=True)
class Anomaly:
    """One class of data anomaly found on intake.

    Attributes
    ----------
    case : str
        What was found, e.g. "identical duplicate rows".
    action : str
        What was done, e.g. "one kept".
    count : int
        How many rows, points or images it concerns.
    first : tuple of str
        The first ids (points, images or "point@image" pairs) concerned.
    """

    case: str
    action: str
    count: int
    first: Tuple[str, ...]

    def message(self) -> str:
        more = f" and {self.count - len(self.first)} more" if self.count > len(self.first) else ""
        return f"{self.case}: {self.count} ({', '.join(self.first)}{more}); {self.action}."


@dataclass(frozen=True, eq=False)
class Intake:
    """The usable part of the inputs and what was done to the rest.

    Attributes
    ----------
    models : dict image_id -> RpcModel
        Images with at least one usable measurement.
    meas : Measurements
        Usable measurements (pixels, RPC convention).
    control, check : dict point_id -> (lon, lat, h)
        GCPs and check points with a usable measurement (degrees, metres
        above the WGS84 ellipsoid).
    anomalies : tuple of Anomaly
    source : Measurements
        Every row given, for the outputs.
    status : ndarray of str, shape (len(source),)
        Status of every row given (``USED``, ``USED_OUTSIDE``, an
        ``EXCLUDED_*``, ``DROPPED_*`` or ``IGNORED_*``).
    ignored_points : dict point_id -> (role, (lon, lat, h), status)
        Surveyed points left out, role "control" or "check".
    one_view_checks : tuple of str
        Check points measured in one image (placed on the DEM).
    left_out_images : tuple of str
        Images given without any usable measurement.
    """

    models: Dict[str, RpcModel]
    meas: Measurements
    control: dict
    check: dict
    anomalies: Tuple[Anomaly, ...]
    source: Measurements
    status: np.ndarray
    ignored_points: dict
    one_view_checks: Tuple[str, ...]
    left_out_images: Tuple[str, ...]

    def warnings(self):
        """One message per anomaly."""
        return [a.message() for a in self.anomalies]

    def row_status(self):
        """Row number in the user's table -> status."""
        return dict(zip(self.source.row.tolist(), self.status.tolist()))


_INTEGER_TEXT = re.compile(r"^([+-]?\d+)\.0*$")


def canonical_id(value) -> str:
    """A point or image id as text, with the decimal zeros of a number read as
    real ("1.0" -> "1"), so that ids from a numeric column match the same ids
    written as text elsewhere."""
    if value is None:
        return ""
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    text = str(value).strip()
    m = _INTEGER_TEXT.match(text)
    return m.group(1) if m else text


#: Surveyed points whose projection lies this far outside the RPC's
#: normalised domain are not where the image is: wrong CRS or coordinates.
FAR_OUTSIDE = 3.0
#: Columns are taken as swapped when the swapped pixels lie this many times
#: closer to the surveyed points' projections than the given ones, and the
#: given ones lie at least SWAP_MIN_PX off.
SWAP_RATIO = 10.0
SWAP_MIN_PX = 50.0


def check_coordinates(label, table):
    """Refuse surveyed coordinates outside the globe (degrees): latitudes
    beyond ±90 (lon and lat swapped, or a projected CRS read as degrees),
    longitudes beyond ±360, non-finite values; the message names the point."""
    for p, (lon, lat, h) in table.items():
        if not (np.isfinite(lon) and np.isfinite(lat) and np.isfinite(h)):
            raise MeasurementError(f"{label} '{p}' has a non-finite coordinate or height "
                                   f"({lon}, {lat}, {h}).")
        if abs(lat) > 90.0:
            raise MeasurementError(
                f"{label} '{p}': latitude {lat:.6g} is outside ±90 degrees. Are longitude and "
                "latitude swapped, or is the layer's CRS not the one its coordinates are in?")
        if abs(lon) > 360.0:
            raise MeasurementError(f"{label} '{p}': longitude {lon:.6g} is outside ±360 degrees; "
                                   "check the layer's CRS.")


def check_surveyed_projections(models, meas, status, control, check):
    """Compare the measurements of GCPs and check points with their surveyed
    positions projected through the RPCs (pixels, RPC convention).

    Raises MeasurementError when a surveyed point projects far outside the
    RPC domain of an image that measures it (FAR_OUTSIDE), or when the sample
    and line columns look swapped (SWAP_RATIO): the given pixels far off,
    the same pixels with sample and line exchanged close.
    """
    surveyed = dict(control, **check)
    usable = (status == USED) | (status == USED_OUTSIDE)
    rows = np.nonzero(usable & np.isin(meas.point_id, list(surveyed)))[0]
    if not rows.size:
        return
    d_given, d_swapped = [], []
    for img in sorted(set(meas.image_id[rows].tolist())):
        rpc = models[img]
        sel = rows[meas.image_id[rows] == img]
        xyz = np.array([surveyed[p] for p in meas.point_id[sel].tolist()], dtype=float)
        excess = rpc.domain_excess(xyz[:, 0], xyz[:, 1], xyz[:, 2])
        far = np.nonzero(excess > FAR_OUTSIDE)[0]
        if far.size:
            k = sel[far[0]]
            raise MeasurementError(
                f"Surveyed point '{meas.point_id[k]}' ({xyz[far[0], 0]:.6f}, "
                f"{xyz[far[0], 1]:.6f}) is far outside image '{img}', which measures it: check "
                "its coordinates and the layer's CRS" + (f" ({far.size - 1} more such points)"
                                                         if far.size > 1 else "") + ".")
        s, l = rpc.project(xyz[:, 0], xyz[:, 1], xyz[:, 2])
        d_given += np.hypot(meas.sample[sel] - s, meas.line[sel] - l).tolist()
        d_swapped += np.hypot(meas.line[sel] - s, meas.sample[sel] - l).tolist()
    if len(d_given) >= 3:
        given, swapped = float(np.median(d_given)), float(np.median(d_swapped))
        if given > SWAP_MIN_PX and swapped * SWAP_RATIO < given:
            raise MeasurementError(
                f"The sample and line columns look swapped: the GCPs and check points lie a "
                f"median {given:.0f} px from where their surveyed positions project, and "
                f"{swapped:.1f} px with sample and line exchanged. Check SAMPLE_FIELD and "
                "LINE_FIELD.")


def _canonical_ids(values) -> np.ndarray:
    """canonical_id of every value (a str array), computed once per distinct
    value."""
    values = np.asarray(values)
    if values.dtype == object:
        values = values.astype(str)
    unique, inverse = np.unique(values, return_inverse=True)
    canon = np.array([canonical_id(v) for v in unique.tolist()], dtype=object).astype(str)
    return canon[inverse] if unique.size else np.array([], dtype=str)


def admit(models: Dict[str, RpcModel], meas: Measurements, control=None, check=None,
          strict: bool = False) -> Intake:
    """Apply the intake policy (module docstring) to the inputs.

    Parameters
    ----------
    models : dict image_id -> RpcModel
    meas : Measurements
        May hold duplicated (point, image) pairs (``allow_duplicates``).
    control, check : dict point_id -> (lon, lat, h), optional
        Degrees, metres above the WGS84 ellipsoid.
    strict : bool
        Raise on the first anomaly class instead of going on.

    Raises
    ------
    MeasurementError
        When no measurement belongs to a given image, nothing usable is left,
        a point is both GCP and check point, or (``strict``) on any anomaly;
        the message names the points and images.
    """
    control = {canonical_id(k): v for k, v in (control or {}).items()}
    check = {canonical_id(k): v for k, v in (check or {}).items()}
    for label, table in (("GCP", control), ("Check point", check)):
        check_coordinates(label, table)
    both = sorted(set(control) & set(check))
    if both:
        raise MeasurementError(f"Point '{both[0]}' is both a GCP and a check point"
                               + (f" (and {len(both) - 1} more)" if len(both) > 1 else "") + ".")
    pid = _canonical_ids(meas.point_id)
    iid = _canonical_ids(meas.image_id)
    source = Measurements(point_id=pid, image_id=iid, sample=meas.sample, line=meas.line,
                          row=meas.row)
    m = len(source)
    status = np.full(m, USED, dtype=object)
    anomalies = []

    def note(case, action, ids):
        ids = list(dict.fromkeys(ids))
        if ids:
            anomalies.append(Anomaly(case, action, len(ids), tuple(ids[:FIRST])))

    def pair(k):
        return f"{pid[k]}@{iid[k]}"

    # Images not given (the user passed a subset).
    given = np.array([i in models for i in iid.tolist()], dtype=bool)
    if not given.any():
        raise MeasurementError(
            "No measurement refers to an input image: the measurements name image(s) "
            f"{', '.join(sorted(set(iid.tolist()))[:FIRST])}, the inputs are "
            f"{', '.join(sorted(models)[:FIRST])}. Image ids are the raster file base names.")
    status[~given] = IGNORED_IMAGE
    lost = sorted(set(iid[~given].tolist()))
    if lost:
        anomalies.append(Anomaly(
            "measurements of images not given", f"their {int((~given).sum())} rows ignored",
            len(lost), tuple(lost[:FIRST])))

    # Duplicated (point, image) pairs.
    # One integer per (point, image) pair (np.unique codes), sorted.
    _, pcode = np.unique(pid, return_inverse=True)
    image_codes, icode = np.unique(iid, return_inverse=True)
    key = pcode.astype(np.int64) * (int(icode.max()) + 1 if m else 1) + icode
    order = np.argsort(key, kind="stable")
    ks = key[order]
    starts = np.nonzero(np.r_[True, ks[1:] != ks[:-1]])[0]
    sizes = np.diff(np.r_[starts, m])
    identical, conflicting = [], []
    for s0, n in zip(starts[sizes > 1], sizes[sizes > 1]):
        rows = order[s0:s0 + n]
        if not given[rows[0]]:
            continue
        ds = np.ptp(source.sample[rows]) if n > 1 else 0.0
        dl = np.ptp(source.line[rows]) if n > 1 else 0.0
        if max(ds, dl) < SAME_PIXEL:
            status[rows[1:]] = DROPPED_DUPLICATE
            identical.append(pair(rows[0]))
        else:
            status[rows] = EXCLUDED_DUPLICATE
            conflicting.append(pair(rows[0]))
    note("identical duplicate rows (point@image)", "one row of each kept", identical)
    note("conflicting duplicates (point@image measured twice at different pixels)",
         "all their rows excluded", conflicting)

    # Outside the raster, outside the RPC's domain.
    outside, beyond = [], []
    used_now = status == USED
    for img, sel in zip(image_codes.tolist(), rows_by_value(icode, image_codes.size)):
        rpc = models.get(img)
        if rpc is None:
            continue
        sel = sel[used_now[sel]]
        if not sel.size:
            continue
        s, l = source.sample[sel], source.line[sel]
        far = rpc.pixels_outside_domain(s, l)
        status[sel[far]] = EXCLUDED_DOMAIN
        beyond += [pair(k) for k in sel[far]]
        if rpc.width is not None and rpc.height is not None:
            # The raster spans -0.5 .. size - 0.5 in the RPC convention.
            off = ~far & ((s < -0.5) | (s > rpc.width - 0.5) | (l < -0.5) |
                          (l > rpc.height - 0.5))
            status[sel[off]] = USED_OUTSIDE
            outside += [pair(k) for k in sel[off]]
    note("measurements outside the raster but inside the RPC's domain (point@image)",
         "used", outside)
    note(f"measurements outside the RPC's domain (their ground position at HEIGHT_OFF "
         f"normalised beyond {DOMAIN_LIMIT:g} in longitude or latitude, or none found; "
         "point@image)", "excluded", beyond)

    # Points: tie points need two images; surveyed points need one.
    usable = (status == USED) | (status == USED_OUTSIDE)
    ids_used, counts = np.unique(pid[usable], return_counts=True)
    n_views = dict(zip(ids_used.tolist(), counts.tolist()))
    lonely = [p for p, c in n_views.items() if c < 2 and p not in control and p not in check]
    if lonely:
        drop = np.isin(pid, lonely) & usable
        status[drop] = EXCLUDED_ONE_VIEW
        usable &= ~drop
    note("tie points measured in one image", "excluded", lonely)
    ignored = {}
    for label, table, role in (("GCPs", control, "control"), ("check points", check, "check")):
        none = sorted(p for p in table if p not in n_views)
        for p in none:
            ignored[p] = (role, tuple(table[p]), IGNORED_NO_MEASUREMENT)
        note(f"{label} without a measurement in the given images", "ignored", none)
    one_view = sorted(p for p in check if n_views.get(p) == 1)
    note("check points measured in one image", "placed on the DEM (height_source 'dem')",
         one_view)
    kept_images = set(iid[usable].tolist())
    left_out = sorted(i for i in models if i not in kept_images)
    note("images without a usable measurement", "left out (no refined RPC written)", left_out)

    check_surveyed_projections(models, source, status, control, check)
    if strict and anomalies:
        raise MeasurementError("Strict intake: " + " ".join(a.message() for a in anomalies))
    if not usable.any():
        raise MeasurementError("No usable measurement is left: "
                               + " ".join(a.message() for a in anomalies))
    kept = Measurements(point_id=pid[usable], image_id=iid[usable],
                        sample=source.sample[usable], line=source.line[usable],
                        row=source.row[usable])
    return Intake(models={i: models[i] for i in models if i in kept_images}, meas=kept,
                  control={p: v for p, v in control.items() if p in n_views},
                  check={p: v for p, v in check.items() if p in n_views},
                  anomalies=tuple(anomalies), source=source, status=status.astype(str),
                  ignored_points=ignored, one_view_checks=tuple(one_view),
                  left_out_images=tuple(left_out))
