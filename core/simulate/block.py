"""Simulated image blocks: passes of a three-line camera over a terrain, vendor
RPCs with realistic biases, reference DEMs, GCPs and tie points.

Units: angles in degrees unless a name ends in ``_arcsec``; lengths in metres;
heights in metres above the WGS84 ellipsoid; pixels in the RPC convention
(centre of the first pixel = (0, 0)).
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass, field, replace
from typing import Dict, List, Tuple

import numpy as np

from ..data.measurements import Measurements
from ..geometry import detmath as dm
from ..geometry.geodesy import metres_per_degree
from ..geometry.rpc import RpcModel
from .camera import Attitude, Orbit, PushbroomCamera, ground_angle, ifov_for_gsd, local_radius
from .rpcfit import fit_rpc
from .terrain import DemSpec, Terrain, sample_dem

ARCSEC = np.pi / (180 * 3600)   #: radians per arc second


@dataclass(frozen=True)
class CameraSpec:
    """One camera of the (three-line) instrument.

    ``tilt``: along-track view angle (degrees, forward positive); ``gsd``:
    metres at the image centre; ``width``: detectors per line.
    """

    name: str
    tilt: float
    gsd: float
    width: int


@dataclass(frozen=True)
class PassSpec:
    """One pass (orbit) over the block. The ground track runs ``cross_offset``
    metres to the right of the block's centre line and the cameras point
    across track at the line ``look_offset`` metres to the right of it (0:
    every pass images the same strip, as in the presets)."""

    name: str
    cross_offset: float = 0.0
    look_offset: float = 0.0


@dataclass(frozen=True)
class BlockSpec:
    """Everything that defines a simulated block. Every field can be overridden
    (``dataclasses.replace``); the same spec and seed give the same block.

    Attributes (units in the names or in the comments)
    ----------
    lon, lat : block centre (degrees); heading: ground-track azimuth (degrees).
    altitude : orbit altitude (m).
    cameras, passes : instrument cameras and passes.
    n_scenes : consecutive scenes per pass and camera.
    scene_length : ground length of a scene along track (m).
    scene_overlap : fraction of a scene shared with the next one.
    scene_tilt_step : difference of the true along-track view angle between
        consecutive scenes (degrees; attitude varies along a pass): a point in
        the overlap of two scenes of one camera is then seen from positions
        tens of metres apart, the few-thousandths-of-a-degree convergence of
        the seed paper's Table 1.
    attitude_sigma_arcsec, drift_sigma_arcsec_s, ephemeris_sigma : vendor
        errors per pass (roll/pitch/yaw biases, their drifts, position offsets).
    camera_sigma_arcsec : extra attitude error per camera (calibration).
    scene_sigma_arcsec : extra attitude error per scene.
    relief, base_height, terrain_waves, min_wavelength : terrain.
    dems : reference DEMs to sample.
    n_gcp, n_tp : surveyed points (GCPs and check points) and tie points.
    image_sigma_tp, image_sigma_gcp : image measurement noise (pixels).
    gcp_sigma_plane, gcp_sigma_height : survey noise of GCPs (m).
    n_control : how many surveyed points the default selection uses as GCPs.
    rpc_grid : image grid points per side and height layers of the RPC fit.
    seed : seed of every random draw.
    """

    name: str
    lon: float
    lat: float
    heading: float
    altitude: float
    cameras: Tuple[CameraSpec, ...]
    passes: Tuple[PassSpec, ...]
    n_scenes: int
    scene_length: float
    scene_overlap: float = 0.1
    scene_tilt_step: float = 0.005
    attitude_sigma_arcsec: float = 2.0
    drift_sigma_arcsec_s: float = 0.01
    ephemeris_sigma: float = 2.0
    camera_sigma_arcsec: float = 0.5
    scene_sigma_arcsec: float = 0.2
    relief: float = 80.0
    base_height: float = 20.0
    terrain_waves: int = 40
    min_wavelength: float = 600.0
    dems: Tuple[DemSpec, ...] = ()
    n_gcp: int = 26
    n_tp: int = 32
    image_sigma_tp: float = 0.3
    image_sigma_gcp: float = 0.5
    gcp_sigma_plane: float = 0.05
    gcp_sigma_height: float = 0.1
    n_control: int = 8
    rpc_grid: Tuple[int, int] = (21, 7)
    seed: int = 2018


STANDARD_DEMS = (
    DemSpec("fine", spacing_arcsec=1 / 3, bias=0.0, noise_sigma=0.5, noise_corr=100.0),
    # SRTM: regional offsets of a few metres (radar penetration, vegetation)
    # over a smooth correlated error; ASTER GDEM: a negative offset and a
    # noisier, shorter-range error. RMS errors ~4 m and ~7 m.
    DemSpec("srtm_like", spacing_arcsec=3.0, bias=3.0, tilt=(0.02, -0.01), noise_sigma=3.0,
            noise_corr=900.0),
    DemSpec("aster_like", spacing_arcsec=1.0, bias=-4.0, tilt=(-0.03, 0.02), noise_sigma=6.0,
            noise_corr=400.0),
)


def th1_like() -> BlockSpec:
    """TH-1-like plain block: two passes on two dates, two scenes each, three-line
    camera at ±25° with 5 m GSD, level-1B-sized biases (a few metres), 26
    surveyed points and 32 tie points."""
    return BlockSpec(
        name="TH-1-like", lon=116.2, lat=38.6, heading=192.0, altitude=500e3,
        cameras=(CameraSpec("FWD", 25.0, 5.0, 4000), CameraSpec("NAD", 0.0, 5.0, 4000),
                 CameraSpec("BWD", -25.0, 5.0, 4000)),
        passes=(PassSpec("P1", -11_000.0), PassSpec("P2", 11_000.0)),
        n_scenes=2, scene_length=20_000.0, scene_overlap=0.15,
        attitude_sigma_arcsec=1.0, drift_sigma_arcsec_s=0.004, ephemeris_sigma=2.0,
        camera_sigma_arcsec=0.4, scene_sigma_arcsec=0.2,
        relief=80.0, base_height=15.0, dems=STANDARD_DEMS, n_gcp=26, n_tp=32, seed=1001)


def zy3_like() -> BlockSpec:
    """ZY-3-like mountainous block: one track, three consecutive scenes,
    forward/nadir/backward at ±22°, nadir 2.1 m and forward/backward 3.5 m GSD,
    level-1A-sized biases (tens of metres), 52 surveyed points and 25 tie
    points."""
    return BlockSpec(
        name="ZY-3-like", lon=103.6, lat=30.4, heading=193.0, altitude=505e3,
        cameras=(CameraSpec("FWD", 22.0, 3.5, 4800), CameraSpec("NAD", 0.0, 2.1, 8000),
                 CameraSpec("BWD", -22.0, 3.5, 4800)),
        passes=(PassSpec("T1", 0.0),),
        n_scenes=3, scene_length=16_800.0, scene_overlap=0.12,
        attitude_sigma_arcsec=6.0, drift_sigma_arcsec_s=0.02, ephemeris_sigma=10.0,
        camera_sigma_arcsec=1.5, scene_sigma_arcsec=0.5,
        relief=1500.0, base_height=600.0, min_wavelength=900.0, dems=STANDARD_DEMS,
        n_gcp=52, n_tp=25, seed=1002)


PRESETS = {"TH-1-like": th1_like, "ZY-3-like": zy3_like}


@dataclass(eq=False)
class SimulatedImage:
    """One simulated image: true and vendor cameras, vendor RPC and its fit."""

    image_id: str
    pass_name: str
    camera: str
    scene: int
    true_camera: PushbroomCamera
    vendor_camera: PushbroomCamera
    rpc: RpcModel
    fit_max_error: float
    fit_rms_error: float


@dataclass(eq=False)
class SimulatedBlock:
    """A generated block with its truth.

    Attributes
    ----------
    spec : BlockSpec
    images : list of SimulatedImage
    terrain : Terrain
    dems : dict name -> (heights (rows, cols) m, geotransform, DemSpec)
    point_id, role : ndarray of str, shape (P,)
        role is "surveyed" (GCP or check point) or "tie".
    true_lon, true_lat, true_h : ndarray, shape (P,)
        Degrees, degrees, metres above the WGS84 ellipsoid.
    survey_lon, survey_lat, survey_h : ndarray, shape (P,)
        Surveyed coordinates (truth + survey noise); NaN for tie points.
    control : ndarray of bool, shape (P,)
        Default GCP selection (paper-like layout of ``spec.n_control``).
    measurements : Measurements
        Noisy image measurements (RPC pixels).
    true_sample, true_line : ndarray, shape (M,)
        Noise-free image coordinates of the measurements (true camera).
    timings : dict stage -> seconds
    """

    spec: BlockSpec
    images: List[SimulatedImage]
    terrain: Terrain
    dems: Dict[str, tuple]
    point_id: np.ndarray
    role: np.ndarray
    true_lon: np.ndarray
    true_lat: np.ndarray
    true_h: np.ndarray
    survey_lon: np.ndarray
    survey_lat: np.ndarray
    survey_h: np.ndarray
    control: np.ndarray
    measurements: Measurements
    true_sample: np.ndarray
    true_line: np.ndarray
    timings: Dict[str, float] = field(default_factory=dict)

    @property
    def rpcs(self) -> Dict[str, RpcModel]:
        return {im.image_id: im.rpc for im in self.images}

    def rpcs_of(self, image_ids) -> Dict[str, RpcModel]:
        """Vendor RPCs of the given images."""
        wanted = set(image_ids)
        return {im.image_id: im.rpc for im in self.images if im.image_id in wanted}

    def image(self, image_id) -> SimulatedImage:
        for im in self.images:
            if im.image_id == image_id:
                return im
        raise KeyError(image_id)


# ---------------------------------------------------------------------------
class _TrackFrame:
    """Local metric frame at the block centre: ``along`` the ground track and
    ``across`` to its right (metres)."""

    def __init__(self, lon, lat, heading):
        self.lon, self.lat = lon, lat
        self.mx, self.my = metres_per_degree(lat)
        psi = np.radians(heading)
        self.t = np.array([dm.sin(psi), dm.cos(psi)])      # east, north of "along"
        self.r = np.array([dm.cos(psi), -dm.sin(psi)])     # east, north of "across"

    def to_lonlat(self, along, across):
        e = along * self.t[0] + across * self.r[0]
        n = along * self.t[1] + across * self.r[1]
        return self.lon + e / self.mx, self.lat + n / self.my

    def from_lonlat(self, lon, lat):
        e = (np.asarray(lon) - self.lon) * self.mx
        n = (np.asarray(lat) - self.lat) * self.my
        return e * self.t[0] + n * self.t[1], e * self.r[0] + n * self.r[1]


def _pointing_for_offset(altitude, offset, lat):
    """Cross-track view angle (degrees, right positive) that looks at a point
    ``offset`` metres to the LEFT of the track (negative offset: to the right)."""
    if offset == 0:
        return 0.0
    target = abs(offset) / local_radius(lat)
    lo, hi = 0.0, 45.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if ground_angle(altitude, mid, lat) < target:
            lo = mid
        else:
            hi = mid
    return float(-np.sign(offset) * 0.5 * (lo + hi))


def _draw_attitude(rng, sigma_arcsec, drift_arcsec_s, eph_sigma):
    b = rng.normal(0.0, sigma_arcsec, 3) * ARCSEC
    d = rng.normal(0.0, drift_arcsec_s, 3) * ARCSEC
    p = rng.normal(0.0, eph_sigma, 3) if eph_sigma else np.zeros(3)
    return Attitude(b[0], b[1], b[2], d[0], d[1], d[2], tuple(p))


def _jittered_grid(rng, n, along_range, across_range, jitter=0.35):
    """``n`` points spread evenly over a rectangle (metres in the track frame)."""
    la = along_range[1] - along_range[0]
    lc = across_range[1] - across_range[0]
    ncol = max(1, int(round(np.sqrt(n * lc / la))))
    nrow = int(np.ceil(n / ncol))
    a = (np.arange(nrow) + 0.5) / nrow
    c = (np.arange(ncol) + 0.5) / ncol
    A, C = np.meshgrid(a, c, indexing="ij")
    A = A.ravel()[:n] + rng.uniform(-jitter, jitter, n) / nrow
    C = C.ravel()[:n] + rng.uniform(-jitter, jitter, n) / ncol
    return along_range[0] + np.clip(A, 0.02, 0.98) * la, across_range[0] + np.clip(C, 0.02, 0.98) * lc


def block_extent(spec: BlockSpec):
    """Along- and across-track ranges (metres, track frame) of the block: the
    scenes along track, the union of the passes' imaged strips across."""
    step = spec.scene_length * (1 - spec.scene_overlap)
    half_along = 0.5 * ((spec.n_scenes - 1) * step + spec.scene_length)
    swath = min(c.width * c.gsd for c in spec.cameras)
    looks = [p.look_offset for p in spec.passes]
    across = (min(looks) - 0.5 * swath, max(looks) + 0.5 * swath)
    return (-half_along, half_along), across, [p.cross_offset for p in spec.passes]


def large_block(n_images: int = 1000, n_points: int = 100_000, seed: int = 6,
                image_size: int = 2000, gsd: float = 5.0) -> BlockSpec:
    """A large block for benchmarks: a three-line camera (±25°, ``gsd`` m,
    ``image_size``-pixel square scenes) on parallel passes with 55 % sidelap
    and consecutive scenes with 10 % overlap, about ``n_images`` images and
    ``n_points`` tie points (each seen in 3 to 12 images), 50 surveyed points,
    an SRTM-like DEM only and a lighter RPC fit grid."""
    n_strips = max(1, int(round(np.sqrt(n_images / 3 / 2.5))))
    n_scenes = max(1, int(round(n_images / 3 / n_strips)))
    swath = image_size * gsd
    spacing = 0.45 * swath
    looks = (np.arange(n_strips) - (n_strips - 1) / 2) * spacing
    passes = tuple(PassSpec(f"P{k + 1:02d}", cross_offset=float(x + (-1) ** k * 8000.0),
                            look_offset=float(x)) for k, x in enumerate(looks))
    return BlockSpec(
        name=f"large-{3 * n_strips * n_scenes}", lon=110.0, lat=34.0, heading=192.0,
        altitude=500e3,
        cameras=(CameraSpec("FWD", 25.0, gsd, image_size), CameraSpec("NAD", 0.0, gsd, image_size),
                 CameraSpec("BWD", -25.0, gsd, image_size)),
        passes=passes, n_scenes=n_scenes, scene_length=swath, scene_overlap=0.1,
        attitude_sigma_arcsec=1.0, drift_sigma_arcsec_s=0.004, ephemeris_sigma=2.0,
        relief=300.0, base_height=200.0, min_wavelength=2000.0,
        dems=(STANDARD_DEMS[1],), n_gcp=50, n_tp=int(n_points), rpc_grid=(11, 5), seed=seed)


def generate(spec: BlockSpec, with_dems: bool = True,
             progress=None) -> SimulatedBlock:
    """Generate a block (in memory). Deterministic for a given ``spec``.

    Parameters
    ----------
    with_dems : bool
        Sample the reference DEMs of ``spec.dems`` (the slowest part).
    progress : callable(fraction) -> bool, optional
        Returning True cancels (raises CancelledError).
    """
    from ..errors import CancelledError

    def tick(frac):
        if progress is not None and progress(frac):
            raise CancelledError("Block simulation cancelled.")

    timings = {}
    t_start = time.perf_counter()
    rng = np.random.default_rng(spec.seed)
    frame = _TrackFrame(spec.lon, spec.lat, spec.heading)
    along_range, across_range, _ = block_extent(spec)
    extent = 2 * max(along_range[1], across_range[1]) + 4000.0
    terrain = Terrain.random(spec.seed + 1, spec.lon, spec.lat, extent, spec.relief,
                             spec.base_height, n_waves=spec.terrain_waves,
                             min_wavelength=spec.min_wavelength)
    # The relief is that of the imaged block, not of the square around it.
    ga_, gc_ = np.meshgrid(np.linspace(*along_range, 120), np.linspace(*across_range, 60))
    terrain = terrain.rescaled(*frame.to_lonlat(ga_.ravel(), gc_.ravel()), spec.relief,
                               spec.base_height)
    h_lo = spec.base_height - 0.1 * spec.relief - 50.0
    h_hi = spec.base_height + 1.1 * spec.relief + 50.0

    images: List[SimulatedImage] = []
    step = spec.scene_length * (1 - spec.scene_overlap)
    r_local = local_radius(spec.lat)
    k_total = len(spec.passes) * len(spec.cameras) * spec.n_scenes
    k_done = 0
    for p in spec.passes:
        orbit = Orbit(spec.lon, spec.lat, spec.heading, spec.altitude, p.cross_offset)
        omega = orbit.angular_rate
        pointing = _pointing_for_offset(spec.altitude, p.cross_offset - p.look_offset, spec.lat)
        pass_err = _draw_attitude(rng, spec.attitude_sigma_arcsec, spec.drift_sigma_arcsec_s,
                                  spec.ephemeris_sigma)
        for cam in spec.cameras:
            cam_err = _draw_attitude(rng, spec.camera_sigma_arcsec, 0.0, 0.0)
            phi = ground_angle(spec.altitude, cam.tilt, spec.lat)
            line_period = cam.gsd / (omega * r_local)
            lines = int(round(spec.scene_length / cam.gsd))
            for k in range(spec.n_scenes):
                s_k = (k - (spec.n_scenes - 1) / 2) * step
                t_centre = s_k / (omega * r_local) - phi / omega
                tilt_k = cam.tilt + (k - (spec.n_scenes - 1) / 2) * spec.scene_tilt_step
                ifov = ifov_for_gsd(spec.altitude, tilt_k, pointing, cam.gsd, spec.lat)
                true_cam = PushbroomCamera(orbit, tilt_k, pointing, ifov, cam.width, lines,
                                           t_centre - 0.5 * lines * line_period, line_period)
                scene_err = _draw_attitude(rng, spec.scene_sigma_arcsec, 0.0, 0.0)
                vendor = true_cam.with_errors(pass_err.combined(cam_err).combined(scene_err))
                image_id = f"{p.name}_S{k + 1:02d}_{cam.name}"
                fit = fit_rpc(vendor, image_id, h_lo, h_hi, *spec.rpc_grid)
                images.append(SimulatedImage(image_id, p.name, cam.name, k + 1, true_cam, vendor,
                                             fit.model, fit.max_error, fit.rms_error))
                k_done += 1
                tick(0.5 * k_done / k_total)
    timings["cameras_and_rpcs"] = time.perf_counter() - t_start

    # Points: surveyed points spread over the block, tie points in overlaps.
    t0 = time.perf_counter()
    inner_along = (along_range[0] + 300.0, along_range[1] - 300.0)
    inner_across = (across_range[0] + 300.0, across_range[1] - 300.0)
    ga, gc = _jittered_grid(rng, spec.n_gcp, inner_along, inner_across)
    n_strip = spec.n_tp // 2 if spec.n_scenes > 1 else 0
    ta_s = np.empty(0)
    tc_s = np.empty(0)
    if n_strip:
        seams = [(k + 0.5 - spec.n_scenes / 2) * step for k in range(spec.n_scenes - 1)]
        which = np.arange(n_strip) % len(seams)
        half_overlap = 0.5 * spec.scene_length * spec.scene_overlap
        ta_s = np.array(seams)[which] + rng.uniform(-0.8, 0.8, n_strip) * half_overlap
        tc_s = inner_across[0] + (np.arange(n_strip) // len(seams) + 0.5) / \
            max(1, int(np.ceil(n_strip / len(seams)))) * (inner_across[1] - inner_across[0])
    ta_r, tc_r = _jittered_grid(rng, spec.n_tp - n_strip, inner_along, inner_across)
    along = np.r_[ga, ta_s, ta_r]
    across = np.r_[gc, tc_s, tc_r]
    lon, lat = frame.to_lonlat(along, across)
    h = terrain.height(lon, lat)
    n_pts = lon.size
    role = np.array(["surveyed"] * spec.n_gcp + ["tie"] * spec.n_tp)
    point_id = np.array([f"G{k + 1:03d}" for k in range(spec.n_gcp)]
                        + [f"T{k + 1:04d}" for k in range(spec.n_tp)])
    mx, my = metres_per_degree(lat)
    surveyed = role == "surveyed"
    s_lon = np.where(surveyed, lon + rng.normal(0, spec.gcp_sigma_plane, n_pts) / mx, np.nan)
    s_lat = np.where(surveyed, lat + rng.normal(0, spec.gcp_sigma_plane, n_pts) / my, np.nan)
    s_h = np.where(surveyed, h + rng.normal(0, spec.gcp_sigma_height, n_pts), np.nan)
    control = np.zeros(n_pts, dtype=bool)
    control[np.nonzero(surveyed)[0][paper_layout(ga, gc, inner_along, inner_across,
                                                 spec.n_control)]] = True

    pidx, iid, ts, tl = [], [], [], []
    pa, pc = frame.from_lonlat(lon, lat)
    for k, im in enumerate(images):
        cam = im.true_camera
        # Candidates from the footprint's box in the track frame, so that each
        # image projects only the points near it.
        cs = np.array([0, cam.width - 1, cam.width - 1, 0, 0, cam.width - 1, cam.width - 1, 0.0])
        cl = np.array([0, 0, cam.height - 1, cam.height - 1] * 2, dtype=float)
        ch = np.r_[np.full(4, h_lo), np.full(4, h_hi)]
        flon, flat = cam.image_to_ground(cs, cl, ch)
        fa, fc = frame.from_lonlat(flon, flat)
        margin = 500.0
        cand = np.nonzero((pa >= fa.min() - margin) & (pa <= fa.max() + margin)
                          & (pc >= fc.min() - margin) & (pc <= fc.max() + margin))[0]
        s, l = cam.ground_to_image(lon[cand], lat[cand], h[cand])
        inside = (s >= 5) & (s <= cam.width - 6) & (l >= 5) & \
            (l <= cam.height - 6) & np.isfinite(s) & np.isfinite(l)
        idx = cand[inside]
        s, l = s[inside], l[inside]
        pidx.append(idx)
        iid.append(np.full(idx.size, im.image_id))
        ts.append(s)
        tl.append(l)
        tick(0.5 + 0.3 * (k + 1) / len(images))
    pidx = np.concatenate(pidx)
    pid = point_id[pidx]
    iid = np.concatenate(iid)
    ts = np.concatenate(ts)
    tl = np.concatenate(tl)
    sigma = np.where(role[pidx] == "tie", spec.image_sigma_tp, spec.image_sigma_gcp)
    ms = ts + rng.normal(0, 1, ts.size) * sigma
    ml = tl + rng.normal(0, 1, tl.size) * sigma
    order = np.lexsort((iid, pid))
    meas = Measurements.from_rows(pid[order], iid[order], ms[order], ml[order],
                                  source="simulated measurements")
    timings["points_and_measurements"] = time.perf_counter() - t0

    dems = {}
    if with_dems and spec.dems:
        t0 = time.perf_counter()
        lon_all, lat_all = frame.to_lonlat(
            np.array([along_range[0], along_range[0], along_range[1], along_range[1]]) * 1.15,
            np.array([across_range[0], across_range[1], across_range[0], across_range[1]]) * 1.6)
        bounds = (lon_all.min(), lat_all.min(), lon_all.max(), lat_all.max())
        for j, d in enumerate(spec.dems):
            # The noise seed follows the DEM's name, so a DEM is the same
            # whichever other DEMs are generated with it.
            z, gt = sample_dem(terrain, d, bounds, spec.seed + 100 + zlib.crc32(d.name.encode()) % 9973)
            dems[d.name] = (z, gt, d)
            tick(0.8 + 0.2 * (j + 1) / len(spec.dems))
        timings["dems"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    return SimulatedBlock(spec=spec, images=images, terrain=terrain, dems=dems,
                          point_id=point_id, role=role, true_lon=lon, true_lat=lat, true_h=h,
                          survey_lon=s_lon, survey_lat=s_lat, survey_h=s_h, control=control,
                          measurements=meas, true_sample=ts[order], true_line=tl[order],
                          timings=timings)


def paper_layout(along, across, along_range, across_range, n):
    """Indices of ``n`` surveyed points laid out as in the seed paper: 2 at the
    centre of the block along track, 4 at the corners, the rest spread evenly
    (farthest-point order). ``n`` = 0 gives none (free network)."""
    along = np.asarray(along, float)
    across = np.asarray(across, float)
    if n <= 0:
        return np.zeros(0, dtype=int)
    chosen: List[int] = []
    if n == 2 or n == 1:
        targets = [(0.0, across_range[0] * 0.5), (0.0, across_range[1] * 0.5)][:n]
    else:
        targets = [(along_range[0], across_range[0]), (along_range[0], across_range[1]),
                   (along_range[1], across_range[0]), (along_range[1], across_range[1])]
    for ta, tc in targets:
        d = dm.hypot(along - ta, across - tc)
        d[chosen] = np.inf
        chosen.append(int(np.argmin(d)))
    while len(chosen) < min(n, along.size):
        d = np.min(dm.hypot(along[:, None] - along[chosen][None, :],
                            across[:, None] - across[chosen][None, :]), axis=1)
        d[chosen] = -1
        chosen.append(int(np.argmax(d)))
    return np.array(chosen[:n], dtype=int)


def select_control(block: SimulatedBlock, n: int) -> np.ndarray:
    """Boolean mask over ``block.point_id``: ``n`` surveyed points as GCPs in the
    paper's layout (0, 2, 4 or 8 ...); the other surveyed points are check
    points."""
    frame = _TrackFrame(block.spec.lon, block.spec.lat, block.spec.heading)
    along_range, across_range, _ = block_extent(block.spec)
    surveyed = np.nonzero(block.role == "surveyed")[0]
    a, c = frame.from_lonlat(block.true_lon[surveyed], block.true_lat[surveyed])
    inner_along = (along_range[0] + 300.0, along_range[1] - 300.0)
    inner_across = (across_range[0] + 300.0, across_range[1] - 300.0)
    mask = np.zeros(block.point_id.size, dtype=bool)
    mask[surveyed[paper_layout(a, c, inner_along, inner_across, n)]] = True
    return mask


def subset(block: SimulatedBlock, cameras=None, passes=None, image_ids=None) -> SimulatedBlock:
    """The same block (same errors, points and noise) restricted to some
    cameras and/or passes, e.g. ``cameras=("NAD",)`` for a weak-convergence
    block made of one view, and/or to the images named in ``image_ids``."""
    keep = [im for im in block.images
            if (cameras is None or im.camera in cameras) and (passes is None or im.pass_name in passes)
            and (image_ids is None or im.image_id in image_ids)]
    ids = {im.image_id for im in keep}
    m = block.measurements
    sel = np.array([i in ids for i in m.image_id.tolist()], dtype=bool)
    meas = Measurements(point_id=m.point_id[sel], image_id=m.image_id[sel], sample=m.sample[sel],
                        line=m.line[sel], row=np.arange(1, int(sel.sum()) + 1))
    return replace(block, images=keep, measurements=meas, true_sample=block.true_sample[sel],
                   true_line=block.true_line[sel])


def stereo_beside_nadir(block: SimulatedBlock) -> SimulatedBlock:
    """A mixed block: the nadir scenes of every pass, and the forward scene
    of the first nadir scene only. That scene's points are seen in stereo;
    the points of the other scenes only by nadir scenes of one camera (the
    seed paper's weak geometry)."""
    nadir = [im for im in block.images if im.camera == "NAD"]
    first = min(nadir, key=lambda im: im.image_id)
    forward = [im for im in block.images if im.camera == "FWD"
               and im.image_id == first.image_id.replace("_NAD", "_FWD")]
    return subset(block, image_ids={im.image_id for im in nadir + forward})
