"""The 3D bundle adjustment's own logic, fast: the per-point geometry against
rays built independently (RPC localisation at two heights, ECEF through
pyproj), the split of a block into intersected points and points placed on
the DEM, the refusal of a block with too few intersectable points, and the
settings handed to the least-squares kernel."""

from dataclasses import FrozenInstanceError, replace

import numpy as np
import pytest
import rpcblock.core.adjust.bundle as bundle_mod
import rpcblock.core.adjust.convergence as convergence_mod
from helpers import preset_spec
from pyproj import Transformer
from rpcblock.core.adjust.bundle import (MIN_INTERSECTED, BundleSettings, IllConditionedError,
                                         bundle_adjustment)
from rpcblock.core.adjust.convergence import Geometry, point_geometry
from rpcblock.core.adjust.kernel import IterationSettings, PointModel
from rpcblock.core.adjust.start import FREE_NETWORK_NOTE, initial_state
from rpcblock.core.data.block import Problem, Role, linearise
from rpcblock.core.simulate.block import th1_like
from rpcblock.core.simulate.scenario import make_scenario

ECEF = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)


@pytest.fixture(scope="module")
def block(simulated):
    """TH-1-like, two passes of forward, nadir and backward scenes, 30 points."""
    return simulated(preset_spec(th1_like, ("srtm_like",), n_gcp=14, n_tp=16))


def _keep(problem: Problem, keep) -> Problem:
    """The problem with only the measurements ``keep`` (bool mask or
    indices, in that order)."""
    return replace(problem, obs_point=problem.obs_point[keep], obs_image=problem.obs_image[keep],
                   sample=problem.sample[keep], line=problem.line[keep],
                   obs_row=problem.obs_row[keep])


def _cut(problem, cut):
    """The problem with each point of ``cut`` (point index -> cameras)
    left with its first measurement in each of those cameras, in that
    order; the other points keep all theirs."""
    cam = np.array([problem.image_ids[j].rsplit("_", 1)[1] for j in problem.obs_image])
    order = []
    for i in range(problem.n_points):
        rows = np.nonzero(problem.obs_point == i)[0]
        if i in cut:
            rows = [rows[cam[rows] == c][0] for c in cut[i]]
        order.extend(rows)
    return _keep(problem, np.array(order))


def _thin(problem, n_single, n_double=0, n_triple=0, last_single=False):
    """The problem with the first ``n_single`` tie/check points cut to one
    nadir measurement (weak: one ray), the next ``n_double`` to their first
    nadir and forward rays, the next ``n_triple`` to a nadir, a forward and a
    backward ray, the nadir one first; the others keep all theirs (four to
    twelve: the points are seen by two passes and overlapping scenes).
    ``last_single`` cuts the last point to one ray as well."""
    free = np.nonzero(problem.role != Role.CONTROL)[0]
    cut = {}
    for i in free[:n_single]:
        cut[i] = ["NAD"]
    for i in free[n_single:n_single + n_double]:
        cut[i] = ["NAD", "FWD"]
    for i in free[n_single + n_double:n_single + n_double + n_triple]:
        cut[i] = ["NAD", "FWD", "BWD"]
    if last_single:
        cut[problem.n_points - 1] = ["NAD"]
    single = [i for i, c in cut.items() if len(c) == 1]
    return _cut(problem, cut), np.array(sorted(single))


@pytest.fixture(scope="module")
def scenario(block):
    return make_scenario(block, 8, "srtm_like")


@pytest.fixture(scope="module")
def thinned(scenario):
    """8 GCPs; six points with one ray (and the last point), three with two,
    three with three, the rest with four or more; and the DEM."""
    problem, single = _thin(scenario.problem, 6, 3, 3, last_single=True)
    return problem, single, scenario.dem


def _rays(problem):
    """Unit lines of sight (ECEF, downwards) of every measurement: the
    measured pixel localised at the RPC's height offset +- 300 m."""
    d = np.empty((problem.n_obs, 3))
    for j, rpc in enumerate(problem.rpcs):
        sel = problem.obs_image == j
        ends = []
        for h in (rpc.height_off - 300.0, rpc.height_off + 300.0):
            g = rpc.localize(problem.sample[sel], problem.line[sel], h)
            assert np.all(g.converged)
            ends.append(np.array(ECEF.transform(g.lon, g.lat, np.full(g.lon.size, h))).T)
        v = ends[0] - ends[1]
        d[sel] = v / np.linalg.norm(v, axis=1, keepdims=True)
    return d


def _pairwise_max_angles(problem):
    """Largest angle (degrees) between any two rays of each point."""
    d = _rays(problem)
    out = np.zeros(problem.n_points)
    for i in range(problem.n_points):
        v = d[problem.obs_point == i]
        c = np.clip(v @ v.T, -1.0, 1.0)
        out[i] = np.degrees(np.max(np.arccos(c)))
    return out


def test_point_angles_equal_the_largest_pairwise_angle_of_independent_rays(thinned):
    problem, single, dem = thinned
    state, _ = initial_state(problem, dem)
    geo = point_geometry(problem, state)
    ref = _pairwise_max_angles(problem)
    n_rays = problem.images_of_point()
    assert set(n_rays) >= {1, 2} and np.max(n_rays) >= 4
    assert np.all(geo.max_angle[single] < 1e-5)
    # Two rays, or a forward, a nadir and a backward one: the ray farthest
    # from the mean direction is an outer one, the largest angle is to the
    # other outer one.
    exact = (n_rays == 2) | (n_rays == 3)
    assert np.sum(n_rays == 3) == 3
    assert np.allclose(geo.max_angle[exact], ref[exact], rtol=0, atol=1e-6)
    # More rays: the angle to the ray farthest from the mean direction is at
    # least half the largest pairwise angle, never more; here, where the
    # rays of a camera are nearly parallel, within 1 %.
    many = n_rays > 3
    assert np.all(geo.max_angle[many] <= ref[many] + 1e-6)
    assert np.all(geo.max_angle[many] >= 0.99 * ref[many])


def test_rays_that_cannot_be_traced_are_left_out_of_the_angles(thinned, monkeypatch):
    """A line of sight that fails (NaN) counts for nothing: a point keeps
    the angle of its other rays, a point without any has angle 0."""
    problem, single, dem = thinned
    state, _ = initial_state(problem, dem)
    n_rays = problem.images_of_point()
    triple = np.nonzero(n_rays == 3)[0]
    # The forward ray of the first triple point (its second measurement).
    lost = [np.nonzero(problem.obs_point == triple[0])[0][1],
            np.nonzero(problem.obs_point == single[0])[0][0]]
    real = convergence_mod.stacked_lines_of_sight
    before = point_geometry(problem, state)

    def failing(stack, idx, sample, line):
        # Every measurement's ray, in the problem's order.
        assert len(idx) == problem.n_obs
        d = real(stack, idx, sample, line)
        d[lost] = np.nan
        return d
    monkeypatch.setattr(convergence_mod, "stacked_lines_of_sight", failing)
    geo = point_geometry(problem, state)
    ref = _pairwise_max_angles(problem)
    rays = _rays(problem)
    nad, bwd = (np.nonzero(problem.obs_point == triple[0])[0][k] for k in (0, 2))
    left = np.degrees(np.arccos(np.clip(rays[nad] @ rays[bwd], -1, 1)))
    assert geo.max_angle[triple[0]] == pytest.approx(left, abs=1e-6) and left < 0.7 * ref[triple[0]]
    assert geo.max_angle[single[0]] == 0.0
    others = np.setdiff1d(np.arange(problem.n_points), [triple[0], single[0]])
    assert np.array_equal(geo.max_angle[others], before.max_angle[others])


def test_point_condition_is_that_of_its_weighted_ray_jacobian(thinned):
    """The condition number of each point's 3 x 3 normal block equals the
    squared condition of its stacked, weighted 2k x 3 Jacobian (numpy's SVD);
    a point seen by one image has a singular block."""
    problem, single, dem = thinned
    state, _ = initial_state(problem, dem)
    geo = point_geometry(problem, state)
    lin = linearise(problem, state)
    w = 1.0 / problem.obs_sigma()
    for i in range(problem.n_points):
        rows = problem.obs_point == i
        B = (lin.B[rows] * w[rows, None, None]).reshape(-1, 3)
        if i in single:
            assert geo.condition[i] > 1e8
        else:
            assert geo.condition[i] == pytest.approx(np.linalg.cond(B) ** 2, rel=1e-6)
    assert np.all(geo.condition[np.setdiff1d(np.arange(problem.n_points), single)] < 1e3)


def _capture(monkeypatch):
    """Replace the kernel by a recorder: bundle_adjustment's call is kept."""
    calls = []

    def fake_iterate(problem, dem, models, settings, state, method, progress, exclude, **kw):
        calls.append(dict(models=models, settings=settings, state=state, method=method,
                          progress=progress, exclude=exclude, **kw))
        return "result"

    monkeypatch.setattr(bundle_mod, "iterate", fake_iterate)
    return calls


def test_the_defaults_are_those_documented():
    s = BundleSettings()
    assert (s.iteration, s.min_angle, s.max_condition) == (IterationSettings(), 5.0, 1e5)
    with pytest.raises(FrozenInstanceError):
        s.min_angle = 1.0
    with pytest.raises(FrozenInstanceError):
        Geometry(np.zeros(1), np.zeros(1)).max_angle = None


def test_weak_points_go_on_the_dem_and_the_warning_names_them(thinned):
    problem, single, dem = thinned
    state, _ = initial_state(problem, dem)
    r = bundle_adjustment(problem, dem, state=state)
    assert r.converged
    free = problem.role != Role.CONTROL
    on = np.isin(np.arange(problem.n_points), single)
    assert np.array_equal(r.dem_share == 1.0, on)
    assert np.all(r.dem_share[~on] == 0.0)
    assert np.allclose(r.state.h[on], dem.sample(r.state.lon[on], r.state.lat[on]))
    ids = problem.point_ids[single]
    n = len(single)
    assert r.warnings == (
        f"{n} of {int(free.sum())} tie/check points are seen under intersection angles below 5 "
        f"degrees or by one image (e.g. {', '.join(ids[:5])} ...); they are placed on the DEM, "
        f"the other {int(free.sum()) - n} are intersected.",)


@pytest.mark.parametrize("n", [5, 6])
def test_the_warning_names_five_weak_points_and_marks_more(scenario, n):
    problem, single = _thin(scenario.problem, n)
    r = bundle_adjustment(problem, scenario.dem,
                          BundleSettings(IterationSettings(max_iterations=1)))
    more = " ..." if n > 5 else ""
    assert f"(e.g. {', '.join(problem.point_ids[single[:5]])}{more}); they" in r.warnings[0]


def test_thresholds_of_angle_and_condition_decide_the_split(thinned, monkeypatch):
    problem, _, dem = thinned
    state, _ = initial_state(problem, dem)
    geo = point_geometry(problem, state)
    free = problem.role != Role.CONTROL
    calls = _capture(monkeypatch)
    inter = free & (geo.max_angle > 0)
    # Thresholds equal to a point's angle or condition keep it (strict
    # comparisons).
    a_mid = float(np.sort(geo.max_angle[inter])[inter.sum() // 2])
    c_mid = float(np.sort(geo.condition[inter])[inter.sum() // 2])
    for settings, weak in (
            (BundleSettings(min_angle=a_mid), geo.max_angle < a_mid),
            (BundleSettings(max_condition=c_mid), (geo.condition > c_mid) | (geo.max_angle < 5))):
        weak = weak & free
        assert 0 < weak.sum() < free.sum() - MIN_INTERSECTED * free.sum()
        bundle_adjustment(problem, dem, settings, state=state)
        models = calls[-1]["models"]
        assert np.array_equal(models, np.where(weak, PointModel.ON_DEM, PointModel.FREE))
        assert calls[-1]["warnings"][0].startswith(f"{int(weak.sum())} of {int(free.sum())} ")
    assert np.any(geo.max_angle[free] == a_mid) and np.any(geo.condition[free] == c_mid)


def test_settings_reach_the_kernel(thinned, monkeypatch):
    problem, _, dem = thinned
    state, _ = initial_state(problem, dem)
    calls = _capture(monkeypatch)
    exclude = np.zeros(problem.n_obs, bool)
    exclude[3] = True

    def progress(f):
        return False

    iteration = IterationSettings(max_iterations=7, tol_plane=0.02, tol_height=0.05,
                                  tol_bias=0.003, huber_k=1.7, precision=False, datum=False)
    s = BundleSettings(iteration, min_angle=5.0)
    assert bundle_adjustment(problem, dem, s, state=state, progress=progress,
                             exclude=exclude) == "result"
    c = calls[0]
    assert c["settings"] is iteration
    assert c["method"] == "bundle" and c["progress"] is progress and c["exclude"] is exclude
    assert c["state"] is state and c["datum"] is None
    # Without a start, the ray-traced start of the kernel.
    bundle_adjustment(problem, dem)
    start, _ = initial_state(problem, dem)
    for name in ("bias", "lon", "lat", "h"):
        assert np.array_equal(getattr(calls[1]["state"], name), getattr(start, name))


def test_a_free_network_is_held_in_the_vendor_datum(block, monkeypatch):
    sc = make_scenario(block, 0, "srtm_like")
    calls = _capture(monkeypatch)
    state, _ = initial_state(sc.problem, sc.dem)
    bundle_adjustment(sc.problem, sc.dem, state=state)
    bundle_adjustment(sc.problem, sc.dem, BundleSettings(IterationSettings(datum=False)),
                      state=state)
    held, loose = calls
    assert held["warnings"] == [FREE_NETWORK_NOTE] and loose["warnings"] == []
    assert loose["datum"] is None
    # The datum is the vendor RPCs' intersection of every point (metres
    # apart from the ray-traced start only by the RPC biases' disagreement).
    assert held["datum"].shape == (sc.problem.n_points, 3)
    assert np.all(np.isfinite(held["datum"]))
    assert np.max(np.abs(held["datum"][:, 2] - state.h)) > 0.0


def _weak_all_but(problem, n_left):
    """The problem with every tie/check point but the first ``n_left`` cut
    to one nadir measurement; two check points become GCPs so that 20
    points are free (10 % of them is exactly 2)."""
    chk = np.nonzero(problem.role == Role.CHECK)[0]
    role = problem.role.copy()
    role[chk[:2]] = Role.CONTROL
    p = replace(problem, role=role)
    free = np.nonzero(p.role != Role.CONTROL)[0]
    assert free.size == 20
    return _cut(p, {i: ["NAD"] for i in free[n_left:]})


def test_too_few_intersectable_points_are_refused_with_the_figures(scenario, monkeypatch):
    sc = scenario
    calls = _capture(monkeypatch)
    ok = _weak_all_but(sc.problem, 2)
    bundle_adjustment(ok, sc.dem)
    assert len(calls) == 1
    bad = _weak_all_but(sc.problem, 1)
    state, _ = initial_state(bad, sc.dem)
    angles = point_geometry(bad, state).max_angle[bad.role != Role.CONTROL]
    assert np.min(angles) < 1e-5
    with pytest.raises(IllConditionedError) as e:
        bundle_adjustment(bad, sc.dem, state=state)
    assert str(e.value) == (
        "Weak convergence geometry: 19 of 20 tie/check points are seen under intersection "
        f"angles below 5 degrees (smallest 0.0000, median {np.median(angles):.4f} degrees) or "
        "with an ill-conditioned normal block; fewer than 10% can be intersected, too few to "
        "fix the images. Their heights are not observable: use the adaptive method "
        "(Geo-position with Method \"Adaptive\", METHOD 3 in scripts: 3D points with DEM "
        "heights as observations), or the planar adjustment, which takes heights from the "
        "DEM.")


def test_conditions_and_height_units_of_scripted_normal_blocks(thinned, monkeypatch):
    """Each point's 3 x 3 normal block built from chosen eigenvalues and
    axes: its condition is their ratio, its height unit the square root of
    sum_k u_zk^2 / lambda_k (the up entry of the inverse), infinite where
    the condition reaches 1e12 or the block is singular."""
    problem, _, dem = thinned
    state, _ = initial_state(problem, dem)
    P = problem.n_points
    rng = np.random.default_rng(11)
    conds = np.array([10.0, 1e3, 5e11, 1.5e12, np.inf] * (P // 5 + 1))[:P]
    scale = np.exp(rng.uniform(np.log(0.05), np.log(400.0), P))
    lam = np.stack([scale / np.where(np.isinf(conds), np.inf, conds),
                    scale * rng.uniform(0.2, 0.9, P), scale], axis=1)
    U = np.linalg.qr(rng.normal(size=(P, 3, 3)))[0]
    Npp = np.einsum("pik,pk,pjk->pij", U, lam, U)
    monkeypatch.setattr(convergence_mod, "_normal_sum", lambda *a: Npp)
    geo = point_geometry(problem, state)
    finite = np.isfinite(conds)
    assert np.allclose(geo.condition[finite], conds[finite], rtol=1e-3)
    assert np.all(~np.isfinite(geo.condition[~finite]) | (geo.condition[~finite] > 1e14))
    regular = conds < 1e12
    with np.errstate(divide="ignore"):
        unit = np.sqrt(np.sum(U[:, 2, :] ** 2 / lam, axis=1))
    assert np.allclose(geo.height_unit[regular], unit[regular], rtol=1e-3)
    assert np.all(np.isinf(geo.height_unit[~regular]))
    # Units above and below a metre per pixel both occur.
    assert np.any(unit[regular] < 0.5) and np.any(unit[regular] > 2.0)
    # A geometry made without units has none (the DEM scatter then takes
    # every height as unknown).
    assert Geometry(np.zeros(1), np.zeros(1)).height_unit is None
