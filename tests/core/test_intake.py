"""The intake policy: every anomaly of a delivered dataset gets its action
(core/intake.py), and the block that remains adjusts like the clean one."""

import numpy as np
import pytest
from helpers import preset_spec, th1_srtm_block
from rpcblock.core.data import intake as it
from rpcblock.core.data.block import build_problem
from rpcblock.core.data.measurements import Measurements
from rpcblock.core.errors import MeasurementError
from rpcblock.core.simulate.block import subset, th1_like


@pytest.fixture(scope="module")
def block(simulated):
    return th1_srtm_block(simulated)


def _with(m, pid=(), iid=(), s=(), l=()):
    """``m`` with rows appended (pixels, RPC convention)."""
    return Measurements(np.r_[m.point_id, list(pid)].astype(str),
                        np.r_[m.image_id, list(iid)].astype(str),
                        np.r_[m.sample, list(s)], np.r_[m.line, list(l)],
                        np.arange(1, len(m) + len(pid) + 1))


@pytest.fixture(scope="module")
def scenario(block):
    from rpcblock.core.simulate.scenario import make_scenario
    return make_scenario(block, 8, "srtm_like")


def _surveyed(scenario):
    """GCP and check point dicts of the scenario (degrees, metres)."""
    pr = scenario.problem
    out = ({}, {})
    for k, p in enumerate(pr.point_ids.tolist()):
        if pr.role[k] != 2:
            out[pr.role[k]][p] = tuple(pr.survey[k])
    return out


def _clean(scenario):
    """The scenario's measurements (one row each, tie points in two images or
    more)."""
    pr = scenario.problem
    return Measurements(pr.point_ids[pr.obs_point], np.array(pr.image_ids)[pr.obs_image],
                        pr.sample, pr.line, np.arange(1, pr.n_obs + 1))


def test_a_clean_block_has_no_anomaly(block, scenario):
    gcp, chk = _surveyed(scenario)
    m = _clean(scenario)
    r = it.admit(block.rpcs, m, gcp, chk)
    assert r.anomalies == () and len(r.meas) == len(m)
    assert set(r.status) == {it.USED} and set(r.models) == set(block.rpcs)


def test_duplicates_identical_kept_once_conflicting_excluded(block, scenario):
    m = _clean(scenario)
    a, b = 0, 5
    bad = _with(m, [m.point_id[a], m.point_id[b]], [m.image_id[a], m.image_id[b]],
                [m.sample[a], m.sample[b] + 0.7], [m.line[a], m.line[b]])
    r = it.admit(block.rpcs, bad)
    cases = {x.case.split(" (")[0]: x for x in r.anomalies}
    assert cases["identical duplicate rows"].count == 1
    assert cases["conflicting duplicates"].first == (f"{m.point_id[b]}@{m.image_id[b]}",)
    assert r.status[-2] == it.DROPPED_DUPLICATE and r.status[a] == it.USED
    assert r.status[b] == r.status[-1] == it.EXCLUDED_DUPLICATE
    # Its other measurement leaves a point seen once: a tie point (no survey
    # given here), so it goes too.
    assert len(r.meas) == len(m) - 2
    assert m.point_id[b] in " ".join(r.warnings()).split("tie points measured in one image")[1]
    with pytest.raises(MeasurementError, match="Strict intake: identical duplicate"):
        it.admit(block.rpcs, bad, strict=True)


def test_one_view_tie_excluded_unmeasured_gcp_ignored_one_view_check_kept(block, scenario):
    m = _clean(scenario)
    gcp, chk = _surveyed(scenario)
    tie = next(p for p in m.point_id if p.startswith("T"))
    chk_id = next(iter(chk))
    rows = np.nonzero(m.point_id == tie)[0][1:].tolist() + \
        np.nonzero(m.point_id == chk_id)[0][1:].tolist()
    keep = np.ones(len(m), bool)
    keep[rows] = False
    cut = Measurements(m.point_id[keep], m.image_id[keep], m.sample[keep], m.line[keep],
                       m.row[keep])
    gcp = dict(gcp, NOWHERE=(0.0, 0.0, 0.0))
    r = it.admit(block.rpcs, cut, gcp, chk)
    msgs = " ".join(r.warnings())
    assert f"tie points measured in one image: 1 ({tie})" in msgs
    assert "GCPs without a measurement in the given images: 1 (NOWHERE)" in msgs
    assert r.one_view_checks == (chk_id,) and chk_id in r.check
    assert "NOWHERE" not in r.control and r.ignored_points["NOWHERE"][0] == "control"
    assert tie not in set(r.meas.point_id.tolist())
    problem = build_problem(r.models, r.meas, r.control, r.check)   # consistent now
    assert problem.n_obs == len(cut) - 1


def test_images_not_given_are_ignored_and_images_unmeasured_left_out(block, scenario):
    m = _clean(scenario)
    models = dict(block.rpcs)
    first = sorted(models)[0]
    sub = {k: v for k, v in models.items() if k != first}
    sub["EXTRA"] = models[first]
    r = it.admit(sub, m)
    assert f"measurements of images not given: 1 ({first})" in r.warnings()[0]
    assert "EXTRA" in r.left_out_images and "EXTRA" not in r.models
    assert np.all(r.status[m.image_id == first] == it.IGNORED_IMAGE)
    # Tie points of the dropped image that are left with one view go too.
    assert set(r.meas.image_id.tolist()) == set(models) - {first}
    with pytest.raises(MeasurementError, match="No measurement refers to an input image"):
        it.admit({"OTHER": models[first]}, m)


def test_outside_the_raster_used_outside_the_domain_excluded(block, scenario):
    m = _clean(scenario)
    img = m.image_id[0]
    rpc = block.rpcs[img]
    near = rpc.width + 3.0                                  # just beyond the last column
    far = rpc.samp_off + 2.0 * rpc.samp_scale               # beyond the RPC's domain
    k = np.nonzero(m.image_id == img)[0][:2]
    s = m.sample.copy()
    s[k[0]], s[k[1]] = near, far
    r = it.admit(block.rpcs, Measurements(m.point_id, m.image_id, s, m.line, m.row))
    assert r.status[k[0]] == it.USED_OUTSIDE and r.status[k[1]] == it.EXCLUDED_DOMAIN
    with pytest.raises(MeasurementError, match="outside image"):
        build_problem(block.rpcs, Measurements(m.point_id, m.image_id, s, m.line, m.row))


def test_errors_stay_errors(block, scenario):
    gcp, chk = _surveyed(scenario)
    p = next(iter(gcp))
    with pytest.raises(MeasurementError, match=f"Point '{p}' is both a GCP and a check point"):
        it.admit(block.rpcs, _clean(scenario), gcp, dict(chk, **{p: gcp[p]}))


def test_real_valued_ids_match_text_ids():
    assert it.canonical_id(1.0) == "1" and it.canonical_id("12.00") == "12"
    assert it.canonical_id(" 7 ") == "7" and it.canonical_id("1.5") == "1.5"
    assert it.canonical_id("A1.0") == "A1.0" and it.canonical_id(None) == ""


def test_identical_duplicates_change_nothing(block, scenario):
    """Rows written twice by a tool: the adjustment is the clean one."""
    from rpcblock.core.adjust.planar import planar_adjustment
    sc = scenario
    m = _clean(sc)
    dup = _with(m, m.point_id[:50], m.image_id[:50], m.sample[:50], m.line[:50])
    gcp, chk = _surveyed(sc)
    r = it.admit(block.rpcs, dup, gcp, chk)
    assert r.anomalies[0].count == 50
    again = build_problem(r.models, r.meas, r.control, r.check, sc.problem.bias_model,
                          sc.problem.sigmas)
    a = planar_adjustment(sc.problem, sc.dem)
    b = planar_adjustment(again, sc.dem)
    assert np.array_equal(a.state.bias, b.state.bias)


def test_a_check_point_seen_once_is_placed_on_the_dem_in_every_method(simulated):
    """On a stereo block (TH-1-like N+F) a check point measured in one image
    only: the intake keeps it and says so, and each method, the bundle
    included, takes its height from the DEM (height_source "dem"): wholly
    in the adaptive method (its DEM share above every stereo point's),
    where the bundle intersects the stereo points."""
    from rpcblock.core.adjust.adaptive import adaptive_adjustment
    from rpcblock.core.adjust.bundle import bundle_adjustment
    from rpcblock.core.adjust.planar import planar_adjustment
    from rpcblock.core.adjust.result import height_source
    from rpcblock.core.simulate.scenario import make_scenario
    full = simulated(preset_spec(th1_like, ("srtm_like",)))
    sc = make_scenario(subset(full, cameras=("NAD", "FWD")), 8, "srtm_like")
    gcp, chk = _surveyed(sc)
    m = _clean(sc)
    one = next(iter(chk))
    drop = np.nonzero(m.point_id == one)[0][1:]
    keep = ~np.isin(np.arange(len(m)), drop)
    cut = Measurements(m.point_id[keep], m.image_id[keep], m.sample[keep], m.line[keep],
                       m.row[keep])
    r = it.admit(full.rpcs, cut, gcp, chk)
    assert r.one_view_checks == (one,)
    problem = build_problem(r.models, r.meas, r.control, r.check, sc.problem.bias_model,
                            sc.problem.sigmas)
    k = int(np.nonzero(problem.point_ids == one)[0][0])
    stereo = (problem.role == 1) & (problem.images_of_point() >= 2)
    for run in (bundle_adjustment, adaptive_adjustment, planar_adjustment):
        res = run(problem, sc.dem)
        source = height_source(problem, res)
        assert source[k] == "dem", run.__name__
        if run is bundle_adjustment:
            assert np.all(source[stereo] == "rays")
        if run is adaptive_adjustment:
            assert res.dem_share[k] > 0.999 > np.max(res.dem_share[stereo])


def test_ground_shift_is_where_the_refined_model_sees_the_vendor_pixel(block):
    """The datum-shift measure: under a bias (e0, f0) = (1.5, -0.8) px the
    vendor's pixel of a ground point shows the point ground_shift away; its
    vendor projection is the pixel minus the correction (to 1e-3 px)."""
    from rpcblock.core.geometry.geodesy import metres_per_degree
    from rpcblock.core.products.accuracy import ground_shift
    rpc = next(iter(block.rpcs.values()))
    lon, lat, h = rpc.lon_off + 0.01, rpc.lat_off - 0.01, rpc.height_off
    e = np.array([1.5, 0.0, 0.0, -0.8, 0.0, 0.0])
    d = ground_shift(rpc, e, lon, lat, h)[0]
    mx, my = metres_per_degree(np.array([lat]))
    s0, l0 = rpc.project(np.array([lon]), np.array([lat]), np.array([h]))
    s1, l1 = rpc.project(np.array([lon + d[0] / mx[0]]), np.array([lat + d[1] / my[0]]),
                         np.array([h]))
    assert abs((s1[0] + 1.5) - s0[0]) < 1e-3 and abs((l1[0] - 0.8) - l0[0]) < 1e-3
    assert np.hypot(*d) > 1.0
