"""The simulator's physics is right, not only self-consistent."""

from dataclasses import replace

import numpy as np
import pytest
from helpers import preset_spec
from rpcblock.core.geometry.angles import intersection_angles
from rpcblock.core.geometry.geodesy import ecef_to_geodetic, enu_basis, metres_per_degree
from rpcblock.core.simulate.block import generate, subset, th1_like, zy3_like


@pytest.fixture(scope="module")
def th1(simulated):
    return simulated(th1_like(), with_dems=False)


@pytest.fixture(scope="module")
def zy3(simulated):
    return simulated(zy3_like(), with_dems=False)


@pytest.mark.parametrize("name", ["th1", "zy3"])
def test_round_trip_image_ground_image(name, request):
    block = request.getfixturevalue(name)
    rng = np.random.default_rng(0)
    for im in block.images:
        for cam in (im.true_camera, im.vendor_camera):
            s = rng.uniform(0, cam.width - 1, 500)
            l = rng.uniform(0, cam.height - 1, 500)
            h = rng.uniform(block.true_h.min(), block.true_h.max(), 500)
            lon, lat = cam.image_to_ground(s, l, h)
            s2, l2 = cam.ground_to_image(lon, lat, h)
            assert np.abs(s2 - s).max() < 1e-6 and np.abs(l2 - l).max() < 1e-6, im.image_id


@pytest.mark.parametrize("name", ["th1", "zy3"])
def test_adjacent_pixels_are_one_gsd_apart(name, request):
    """Cross-track from the camera ifov, along-track from the line rate: both
    must give the configured GSD on the ellipsoid at the image centre (1 %)."""
    block = request.getfixturevalue(name)
    gsd = {c.name: c.gsd for c in block.spec.cameras}
    for im in block.images:
        cam = im.true_camera
        c, r = cam.c0, cam.height / 2
        lon, lat = cam.image_to_ground([c, c + 1, c], [r, r, r + 1], 0.0)
        mx, my = metres_per_degree(lat[0])
        cross = np.hypot((lon[1] - lon[0]) * mx, (lat[1] - lat[0]) * my)
        along = np.hypot((lon[2] - lon[0]) * mx, (lat[2] - lat[0]) * my)
        assert cross == pytest.approx(gsd[im.camera], rel=0.01), im.image_id
        assert along == pytest.approx(gsd[im.camera], rel=0.01), im.image_id


@pytest.mark.parametrize("name,tilt", [("th1", 25.0), ("zy3", 22.0)])
def test_view_angles(name, tilt, request):
    """Off-nadir angle of the line of sight at the satellite: ±tilt for
    forward/backward (within the cross-track pointing), ~0 for nadir."""
    block = request.getfixturevalue(name)
    for im in block.images:
        cam = im.true_camera
        d, pos = cam.view_vector([cam.c0], [cam.height / 2])
        lon, lat, _ = ecef_to_geodetic(pos)
        _, _, up = enu_basis(lon, lat)
        off_nadir = np.degrees(np.arccos(-np.sum(d * up, axis=1)))[0]
        expected = {"FWD": tilt, "NAD": 0.0, "BWD": tilt}[im.camera]
        assert abs(off_nadir - expected) < 1.5, (im.image_id, off_nadir)


def _angle_classes(block):
    m = block.measurements
    table = intersection_angles(block.rpcs, m.point_id, m.image_id, m.sample, m.line)
    classes = {}
    for a, b, ang, n in table.pairs():
        pa, _, ca = a.split("_")
        pb, _, cb = b.split("_")
        if ca == cb:
            key = "same camera, same pass" if pa == pb else "same camera, other pass"
        elif "NAD" in (ca, cb):
            key = "nadir vs forward/backward"
        else:
            key = "forward vs backward"
        classes.setdefault(key, []).append(ang)
    return classes


@pytest.mark.parametrize("name", ["th1", "zy3"])
def test_intersection_angles_look_like_table_1(name, request):
    classes = _angle_classes(request.getfixturevalue(name))
    ranges = {"same camera, same pass": (0.002, 0.01), "same camera, other pass": (2.0, 3.0),
              "nadir vs forward/backward": (22.0, 28.0), "forward vs backward": (44.0, 55.0)}
    for key, values in classes.items():
        lo, hi = ranges[key]
        assert lo <= min(values) and max(values) <= hi, (key, min(values), max(values))
    assert "same camera, same pass" in classes and "forward vs backward" in classes
    if name == "th1":
        assert "same camera, other pass" in classes


def _vendor_errors_m(block):
    m = block.measurements
    index = {p: k for k, p in enumerate(block.point_id.tolist())}
    k = np.array([index[p] for p in m.point_id.tolist()])
    gsd = {c.name: c.gsd for c in block.spec.cameras}
    out = []
    for im in block.images:
        sel = m.image_id == im.image_id
        s, l = im.rpc.project(block.true_lon[k[sel]], block.true_lat[k[sel]], block.true_h[k[sel]])
        out.append(np.hypot(s - block.true_sample[sel], l - block.true_line[sel]) * gsd[im.camera])
    return np.concatenate(out)


def test_vendor_errors_have_the_configured_size():
    base = replace(th1_like(), n_scenes=1, passes=th1_like().passes[:1], attitude_sigma_arcsec=0.0,
                   drift_sigma_arcsec_s=0.0, ephemeris_sigma=0.0, camera_sigma_arcsec=0.0,
                   scene_sigma_arcsec=0.0)
    # No error configured: only the RPC fit remains (far below 0.01 pixel).
    clean = generate(base, with_dems=False)
    assert np.max(_vendor_errors_m(clean)) < 0.01 * 5.0
    # Errors grow linearly with the configured attitude sigma, and 10" at
    # ~500-550 km range is 24-27 m per axis on average.
    e1 = _vendor_errors_m(generate(replace(base, attitude_sigma_arcsec=10.0), with_dems=False))
    e2 = _vendor_errors_m(generate(replace(base, attitude_sigma_arcsec=20.0), with_dems=False))
    assert np.allclose(e2, 2 * e1, rtol=0.02)
    # The yaw part is small at the scene centre; roll and pitch dominate.
    arc = 10.0 * np.pi / (180 * 3600)
    assert 0.2 * arc * 500e3 < np.sqrt(np.mean(e1 ** 2)) < 3 * arc * 560e3


def test_preset_bias_sizes(th1, zy3):
    """Level-1B TH-1: a few metres; level-1A ZY-3: tens of metres."""
    assert 1.0 < np.sqrt(np.mean(_vendor_errors_m(th1) ** 2)) < 10.0
    assert 10.0 < np.sqrt(np.mean(_vendor_errors_m(zy3) ** 2)) < 60.0


@pytest.mark.parametrize("name", ["th1", "zy3"])
def test_rpc_fit_error_far_below_a_hundredth_of_a_pixel(name, request):
    block = request.getfixturevalue(name)
    assert max(im.fit_max_error for im in block.images) < 1e-3


def test_presets_have_the_papers_point_counts(th1, zy3):
    assert (th1.role == "surveyed").sum() == 26 and (th1.role == "tie").sum() == 32
    assert (zy3.role == "surveyed").sum() == 52 and (zy3.role == "tie").sum() == 25
    assert len(th1.images) == 12 and len(zy3.images) == 9
    # Every point is measured, surveyed points in several images.
    for b in (th1, zy3):
        counts = {p: 0 for p in b.point_id}
        for p in b.measurements.point_id:
            counts[p] += 1
        assert min(counts.values()) >= 2


def test_measurement_noise_has_the_configured_sigma(zy3):
    m = zy3.measurements
    index = {p: k for k, p in enumerate(zy3.point_id.tolist())}
    tie = np.array([zy3.role[index[p]] == "tie" for p in m.point_id.tolist()])
    r = np.r_[m.sample - zy3.true_sample, m.line - zy3.true_line]
    tie2 = np.r_[tie, tie]
    assert np.std(r[tie2]) == pytest.approx(zy3.spec.image_sigma_tp, rel=0.25)
    assert np.std(r[~tie2]) == pytest.approx(zy3.spec.image_sigma_gcp, rel=0.25)


def test_deterministic_and_seeded():
    """Same spec, same block. Run-to-run differences are bounded by 1e-8 pixel:
    numpy's vectorised math on this machine is not bitwise reproducible at the
    1e-10 pixel level (see the README), far below any figure reported."""
    a = generate(th1_like(), with_dems=False)
    b = generate(th1_like(), with_dems=False)
    c = generate(replace(th1_like(), seed=7), with_dems=False)
    assert np.array_equal(a.true_lon, b.true_lon) and np.array_equal(a.point_id, b.point_id)
    assert np.array_equal(a.measurements.image_id, b.measurements.image_id)
    assert np.abs(a.measurements.sample - b.measurements.sample).max() < 1e-8
    assert np.abs(a.measurements.line - b.measurements.line).max() < 1e-8
    for im in a.images:
        s1, l1 = im.rpc.project(a.true_lon, a.true_lat, a.true_h)
        s2, l2 = b.image(im.image_id).rpc.project(a.true_lon, a.true_lat, a.true_h)
        assert np.abs(s1 - s2).max() < 1e-8 and np.abs(l1 - l2).max() < 1e-8
    assert not np.array_equal(a.true_lon, c.true_lon)


def test_subset_keeps_errors_and_points(th1):
    nad = subset(th1, cameras=("NAD",))
    assert {im.camera for im in nad.images} == {"NAD"} and len(nad.images) == 4
    assert set(nad.measurements.image_id.tolist()) == {im.image_id for im in nad.images}
    im = nad.image("P1_S01_NAD")
    assert im.rpc is th1.image("P1_S01_NAD").rpc


def test_dem_errors_are_as_configured(simulated):
    from rpcblock.core.simulate.output import summary
    spec = preset_spec(th1_like)
    block = simulated(spec)
    s = summary(block)
    srtm, aster = s["dems"]["srtm_like"], s["dems"]["aster_like"]
    # Bias, tilt and noise add up; the 90 m grid also smooths the terrain.
    for d, spec_d in ((srtm, spec.dems[0]), (aster, spec.dems[1])):
        expected = np.hypot(spec_d.bias, spec_d.noise_sigma)
        assert 0.7 * expected < d["rms_error_grid_m"] < 1.6 * expected


def test_large_block_mode():
    """Hundreds of images and tens of thousands of tie points come from the
    same physics; here a small instance (the benchmarks use 1,000 images and
    10^5 points, generated in about 20 s)."""
    from rpcblock.core.simulate.block import large_block
    block = generate(large_block(n_images=150, n_points=5000), with_dems=False)
    m = block.measurements
    _, inv = np.unique(m.point_id, return_inverse=True)
    per_point = np.bincount(inv)
    assert 130 <= len(block.images) <= 170
    assert np.median(per_point) >= 4 and per_point.size > 0.95 * block.point_id.size
    assert max(im.fit_max_error for im in block.images) < 0.01
    # Strips side by side: the block is wider than one swath.
    from rpcblock.core.simulate.block import block_extent
    _, across, _ = block_extent(block.spec)
    assert across[1] - across[0] > 2 * 2000 * 5.0
