"""The start of an adjustment, rule by rule, on the kernel tests' block:
GCPs at their survey, the other points on the DEM, and the fallback for
points whose rays miss the DEM (scripted: the ray tracing's answer for
chosen points replaced by no height) against each ray localised on its own
at the fallback height and averaged by hand; the messages that name the
points; the settings of the vendor's solution. A few seconds."""

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import rpcblock.core.adjust.start as start_mod
from helpers import mixed_block_case
from rpcblock.core.adjust.kernel import IterationSettings, PointModel
from rpcblock.core.adjust.start import (FREE_NETWORK_NOTE, free_network, initial_state,
                                        vendor_reference, vendor_solution)
from rpcblock.core.data.block import Role
from rpcblock.core.errors import MeasurementError
from rpcblock.core.geometry.rpc import RpcModel


@pytest.fixture(scope="module")
def case(simulated):
    return mixed_block_case(simulated)


def _keep_one(problem, point):
    """The problem with ``point`` left with its first measurement only."""
    rows = np.nonzero(problem.obs_point == point)[0]
    keep = np.ones(problem.n_obs, bool)
    keep[rows[1:]] = False
    return replace(problem, obs_point=problem.obs_point[keep], obs_image=problem.obs_image[keep],
                   sample=problem.sample[keep], line=problem.line[keep],
                   obs_row=problem.obs_row[keep])


def _missing(monkeypatch, points, fail_inversion=False, height_only=()):
    """Ray tracing as it is, except that ``points`` (ids) get no DEM
    height: no position either, or, for those in ``height_only``, a
    position without a height (the DEM has no value at their mean
    position); with ``fail_inversion`` every later RPC inversion fails."""
    real = start_mod.trace_points

    def traced(models, point_id, *args, **kwargs):
        est = real(models, point_id, *args, **kwargs)
        lost = np.isin(est.point_id, points)
        lon, lat, h = est.lon.copy(), est.lat.copy(), est.h.copy()
        h[lost] = np.nan
        lost &= ~np.isin(est.point_id, list(height_only))
        lon[lost] = lat[lost] = np.nan
        if fail_inversion:
            def failing(self, sample, line, h, **kw):
                n = np.asarray(sample).size
                return SimpleNamespace(lon=np.zeros(n), lat=np.zeros(n),
                                       converged=np.zeros(n, bool), iterations=30)
            monkeypatch.setattr(RpcModel, "localize", failing)
        return replace(est, lon=lon, lat=lat, h=h)
    monkeypatch.setattr(start_mod, "trace_points", traced)


def _by_hand(problem, bad, height_of_image):
    """Each measurement of the ``bad`` points localised alone at its
    image's fallback height, averaged per point: lon, lat, h."""
    out = {}
    for p in bad:
        pts = []
        for m in np.nonzero(problem.obs_point == p)[0]:
            j = problem.obs_image[m]
            hk = height_of_image(j)
            loc = problem.rpcs[j].localize(np.array([problem.sample[m]]),
                                           np.array([problem.line[m]]), np.array([hk]))
            assert loc.converged[0]
            pts.append((loc.lon[0], loc.lat[0], hk))
        out[p] = np.mean(pts, axis=0)
    return out


def test_gcps_start_at_their_survey_the_others_on_the_dem(case):
    problem, dem, _ = case
    state, est = initial_state(problem, dem)
    ctl = problem.role == Role.CONTROL
    assert np.array_equal(state.lon[ctl], problem.survey[ctl, 0])
    assert np.array_equal(state.lat[ctl], problem.survey[ctl, 1])
    assert np.array_equal(state.h[ctl], problem.survey[ctl, 2])
    free = ~ctl
    assert np.allclose(state.h[free], dem.sample(state.lon[free], state.lat[free]), atol=1e-6)
    assert np.array_equal(state.bias, np.zeros((problem.n_images, 6)))
    assert est.notes == ()


def test_points_without_a_dem_height_start_on_their_rays_at_the_median(case, monkeypatch):
    """Seven tie and check points lose their DEM height, one of them with
    a single measurement, two of them keeping a position: each starts at
    the mean of its rays localised at the DEM's median height, the note
    counts them and names the first five."""
    problem, dem, _ = case
    free = np.nonzero(problem.role != Role.CONTROL)[0]
    bad = free[:7]
    problem = _keep_one(problem, bad[2])
    _missing(monkeypatch, problem.point_ids[bad], height_only=problem.point_ids[bad[4:6]])
    state, est = initial_state(problem, dem)
    h0 = dem.fallback_height
    want = _by_hand(problem, bad, lambda j: h0)
    for p in bad:
        assert state.lon[p] == pytest.approx(want[p][0], abs=1e-10)
        assert state.lat[p] == pytest.approx(want[p][1], abs=1e-10)
        assert state.h[p] == pytest.approx(h0, abs=1e-9)
    others = np.setdiff1d(np.arange(problem.n_points), bad)
    assert np.all(np.isfinite(state.lon[others]))
    ids = ", ".join(problem.point_ids[bad[:5]])
    assert est.notes == (
        f"7 of {problem.n_points} points have no DEM height under their rays (outside the "
        f"DEM's cover or on nodata; e.g. {ids}): they start at the DEM's median height "
        f"({h0:.1f} m), and their heights come from their rays with a weak pull to it (sigma "
        f"{dem.fallback_sigma:.0f} m) in the 3D methods; the planar methods keep them at that "
        "height.",)


def test_a_dem_without_a_fallback_height_takes_each_images_height_offset(case, monkeypatch):
    problem, dem, _ = case
    bad = np.nonzero(problem.role != Role.CONTROL)[0][:3]
    _missing(monkeypatch, problem.point_ids[bad])

    class Bare:
        """The DEM without its fallback height and sigma."""
        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, name):
            if name.startswith("fallback"):
                raise AttributeError(name)
            return getattr(self.inner, name)

    state, est = initial_state(problem, Bare(dem))
    want = _by_hand(problem, bad, lambda j: problem.rpcs[j].height_off)
    for p in bad:
        assert (state.lon[p], state.lat[p], state.h[p]) == pytest.approx(tuple(want[p]),
                                                                         abs=1e-10)
    assert "(nan m)" in est.notes[0] and "sigma nan m" in est.notes[0]


@pytest.mark.parametrize("n_bad", [3, 5, 6, 7])
def test_points_that_cannot_be_placed_are_named(case, monkeypatch, n_bad):
    problem, dem, _ = case
    bad = np.nonzero(problem.role != Role.CONTROL)[0][:n_bad]
    _missing(monkeypatch, problem.point_ids[bad], fail_inversion=True)
    names = ", ".join(problem.point_ids[bad[:5]])
    more = " ..." if n_bad > 5 else ""
    with pytest.raises(MeasurementError) as err:
        initial_state(problem, dem)
    assert str(err.value) == (f"Point(s) {names}{more} cannot be placed: their rays reach "
                              "neither the DEM nor its median height (RPC inversion failed).")


def test_the_vendor_solution_holds_the_biases_with_loose_thresholds(case, monkeypatch):
    problem, dem, state = case
    calls = []

    def fake_iterate(problem, dem, models, settings, state, method):
        calls.append((problem, models, settings, state, method))
        return SimpleNamespace(state=state)
    monkeypatch.setattr(start_mod, "iterate", fake_iterate)
    models = np.full(problem.n_points, PointModel.FREE)
    tight = IterationSettings(max_iterations=30, tol_plane=1e-4, tol_height=1e-3,
                              tol_bias=1e-5, huber_k=2.5)
    vendor_solution(problem, dem, models, state, tight)
    held, got_models, ls, got_state, method = calls[-1]
    assert method == "vendor" and got_models is models and got_state is state
    assert (held.sigmas.bias, held.sigmas.bias_linear) == (1e-4, 1e-4)
    assert held.sigmas.dem == problem.sigmas.dem and held.role is problem.role
    assert (ls.max_iterations, ls.tol_plane, ls.tol_height, ls.tol_bias) == (10, 1e-2, 1e-2, 1.0)
    assert ls.huber_k == 2.5 and ls.precision is False
    loose = IterationSettings(max_iterations=4, tol_plane=0.5, tol_height=0.3, tol_bias=1e-5)
    vendor_solution(problem, dem, models, state, loose)
    ls = calls[-1][2]
    assert (ls.max_iterations, ls.tol_plane, ls.tol_height) == (4, 0.5, 0.3)


def test_the_vendor_datum_is_taken_for_free_networks_only(case, monkeypatch):
    problem, dem, state = case
    moved = replace(state, lon=state.lon + 1e-5, lat=state.lat - 2e-5, h=state.h + 3.0)
    monkeypatch.setattr(start_mod, "iterate", lambda *a, **k: SimpleNamespace(state=moved))
    models = np.full(problem.n_points, PointModel.FREE)
    assert not free_network(problem)
    assert vendor_reference(problem, dem, models, state, IterationSettings()) is None
    free = replace(problem, role=np.where(problem.role == Role.CONTROL, Role.CHECK,
                                          problem.role))
    assert free_network(free)
    ref = vendor_reference(free, dem, models, state, IterationSettings())
    assert np.array_equal(ref, np.stack([moved.lon, moved.lat, moved.h], axis=1))
    assert vendor_reference(free, dem, models, state, IterationSettings(datum=False)) is None
    # The warning every free-network run gives, as the user reads it.
    assert FREE_NETWORK_NOTE == (
        "No GCP: a free network. The block keeps the vendor RPCs' absolute position (the "
        "adjusted points keep the position, orientation, scale and shape of their intersection "
        "with the vendor's RPCs); only the images' relative biases are adjusted.")
