"""Adjustment problems made from a simulated block (for tests, the Table 4
script and block planning): GCP layout, DEM choice, truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.block import BiasModel, Problem, Sigmas, build_problem
from ..geometry.dem import Dem
from .block import SimulatedBlock, select_control


@dataclass(eq=False)
class Scenario:
    """A problem, its DEM and the truth of every point of the problem.

    ``truth`` is (P, 3): lon, lat (degrees), h (metres above the ellipsoid),
    aligned with ``problem.point_ids``.
    """

    problem: Problem
    dem: Dem
    truth: np.ndarray


def make_scenario(block: SimulatedBlock, n_control: int, dem_name: str = "srtm_like",
                  bias_model: BiasModel = BiasModel.AFFINE, sigmas: Sigmas = None) -> Scenario:
    """GCPs in the paper's layout (``n_control`` of them, 0 = free network),
    every other surveyed point a check point, the named DEM."""
    control = select_control(block, n_control)
    surveyed = block.role == "surveyed"
    ctl = {p: (block.survey_lon[k], block.survey_lat[k], block.survey_h[k])
           for k, p in enumerate(block.point_id) if control[k]}
    chk = {p: (block.survey_lon[k], block.survey_lat[k], block.survey_h[k])
           for k, p in enumerate(block.point_id) if surveyed[k] and not control[k]}
    z, gt, _ = block.dems[dem_name]
    dem = Dem(heights=z, geotransform=gt, crs_wkt="", path=dem_name)
    if sigmas is None:
        dem_rms = float(np.sqrt(np.nanmean((dem.sample(block.true_lon, block.true_lat)
                                            - block.true_h) ** 2)))
        sigmas = Sigmas(image_tp=block.spec.image_sigma_tp, image_gcp=block.spec.image_sigma_gcp,
                        gcp_plane=max(block.spec.gcp_sigma_plane, 0.01),
                        gcp_height=max(block.spec.gcp_sigma_height, 0.01), dem=dem_rms)
    return scenario_of(block, ctl, chk, dem, bias_model, sigmas)


def scenario_of(block: SimulatedBlock, ctl: dict, chk: dict, dem: Dem,
                bias_model: BiasModel, sigmas: Sigmas) -> Scenario:
    """The scenario of ``block`` with the GCPs ``ctl`` and check points
    ``chk`` (point_id -> surveyed lon, lat in degrees, h in metres above the
    ellipsoid) and ``dem``: tie points measured in one image only are left
    out (they tie nothing; surveyed points may be), and so are check points
    without a measurement."""
    from ..data.measurements import Measurements
    m = block.measurements
    counts = {}
    for p in m.point_id.tolist():
        counts[p] = counts.get(p, 0) + 1
    keep = np.array([counts[p] >= 2 or p in ctl or p in chk for p in m.point_id.tolist()])
    meas = Measurements(point_id=m.point_id[keep], image_id=m.image_id[keep],
                        sample=m.sample[keep], line=m.line[keep], row=m.row[keep])
    present = set(meas.point_id.tolist())
    chk = {k: v for k, v in chk.items() if k in present}
    problem = build_problem(block.rpcs_of(meas.images), meas, ctl, chk, bias_model, sigmas)
    index = {p: k for k, p in enumerate(block.point_id.tolist())}
    k = np.array([index[p] for p in problem.point_ids.tolist()])
    truth = np.stack([block.true_lon[k], block.true_lat[k], block.true_h[k]], axis=1)
    return Scenario(problem=problem, dem=dem, truth=truth)
