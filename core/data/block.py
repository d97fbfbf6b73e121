"""The block: images, points, measurements and the observation model.

Observation model of a measurement of point p in image j (pixels, RPC
convention, centre of the first pixel = (0, 0)):

    sample = s + e0 + e1 * s + e2 * l,    line = l + f0 + f1 * s + f2 * l,
    (s, l) = RPC_j(lon_p, lat_p, h_p)

with the affine bias correction evaluated at the RPC's projection of the
point, not at the measured coordinates: there its linear terms would regress
on the measurement's own noise, and least squares would take a common image
scale that shrinks the residuals, a gain that grows with the number of
measurements (errors in variables; docs/results.md, "Dense tie points"). Inside
the solvers the correction is written on image coordinates centred and scaled
on the raster, ``E0 + E1 * (s - s_c) / s_h + E2 * (l - l_c) / l_h`` with
s_c = (width - 1) / 2 the centre column and s_h = width / 2 half the width
(likewise for lines; :func:`bias_frame`), so that all six parameters are in
pixels at the image edge and comparable, and the shift is the correction at
the image centre. The RPC's own normalisation (SAMP_OFF, SAMP_SCALE) is used
only when the raster size is unknown: for the RPC of a crop it describes the
full scene, and there the shift and linear terms would be nearly collinear.
:func:`to_pixel_params` converts to pixels and pixels per pixel. The simpler models keep the
shift only (e0, f0) or shift and drift along the lines (e0, e2, f0, f2).

Point corrections are in a local metric frame (east, north, up, metres) and
applied to lon, lat (degrees) and h (metres above the WGS84 ellipsoid).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np

from ..errors import MeasurementError
from ..geometry.geodesy import metres_per_degree
from ..geometry.rpc import RpcModel
from ..geometry.rpcstack import stack_of
from .measurements import Measurements


class BiasModel(enum.Enum):
    """Image-space bias correction per image."""

    SHIFT = 0          #: e0, f0
    SHIFT_DRIFT = 1    #: e0, e2, f0, f2 (drift along the lines, i.e. in time)
    AFFINE = 2         #: e0, e1, e2, f0, f1, f2

    @property
    def active(self):
        """Indices of the estimated parameters among (e0, e1, e2, f0, f1, f2)."""
        return {BiasModel.SHIFT: (0, 3), BiasModel.SHIFT_DRIFT: (0, 2, 3, 5),
                BiasModel.AFFINE: (0, 1, 2, 3, 4, 5)}[self]

    @property
    def min_gcps(self):
        """GCPs a block needs to fix this model without priors (per image, in
        the worst case of a single image)."""
        return {BiasModel.SHIFT: 1, BiasModel.SHIFT_DRIFT: 2, BiasModel.AFFINE: 3}[self]


PARAM_NAMES = ("e0", "e1", "e2", "f0", "f1", "f2")


def supported_bias_model(model: BiasModel, n_gcp: int):
    """The bias model to use with ``n_gcp`` GCPs, and a message when it differs.

    One or two GCPs cannot fix drift or affine terms (measured on the presets:
    with two GCPs the affine model gives 3.3 m instead of 2.0 m for the shift
    model on the ZY-3-like nadir block), so they fall back to the shift model.
    Without GCPs (free network) the requested model is kept: its priors hold it.
    """
    if 0 < n_gcp < 3 and model is not BiasModel.SHIFT:
        return BiasModel.SHIFT, (f"The {model.name.lower()} bias model needs 3 GCPs or more; with "
                                 f"{n_gcp} the shift model (e0, f0) is used.")
    return model, None


class Role(enum.IntEnum):
    """Role of a point in the adjustment."""

    CONTROL = 0   #: GCP: surveyed coordinates enter as weighted observations
    CHECK = 1     #: surveyed but adjusted as a tie point, for accuracy only
    TIE = 2


@dataclass(frozen=True)
class Sigmas:
    """A-priori standard deviations.

    Attributes
    ----------
    image_tp, image_gcp : float
        Image measurements of tie points and of surveyed points (GCPs and
        check points, measured by hand) (pixels).
    gcp_plane, gcp_height : float
        Surveyed GCP coordinates (metres).
    bias : float
        Shift parameters e0, f0 (pixels).
    bias_linear : float
        Linear parameters (pixels at the image edge: E1, E2, F1, F2 of the
        normalised model). These priors make a free network (no GCP)
        solvable: a block-wide scale or rotation is otherwise only weakly
        determined by tie points, and vendor RPCs rarely carry one.
    dem : float
        DEM heights (metres).
    """

    image_tp: float = 0.5
    image_gcp: float = 0.5
    gcp_plane: float = 0.1
    gcp_height: float = 0.2
    bias: float = 10.0
    bias_linear: float = 2.0
    dem: float = 5.0

    def bias_vector(self):
        """A-priori sigmas of the six normalised parameters (pixels)."""
        return np.array([self.bias, self.bias_linear, self.bias_linear,
                         self.bias, self.bias_linear, self.bias_linear])


@dataclass(eq=False)
class Problem:
    """A block ready for adjustment.

    Attributes
    ----------
    image_ids : list of str, length I
    rpcs : list of RpcModel, length I
    point_ids : ndarray of str, shape (P,)
    role : ndarray of int, shape (P,)
        :class:`Role`.
    survey : ndarray, shape (P, 3)
        Surveyed lon, lat (degrees), h (metres above the ellipsoid) of
        control and check points; NaN for tie points.
    obs_point, obs_image : ndarray of int, shape (M,)
        Point and image index of every measurement.
    sample, line : ndarray, shape (M,)
        Measured pixels (RPC convention).
    obs_row : ndarray of int, shape (M,)
        Row of the measurement in the user's table (for messages).
    survey_sigma : ndarray, shape (P, 2), optional
        Plane and height sigmas (metres) of the GCPs that carry their own
        (reference GCPs); NaN where ``sigmas.gcp_plane`` / ``gcp_height``
        apply. None: they apply to every GCP.
    reference : ndarray of bool, shape (P,), optional
        GCPs whose lon, lat come from a reference orthoimage and whose
        height comes from the DEM (not surveyed); None: none.
    """

    image_ids: List[str]
    rpcs: List[RpcModel]
    point_ids: np.ndarray
    role: np.ndarray
    survey: np.ndarray
    obs_point: np.ndarray
    obs_image: np.ndarray
    sample: np.ndarray
    line: np.ndarray
    obs_row: np.ndarray
    bias_model: BiasModel = BiasModel.AFFINE
    sigmas: Sigmas = field(default_factory=Sigmas)
    survey_sigma: Optional[np.ndarray] = None
    reference: Optional[np.ndarray] = None

    @property
    def n_images(self):
        return len(self.image_ids)

    @property
    def n_points(self):
        return int(self.point_ids.size)

    @property
    def n_obs(self):
        return int(self.sample.size)

    def control_sigmas(self):
        """Plane and height sigmas (metres) of every point's surveyed
        coordinates, shapes (P,) each: a GCP's own where it has them, else
        ``sigmas.gcp_plane`` and ``gcp_height`` (meaningful at GCPs only)."""
        plane = np.full(self.n_points, self.sigmas.gcp_plane)
        height = np.full(self.n_points, self.sigmas.gcp_height)
        if self.survey_sigma is not None:
            own = np.isfinite(self.survey_sigma)
            plane = np.where(own[:, 0], self.survey_sigma[:, 0], plane)
            height = np.where(own[:, 1], self.survey_sigma[:, 1], height)
        return plane, height

    def is_reference(self) -> np.ndarray:
        """Whether each point is a reference GCP, shape (P,) bool."""
        if self.reference is None:
            return np.zeros(self.n_points, dtype=bool)
        return self.reference & (self.role == Role.CONTROL)

    def obs_sigma(self) -> np.ndarray:
        """A-priori sigma (pixels) of every measurement, shape (M,): surveyed
        points (GCPs and check points, measured by hand) get ``image_gcp``,
        tie points (matched) ``image_tp``."""
        surveyed = self.role[self.obs_point] != Role.TIE
        return np.where(surveyed, self.sigmas.image_gcp, self.sigmas.image_tp)

    def measurement_frames(self):
        """The bias frame (:func:`bias_frame`: s_c, s_h, l_c, l_h in pixels)
        of every measurement's image, shape (M, 4); kept for the last
        models and image indices asked for (every iteration asks again)."""
        key = (tuple(map(id, self.rpcs)), id(self.obs_image))
        hit = _frames_cache.get("key")
        if hit == key and _frames_cache["obs_image"] is self.obs_image:
            return _frames_cache["frames"]
        frames = np.array([bias_frame(r) for r in self.rpcs])[self.obs_image]
        frames.setflags(write=False)
        _frames_cache.clear()
        # The models and indices themselves are kept so that their ids stay theirs.
        _frames_cache.update(key=key, models=list(self.rpcs), obs_image=self.obs_image,
                             frames=frames)
        return frames

    def normalised_image_coords(self, sample=None, line=None, frames=None):
        """(s - s_c) / s_h and (l - l_c) / l_h in the image's bias frame
        (:func:`bias_frame`), shape (M,) each, of ``sample, line`` (M,)
        (pixels, RPC convention; one per measurement), by default the
        measured coordinates. The bias correction itself is evaluated at the
        points' projections (:func:`linearise`). ``frames``: those of
        :meth:`measurement_frames`, when the caller has them."""
        frames = self.measurement_frames() if frames is None else frames
        sample = self.sample if sample is None else sample
        line = self.line if line is None else line
        return (sample - frames[:, 0]) / frames[:, 1], (line - frames[:, 2]) / frames[:, 3]

    def images_of_point(self):
        """For every point, the number of images measuring it, shape (P,)."""
        return np.bincount(self.obs_point, minlength=self.n_points)


_frames_cache: dict = {}


def build_problem(models: Dict[str, RpcModel], meas: Measurements, control: Optional[dict] = None,
                  check: Optional[dict] = None, bias_model: BiasModel = BiasModel.AFFINE,
                  sigmas: Sigmas = Sigmas(), allow_outside: bool = False,
                  control_sigma: Optional[dict] = None,
                  reference: Optional[set] = None) -> Problem:
    """Assemble a :class:`Problem` and check its consistency.

    The checks refuse what :func:`intake.admit` resolves: pass its result
    for data as delivered, with ``allow_outside`` for the measurements it
    keeps outside the raster.

    Parameters
    ----------
    models : dict image_id -> RpcModel
    meas : Measurements
        Pixels in the RPC convention.
    control, check : dict point_id -> (lon, lat, h), optional
        Surveyed GCPs and check points (degrees, metres above the ellipsoid).
    control_sigma : dict point_id -> (sigma_plane, sigma_height), optional
        GCPs' own sigmas (metres), for those that have them; the others
        take ``sigmas.gcp_plane`` and ``gcp_height``.
    reference : set of point_id, optional
        GCPs from a reference orthoimage and the DEM (listed as such).

    Raises
    ------
    MeasurementError
        On a measurement of an image not given, an image given without any
        measurement, a GCP or check point without any measurement, a point
        that is both GCP and check point, a tie point seen in one image only
        (a GCP or check point may be seen in one image), or a measurement
        outside its image (when the image size is known).
    """
    control = control or {}
    check = check or {}
    both = sorted(set(control) & set(check))
    if both:
        raise MeasurementError(f"Point '{both[0]}' is both a GCP and a check point.")
    images = meas.images
    missing = [i for i in images if i not in models]
    if missing:
        raise MeasurementError(f"Measurements refer to image(s) {', '.join(missing)} that were "
                               "not given as input rasters.")
    unused = sorted(set(models) - set(images))
    if unused:
        raise MeasurementError(f"Image(s) {', '.join(unused)} have no measurement; remove them "
                               "from the input or measure points in them.")
    pids, inv = np.unique(meas.point_id, return_inverse=True)
    known = set(pids.tolist())
    for label, table in (("GCP", control), ("check point", check)):
        lost = sorted(set(table) - known)
        if lost:
            raise MeasurementError(f"{label} '{lost[0]}' has no image measurement"
                                   + (f" (and {len(lost) - 1} more)" if len(lost) > 1 else "")
                                   + "; measure it in at least one image or remove it.")
    role = np.full(pids.size, Role.TIE, dtype=np.int8)
    survey = np.full((pids.size, 3), np.nan)
    for k, p in enumerate(pids.tolist()):
        if p in control:
            role[k] = Role.CONTROL
            survey[k] = control[p]
        elif p in check:
            role[k] = Role.CHECK
            survey[k] = check[p]
    bad = ~np.all(np.isfinite(survey[role != Role.TIE]), axis=1)
    if bad.any():
        p = pids[role != Role.TIE][bad][0]
        raise MeasurementError(f"Surveyed point '{p}' has a missing or non-finite coordinate "
                               "or height.")
    counts = np.bincount(inv, minlength=pids.size)
    # A GCP or a check point may be seen in one image (its position then comes
    # from the DEM); a tie point in one image ties nothing.
    lonely = np.nonzero((counts < 2) & (role == Role.TIE))[0]
    if lonely.size:
        p = pids[lonely[0]]
        raise MeasurementError(
            f"Tie point '{p}' is measured in one image only ({meas.image_id[inv == lonely[0]][0]}); "
            "a tie point needs two images (a GCP may have one). Remove it or measure it in "
            "another image." + (f" {lonely.size - 1} more such points." if lonely.size > 1 else ""))
    for img in images:
        rpc = models[img]
        if allow_outside or rpc.width is None or rpc.height is None:
            continue
        sel = np.nonzero(meas.image_id == img)[0]
        out = sel[(meas.sample[sel] < -1.0) | (meas.sample[sel] > rpc.width) |
                  (meas.line[sel] < -1.0) | (meas.line[sel] > rpc.height)]
        if out.size:
            k = out[0]
            raise MeasurementError(
                f"Point '{meas.point_id[k]}' (row {meas.row[k]}) lies outside image '{img}' "
                f"({rpc.width} x {rpc.height} pixels): sample {meas.sample[k]:.2f}, line "
                f"{meas.line[k]:.2f}. Check the pixel convention and the image id."
                + (f" {out.size - 1} more such measurements." if out.size > 1 else ""))
    own = None
    if control_sigma:
        own = np.full((pids.size, 2), np.nan)
        for k, p in enumerate(pids.tolist()):
            if role[k] == Role.CONTROL and p in control_sigma:
                own[k] = control_sigma[p]
        with np.errstate(invalid="ignore"):
            bad = np.nonzero((np.isfinite(own) & ~(own > 0)).any(axis=1))[0]
        if bad.size:
            raise MeasurementError(f"GCP '{pids[bad[0]]}' has sigmas {tuple(own[bad[0]])}: "
                                   "they must be positive metres.")
    ref = None if not reference else np.isin(pids, sorted(reference)) & (role == Role.CONTROL)
    order = {i: k for k, i in enumerate(images)}
    return Problem(image_ids=images, rpcs=[models[i] for i in images], point_ids=pids, role=role,
                   survey=survey, obs_point=inv.astype(np.int64),
                   obs_image=np.array([order[i] for i in meas.image_id.tolist()], dtype=np.int64),
                   sample=meas.sample.astype(float), line=meas.line.astype(float),
                   obs_row=meas.row, bias_model=bias_model, sigmas=sigmas,
                   survey_sigma=own, reference=ref)


@dataclass(eq=False)
class State:
    """Current estimate.

    Attributes
    ----------
    bias : ndarray, shape (I, 6)
        Normalised bias parameters E0, E1, E2, F0, F1, F2 (pixels).
    lon, lat : ndarray, shape (P,)
        Degrees.
    h : ndarray, shape (P,)
        Metres above the WGS84 ellipsoid.
    dem_bias : ndarray, shape (3,)
        Estimated DEM correction: offset (m) and tilt east/north (m per km)
        about the block centre; zeros unless estimated.
    """

    bias: np.ndarray
    lon: np.ndarray
    lat: np.ndarray
    h: np.ndarray
    dem_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def copy(self) -> "State":
        return State(self.bias.copy(), self.lon.copy(), self.lat.copy(), self.h.copy(),
                     self.dem_bias.copy())


@dataclass(frozen=True)
class Linearisation:
    """Residuals and Jacobians of all measurements at a state.

    Attributes
    ----------
    r : ndarray, shape (M, 2)
        Observed minus computed (pixels): sample, line.
    A : ndarray, shape (M, 2, 6)
        Partials of the computed coordinates by the normalised bias
        parameters (pixels per pixel).
    B : ndarray, shape (M, 2, 3)
        Partials by the point corrections east, north, up (pixels per metre).
    """

    r: np.ndarray
    A: np.ndarray
    B: np.ndarray


#: The bias Jacobian's constant entries (the shifts' ones, the other axis'
#: zeros); its linear terms are the normalised image coordinates.
_A_CONSTANT = np.array([[1.0, 0, 0, 0, 0, 0], [0, 0, 0, 1.0, 0, 0]])


_linearised: dict = {}


def linearise(problem: Problem, state: State, jacobians: bool = True) -> Linearisation:
    """Residuals (and Jacobians) of every measurement, all images at once
    (:class:`geometry.rpcstack.RpcStack`).

    The last linearisation is kept, its arrays read-only: asked again for
    the same measurements and models at a state of the same values (the
    folds of the bias choice all start from one fit), it is given again."""
    key = (tuple(map(id, problem.rpcs)), id(problem.obs_image), id(problem.obs_point),
           id(problem.sample), id(problem.line))
    hit = _linearised.get("key")
    if hit == key and (_linearised["lin"].A is not None or not jacobians) and all(
            np.array_equal(a, b) for a, b in zip(_linearised["state"], (
                state.lon, state.lat, state.h, state.bias))):
        lin = _linearised["lin"]
        return lin if jacobians else Linearisation(r=lin.r, A=None, B=None)
    lin = _linearise(problem, state, jacobians)
    for a in (lin.r, lin.A, lin.B):
        if a is not None:
            a.setflags(write=False)
    _linearised.clear()
    # The arrays named by the key are kept so that their ids stay theirs.
    _linearised.update(key=key, named=(list(problem.rpcs), problem.obs_image, problem.obs_point,
                                       problem.sample, problem.line),
                       state=(state.lon.copy(), state.lat.copy(), state.h.copy(),
                              state.bias.copy()), lin=lin)
    return lin


def _linearise(problem: Problem, state: State, jacobians: bool) -> Linearisation:
    m = problem.n_obs
    proj = np.empty((m, 2))
    B = None
    p = problem.obs_point
    stack = stack_of(problem.rpcs)
    if jacobians:
        s, l, J = stack.project_with_partials(problem.obs_image, state.lon[p], state.lat[p],
                                              state.h[p])
    else:
        s, l = stack.project(problem.obs_image, state.lon[p], state.lat[p], state.h[p])
    proj[:, 0], proj[:, 1] = s, l
    frames = problem.measurement_frames()
    sn, ln = problem.normalised_image_coords(proj[:, 0], proj[:, 1], frames)
    b = state.bias[problem.obs_image]
    r = np.empty((m, 2))
    r[:, 0] = problem.sample - proj[:, 0] - (b[:, 0] + b[:, 1] * sn + b[:, 2] * ln)
    r[:, 1] = problem.line - proj[:, 1] - (b[:, 3] + b[:, 4] * sn + b[:, 5] * ln)
    A = None
    if jacobians:
        # The correction moves with the projection: d(model)/d(point) is
        # (I + G) times the RPC's partials (per degree made per metre), G =
        # d(correction)/d(s, l); written out column by column (two products
        # and a sum per entry, the same values as the matrix product).
        mx, my = metres_per_degree(state.lat)
        g00 = 1.0 + b[:, 1] / frames[:, 1]
        g01 = b[:, 2] / frames[:, 3]
        g10 = b[:, 4] / frames[:, 1]
        g11 = 1.0 + b[:, 5] / frames[:, 3]
        B = np.empty((m, 2, 3))
        for c, per in enumerate((mx[p], my[p], None)):
            j0 = J[:, 0, c] if per is None else J[:, 0, c] / per
            j1 = J[:, 1, c] if per is None else J[:, 1, c] / per
            B[:, 0, c] = g00 * j0 + g01 * j1
            B[:, 1, c] = g10 * j0 + g11 * j1
        A = np.empty((m, 2, 6))
        A[:] = _A_CONSTANT
        A[:, 0, 1] = sn
        A[:, 0, 2] = ln
        A[:, 1, 4] = sn
        A[:, 1, 5] = ln
    return Linearisation(r=r, A=A, B=B)


def bias_frame(rpc: RpcModel):
    """Centre and half size (s_c, s_h, l_c, l_h) of the image coordinates the
    bias is written on (pixels, RPC convention): the raster's when its size
    is known, else the RPC's normalisation."""
    if rpc.width is not None and rpc.height is not None:
        return ((rpc.width - 1) / 2.0, rpc.width / 2.0, (rpc.height - 1) / 2.0, rpc.height / 2.0)
    return (rpc.samp_off, abs(rpc.samp_scale), rpc.line_off, abs(rpc.line_scale))


def to_pixel_params(problem: Problem, bias: np.ndarray) -> np.ndarray:
    """Normalised parameters (I, 6) to e0, e1, e2, f0, f1, f2 in pixels and
    pixels per pixel, for coordinates in the RPC convention."""
    out = np.empty_like(bias)
    for j, rpc in enumerate(problem.rpcs):
        s_c, s_h, l_c, l_h = bias_frame(rpc)
        for k0 in (0, 3):
            e1 = bias[j, k0 + 1] / s_h
            e2 = bias[j, k0 + 2] / l_h
            out[j, k0] = bias[j, k0] - e1 * s_c - e2 * l_c
            out[j, k0 + 1] = e1
            out[j, k0 + 2] = e2
    return out


def from_pixel_params(problem: Problem, params: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_pixel_params`."""
    out = np.empty_like(params)
    for j, rpc in enumerate(problem.rpcs):
        s_c, s_h, l_c, l_h = bias_frame(rpc)
        for k0 in (0, 3):
            out[j, k0 + 1] = params[j, k0 + 1] * s_h
            out[j, k0 + 2] = params[j, k0 + 2] * l_h
            out[j, k0] = params[j, k0] + params[j, k0 + 1] * s_c + params[j, k0 + 2] * l_c
    return out


def apply_point_step(state: State, d_east, d_north, d_up=None, mask=None) -> None:
    """Move points by local metric corrections (metres), in place."""
    mx, my = metres_per_degree(state.lat)
    sel = slice(None) if mask is None else mask
    state.lon[sel] = state.lon[sel] + d_east / mx[sel]
    state.lat[sel] = state.lat[sel] + d_north / my[sel]
    if d_up is not None:
        state.h[sel] = state.h[sel] + d_up
