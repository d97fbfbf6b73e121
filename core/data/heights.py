"""Units and datums of the surveyed heights against the DEM.

GCP heights and DEM heights must both be metres above the WGS84 ellipsoid.
Two mix-ups are common and leave a run that converges to wrong heights:
heights in feet (one of the two 3.28 times the other), and heights above a
geoid read as ellipsoidal (the two differ by the local geoid undulation,
tens of metres in most places). :func:`check_survey_heights` compares the
GCPs with the DEM under them and names the setting that fixes each.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from ..errors import DemError
from ..geometry.dem import VerticalReference, geoid_undulation

#: Metres per unit of the height units (HEIGHT_UNITS order).
METRE, FOOT, US_SURVEY_FOOT = 1.0, 0.3048, 1200.0 / 3937.0
HEIGHT_UNITS = (METRE, FOOT, US_SURVEY_FOOT)
#: GCP heights that differ from the DEM by more than this many DEM sigmas
#: (and GCP_DEM_MIN metres) in the median point to units or the datum.
GCP_DEM_SIGMAS = 5.0
GCP_DEM_MIN = 10.0
#: A median difference within this many metres, or this share, of the
#: local geoid undulation is taken for a datum mix-up ...
GEOID_TOLERANCE_M = 1.5
GEOID_TOLERANCE_SHARE = 0.2
#: ... where the undulation is at least this large (metres); smaller ones
#: cannot be told from a DEM offset.
GEOID_MIN_M = 3.0


@dataclass(frozen=True)
class HeightCheck:
    """What :func:`check_survey_heights` found: errors (the run must not go
    on: each names the setting to change) and warnings."""

    errors: Tuple[str, ...] = ()
    warnings: Tuple[str, ...] = ()


def local_undulation(lon, lat) -> Tuple[Optional[np.ndarray], str]:
    """The geoid undulation (metres) at ``lon, lat`` (degrees) and the
    geoid's name: EGM2008 where PROJ has its grid, else EGM96; (None, "")
    when PROJ has neither (the datum check then cannot be made)."""
    for ref in (VerticalReference.EGM2008, VerticalReference.EGM96):
        try:
            return geoid_undulation(lon, lat, ref), ref.name
        except DemError:
            continue
    return None, ""


def check_survey_heights(control: dict, dem, sigma_dem: float, dem_stated: bool = False,
                         survey_stated: bool = False) -> HeightCheck:
    """Compare the GCP heights with the DEM under them.

    Parameters
    ----------
    control : dict point_id -> (lon, lat, h)
        Degrees, metres above the WGS84 ellipsoid (as read and converted).
    dem : Dem
        Heights in metres above the WGS84 ellipsoid (as read and converted).
    sigma_dem : float
        The DEM's height sigma (metres).
    dem_stated, survey_stated : bool
        Whether the DEM's and the GCPs' vertical datum was stated (chosen
        in DEM_VERTICAL / GCP_VERTICAL, or read from a vertical CRS) rather
        than assumed ellipsoidal. A geoid-sized difference is an error
        unless both were stated (then a warning: the user said so).

    Returns
    -------
    HeightCheck
        Errors: heights that look like feet (GCPs or DEM: set GCP_HEIGHT_UNIT
        or DEM_HEIGHT_UNIT), a median difference of about the local geoid
        undulation (set GCP_VERTICAL or DEM_VERTICAL). Warnings: other
        differences far beyond ``sigma_dem``, and that the datum could not be
        checked when PROJ has no geoid grid.
    """
    if not control:
        return HeightCheck()
    xyz = np.array(list(control.values()), dtype=float)
    hd = dem.sample(xyz[:, 0], xyz[:, 1])
    ok = np.isfinite(hd)
    if not ok.any():
        return HeightCheck()
    hg, hdem = xyz[ok, 2], hd[ok]
    d = hg - hdem
    med = float(np.median(d))
    n = int(ok.sum())
    spread = float(np.median(np.abs(d - med))) + 1e-9
    head = f"The GCP heights differ from the DEM by a median {med:+.1f} m over {n} GCPs"
    far = abs(med) > max(GCP_DEM_SIGMAS * sigma_dem, GCP_DEM_MIN)

    def fits(a, b):
        # Heights a and b agree (median absolute difference) much better
        # than GCPs and DEM do as given.
        return float(np.median(np.abs(a - b))) < 0.5 * spread

    if far and n >= 3 and fits(hg * FOOT, hdem):
        return HeightCheck(errors=(
            f"{head}: the GCP heights look like feet (3.28 times the DEM's). Set "
            "GCP_HEIGHT_UNIT (GCP and check point height unit) to feet, or give the heights in "
            "metres.",))
    if far and n >= 3 and fits(hg, hdem * FOOT):
        return HeightCheck(errors=(
            f"{head}: the DEM's heights look like feet (3.28 times the GCP heights). Set "
            "DEM_HEIGHT_UNIT (DEM height unit) to feet, or give a DEM in metres.",))
    N, geoid = local_undulation(xyz[ok, 0], xyz[ok, 1])
    if N is not None:
        n_med = float(np.median(N))
        tol = max(GEOID_TOLERANCE_M, GEOID_TOLERANCE_SHARE * abs(n_med))
        if abs(n_med) >= GEOID_MIN_M and min(abs(med + n_med), abs(med - n_med)) <= tol:
            if abs(med + n_med) <= tol:
                cause = ("the GCP heights look like heights above the geoid (orthometric, "
                         "'above sea level'), where they must be above the WGS84 ellipsoid. Set "
                         "GCP_VERTICAL (GCP and check point heights are referenced to) to the "
                         "geoid, or give the GCP layer a compound CRS with its geoid (e.g. "
                         "EPSG:4326+5773 for EGM96); or, if the GCPs are ellipsoidal and the "
                         "DEM is not, set DEM_VERTICAL")
            else:
                cause = ("the DEM's heights look like heights above the geoid read as "
                         "ellipsoidal. Set DEM_VERTICAL (DEM heights are referenced to) to the "
                         "geoid (EGM96 for SRTM and ASTER GDEM, EGM2008 for the Copernicus DEM); "
                         "or, if the DEM is ellipsoidal and the GCPs are not, set GCP_VERTICAL")
            text = (f"{head}, about the local {geoid} geoid undulation ({n_med:+.1f} m): {cause}.")
            if dem_stated and survey_stated:
                return HeightCheck(warnings=(
                    text + " Both datums were stated, so the run goes on: check them.",))
            return HeightCheck(errors=(text,))
    if not far:
        return HeightCheck()
    if N is None and abs(med) < 120.0:
        cause = ("a vertical datum mix-up: a geoid DEM read as ellipsoidal (set DEM_VERTICAL) "
                 "or GCP heights above a geoid (set GCP_VERTICAL); PROJ has no geoid grid to "
                 "tell which")
    else:
        cause = "the units or the height field of the GCPs, or the DEM itself"
    return HeightCheck(warnings=(
        f"{head}, far beyond DEM_SIGMA ({sigma_dem:g} m). Likely cause: {cause}.",))
