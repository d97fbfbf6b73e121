"""A seeded family of simulated blocks over the space users meet, split into
training and test draws.

Each draw picks a sensor class, a geometry (one image, nadir only, nadir +
forward, a stereo pair beside nadir scenes, three views, two dates with other
cameras), 1-4 tracks of 1-6 scenes, a relief, a DEM class (flat at the
block's mean height, or SRTM-, ASTER-, Copernicus-like errors with bias, tilt,
noise and correlation length), level-1A or level-1B vendor biases, 0-15 GCPs
in a spread, edge or clustered layout and 10-2,000 tie points. Draw ``k`` of
a split is the same on every run (its seed comes from the split and ``k``);
the training and test splits never share a seed.

Choices of the adjustment (weights, priors, thresholds) are tuned on the
training draws only; the test draws measure them. Coordinates: degrees,
metres above the WGS84 ellipsoid.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..data.block import BiasModel, Sigmas
from ..geometry.dem import Dem
from ..geometry.geodesy import metres_per_degree
from .block import (BlockSpec, CameraSpec, PassSpec, SimulatedBlock, _TrackFrame, block_extent,
                    generate, paper_layout, subset)
from .scenario import Scenario, scenario_of
from .terrain import DemSpec

SPLITS = {"train": 1, "test": 2}
GEOMETRIES = ("one image", "N", "N+F", "mixed", "N+F+B", "two dates")
DEM_CLASSES = ("flat", "srtm", "aster", "copernicus")
LAYOUTS = ("spread", "edge", "clustered")
#: Surveyed points that are not GCPs: the check points of every draw.
N_CHECK = 30
#: A-priori sigmas a user starts from (the geoposition dialog's defaults):
#: nothing in them is taken from the draw's truth.
USER_SIGMAS = Sigmas()

#: Sensor classes: cameras (name, along-track tilt in degrees, GSD in
#: metres, width in pixels).
SENSORS = {
    "TH-1-like": (("FWD", 25.0, 5.0, 4000), ("NAD", 0.0, 5.0, 4000), ("BWD", -25.0, 5.0, 4000)),
    "ZY-3-like": (("FWD", 22.0, 3.5, 4800), ("NAD", 0.0, 2.1, 8000), ("BWD", -22.0, 3.5, 4800)),
    "VHR-like": (("FWD", 15.0, 0.7, 8000), ("NAD", 0.0, 0.5, 10000), ("BWD", -15.0, 0.7, 8000)),
}


@dataclass(frozen=True)
class Draw:
    """One block of the family and how it was drawn.

    Attributes
    ----------
    split : str
        "train" or "test".
    index : int
    sensor, geometry, dem_class, layout, level : str
        The draw's classes (``level`` is "1A" or "1B": the size of the
        vendor's biases).
    n_gcp : int
    dem : DemSpec or None
        The reference DEM's errors; None for a flat DEM at the mean height.
    spec : BlockSpec
    """

    split: str
    index: int
    sensor: str
    geometry: str
    dem_class: str
    layout: str
    level: str
    n_gcp: int
    dem: Optional[DemSpec]
    spec: BlockSpec

    @property
    def name(self) -> str:
        return f"{self.split}-{self.index:03d}"

    def describe(self) -> str:
        """A short line: geometry, tracks x scenes, relief, DEM, biases, GCPs."""
        s = self.spec
        dem = "flat" if self.dem is None else (
            f"{self.dem_class} {self.dem.noise_sigma:.0f} m/{self.dem.noise_corr:.0f} m "
            f"b{self.dem.bias:+.0f}")
        return (f"{self.sensor} {self.geometry} {len(s.passes)}x{s.n_scenes} relief "
                f"{s.relief:.0f} m, {dem}, L{self.level}, {self.n_gcp} GCP {self.layout}, "
                f"{s.n_tp} tp")


def _dem_spec(rng, dem_class: str) -> Optional[DemSpec]:
    """Errors of one DEM class (metres; tilt in metres per km)."""
    if dem_class == "flat":
        return None
    tilt = tuple(rng.uniform(-0.05, 0.05, 2))
    if dem_class == "srtm":
        return DemSpec("srtm", 3.0, bias=rng.uniform(-6, 9), tilt=tilt,
                       noise_sigma=float(np.exp(rng.uniform(np.log(2.0), np.log(20.0)))),
                       noise_corr=rng.uniform(400, 1500))
    if dem_class == "aster":
        return DemSpec("aster", 1.0, bias=rng.uniform(-10, 2), tilt=tilt,
                       noise_sigma=float(np.exp(rng.uniform(np.log(4.0), np.log(30.0)))),
                       noise_corr=rng.uniform(200, 700))
    return DemSpec("copernicus", 1.0, bias=rng.uniform(-1.5, 1.5), tilt=tuple(0.2 * np.array(tilt)),
                   noise_sigma=float(rng.uniform(1.0, 4.0)), noise_corr=rng.uniform(300, 1000))


def draw(split: str, index: int) -> Draw:
    """Draw ``index`` of ``split`` ("train" or "test")."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, not {split!r}")
    rng = np.random.default_rng(np.random.SeedSequence([SPLITS[split], int(index)]))
    sensor = str(rng.choice(list(SENSORS)))
    geometry = str(rng.choice(GEOMETRIES, p=[0.1, 0.2, 0.2, 0.15, 0.2, 0.15]))
    dem_class = str(rng.choice(DEM_CLASSES, p=[0.2, 0.35, 0.25, 0.2]))
    layout = str(rng.choice(LAYOUTS, p=[0.5, 0.25, 0.25]))
    level = str(rng.choice(["1A", "1B"]))
    cams = SENSORS[sensor]
    nadir = cams[1]
    swath = nadir[2] * nadir[3]
    if geometry == "one image":
        n_tracks, n_scenes = 1, 1
    else:
        n_tracks = int(rng.integers(1, 5))
        n_scenes = int(rng.integers(1, 7))
        # Blocks of at most about 12 nadir scenes keep a draw to seconds.
        while n_tracks * n_scenes > 12:
            n_scenes -= 1
        if n_tracks * n_scenes < 2:
            n_scenes = 2
    # Adjacent tracks overlap by 10-25 % of the swath.
    step = swath * rng.uniform(0.75, 0.9)
    passes = tuple(PassSpec(f"P{k + 1}", (k - (n_tracks - 1) / 2) * step)
                   for k in range(n_tracks))
    if geometry == "two dates" and n_tracks == 1:
        passes = passes + (PassSpec("P2", swath * rng.uniform(-0.3, 0.3)),)
    relief = float(np.exp(rng.uniform(np.log(20.0), np.log(2500.0))))
    if level == "1A":
        att, drift, eph = rng.uniform(4, 15), rng.uniform(0.01, 0.05), rng.uniform(5, 30)
        cam_s, scene_s = rng.uniform(0.5, 2.0), rng.uniform(0.2, 1.0)
    else:
        att, drift, eph = rng.uniform(0.5, 2.0), rng.uniform(0.002, 0.01), rng.uniform(1, 4)
        cam_s, scene_s = rng.uniform(0.2, 0.5), rng.uniform(0.1, 0.3)
    n_gcp = int(rng.choice([0, 1, 2, 3, 4, 4, 6, 8, 10, 15]))
    n_tp = int(np.exp(rng.uniform(np.log(10.0), np.log(2000.0))))
    dem = _dem_spec(rng, dem_class)
    spec = BlockSpec(
        name=f"{split}-{index:03d}", lon=float(rng.uniform(-120, 140)),
        lat=float(rng.uniform(-45, 60)), heading=float(rng.uniform(188, 200)),
        altitude=float(rng.uniform(480e3, 700e3)),
        cameras=tuple(CameraSpec(*c) for c in cams), passes=passes, n_scenes=n_scenes,
        scene_length=float(swath * rng.uniform(0.8, 1.2)),
        scene_overlap=float(rng.uniform(0.08, 0.2)),
        attitude_sigma_arcsec=float(att), drift_sigma_arcsec_s=float(drift),
        ephemeris_sigma=float(eph), camera_sigma_arcsec=float(cam_s),
        scene_sigma_arcsec=float(scene_s), relief=relief,
        base_height=float(rng.uniform(0, 1500)),
        min_wavelength=float(max(300.0, 0.02 * swath)),
        dems=() if dem is None else (dem,), n_gcp=n_gcp + N_CHECK, n_tp=n_tp,
        n_control=n_gcp, rpc_grid=(11, 5), seed=int(rng.integers(1, 2 ** 31)))
    return Draw(split, int(index), sensor, geometry, dem_class, layout, level, n_gcp, dem, spec)


def family(split: str, n: int, start: int = 0):
    """Draws ``start`` .. ``start + n - 1`` of ``split``."""
    return [draw(split, k) for k in range(start, start + n)]


def _views(block: SimulatedBlock, geometry: str) -> SimulatedBlock:
    """The images of the draw's geometry."""
    ims = block.images
    if geometry in ("one image", "N"):
        keep = [im for im in ims if im.camera == "NAD"]
        if geometry == "one image":
            keep = keep[:1]
    elif geometry == "N+F":
        keep = [im for im in ims if im.camera in ("NAD", "FWD")]
    elif geometry == "N+F+B":
        keep = ims
    elif geometry == "mixed":
        nadir = [im for im in ims if im.camera == "NAD"]
        first = min(nadir, key=lambda im: im.image_id)
        keep = nadir + [im for im in ims if im.camera == "FWD" and im.pass_name == first.pass_name
                        and im.scene == first.scene]
    else:
        # Two dates with other cameras: the first track's nadir scenes, the
        # last track's backward scenes and every other track's nadir ones.
        last = block.spec.passes[-1].name
        keep = [im for im in ims if (im.pass_name != last and im.camera == "NAD")
                or (im.pass_name == last and im.camera == "BWD")]
    return subset(block, image_ids={im.image_id for im in keep})


def _control(block: SimulatedBlock, n: int, layout: str, rng) -> np.ndarray:
    """Boolean mask over ``block.point_id``: ``n`` surveyed points as GCPs in
    ``layout`` ("spread": the paper's layout; "edge": the points nearest the
    block's border; "clustered": the points nearest one surveyed point)."""
    mask = np.zeros(block.point_id.size, dtype=bool)
    surveyed = np.nonzero(block.role == "surveyed")[0]
    if n <= 0:
        return mask
    frame = _TrackFrame(block.spec.lon, block.spec.lat, block.spec.heading)
    a, c = frame.from_lonlat(block.true_lon[surveyed], block.true_lat[surveyed])
    along, across, _ = block_extent(block.spec)
    if layout == "spread":
        inner = (along[0] + 300.0, along[1] - 300.0), (across[0] + 300.0, across[1] - 300.0)
        chosen = paper_layout(a, c, inner[0], inner[1], n)
    elif layout == "edge":
        border = np.minimum.reduce([a - along[0], along[1] - a, c - across[0], across[1] - c])
        chosen = np.argsort(border, kind="stable")[:n]
    else:
        centre = int(rng.integers(surveyed.size))
        chosen = np.argsort(np.hypot(a - a[centre], c - c[centre]), kind="stable")[:n]
    mask[surveyed[np.asarray(chosen, int)]] = True
    return mask


def scenario(d: Draw, bias_model: BiasModel = BiasModel.AFFINE,
             sigmas: Sigmas = USER_SIGMAS) -> Scenario:
    """The draw's problem: its images, GCPs in its layout, every other
    surveyed point seen in an image a check point, its DEM (a flat one at
    the mean true height of the block's points for the "flat" class) and
    the truth."""
    block = _views(generate(d.spec), d.geometry)
    rng = np.random.default_rng(d.spec.seed + 7)
    control = _control(block, d.n_gcp, d.layout, rng)
    measured = set(block.measurements.point_id.tolist())
    surveyed = block.role == "surveyed"
    ctl = {p: (block.survey_lon[k], block.survey_lat[k], block.survey_h[k])
           for k, p in enumerate(block.point_id) if control[k] and p in measured}
    chk = {p: (block.survey_lon[k], block.survey_lat[k], block.survey_h[k])
           for k, p in enumerate(block.point_id) if surveyed[k] and not control[k]
           and p in measured}
    if d.dem is None:
        # The mean over the points the scenario keeps (those in two images
        # or more, and the surveyed ones).
        views = Counter(block.measurements.point_id.tolist())
        kept = [p for p, n in views.items() if n >= 2 or p in ctl or p in chk]
        seen = np.isin(block.point_id, kept)
        h0 = float(np.mean(block.true_h[seen]))
        lon0, lat0 = block.spec.lon, block.spec.lat
        along, across, _ = block_extent(block.spec)
        half = 2 * max(along[1], across[1]) + 5000.0
        mx, my = metres_per_degree(lat0)
        step = 0.001
        nx, ny = int(2 * half / mx / step) + 2, int(2 * half / my / step) + 2
        gt = (lon0 - half / mx, step, 0.0, lat0 + half / my, 0.0, -step)
        dem = Dem(heights=np.full((ny, nx), h0), geotransform=gt, crs_wkt="", path="flat")
    else:
        z, gt, _ = block.dems[d.dem.name]
        dem = Dem(heights=z, geotransform=gt, crs_wkt="", path=d.dem.name)
    return scenario_of(block, ctl, chk, dem, bias_model, sigmas)


__all__ = ["Draw", "draw", "family", "scenario", "GEOMETRIES", "DEM_CLASSES", "LAYOUTS"]
