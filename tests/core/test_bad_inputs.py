"""Bad inputs get errors that name the point, image or field at fault."""

import numpy as np
import pytest
from helpers import th1_srtm_block
from rpcblock.core.adjust.kernel import IterationSettings
from rpcblock.core.adjust.planar import PlanarSettings, planar_adjustment
from rpcblock.core.data.block import BiasModel, build_problem, supported_bias_model
from rpcblock.core.data.measurements import Measurements
from rpcblock.core.errors import MeasurementError
from rpcblock.core.simulate.scenario import make_scenario


@pytest.fixture(scope="module")
def block(simulated):
    return th1_srtm_block(simulated)


def _meas(rows):
    return Measurements.from_rows(*zip(*rows))


def test_duplicated_pair_is_named():
    with pytest.raises(MeasurementError, match="point 'P1' is measured twice in image 'a'"):
        _meas([("P1", "a", 1, 2), ("P1", "a", 3, 4)])


def test_nan_and_text_coordinates_are_named():
    with pytest.raises(MeasurementError, match=r"row 2 \(point 'P2', image 'a'\): line"):
        _meas([("P1", "a", 1, 2), ("P2", "a", 3, float("nan"))])
    with pytest.raises(MeasurementError, match="sample = 'x12' is not a number"):
        _meas([("P1", "a", "x12", 2)])


def test_measurement_outside_its_image(block):
    m = block.measurements
    s = m.sample.copy()
    s[3] = -50.0
    bad = Measurements(m.point_id, m.image_id, s, m.line, m.row)
    with pytest.raises(MeasurementError, match=f"'{m.point_id[3]}'.*outside image "
                                               f"'{m.image_id[3]}'"):
        build_problem(block.rpcs, bad)


def test_tie_point_in_one_image_is_refused(block):
    m = block.measurements
    keep = ~((m.point_id == "T0001") & (np.arange(len(m)) != np.nonzero(m.point_id == "T0001")[0][0]))
    one = Measurements(m.point_id[keep], m.image_id[keep], m.sample[keep], m.line[keep],
                       m.row[keep])
    with pytest.raises(MeasurementError, match="Tie point 'T0001' is measured in one image only"):
        build_problem(block.rpcs, one)


def test_image_without_measurement_is_named(block):
    models = dict(block.rpcs)
    models["EXTRA"] = next(iter(models.values()))
    with pytest.raises(MeasurementError, match="EXTRA"):
        build_problem(models, block.measurements)


def test_few_gcps_fall_back_to_shift():
    assert supported_bias_model(BiasModel.AFFINE, 2)[0] is BiasModel.SHIFT
    assert "needs 3 GCPs" in supported_bias_model(BiasModel.SHIFT_DRIFT, 1)[1]
    assert supported_bias_model(BiasModel.AFFINE, 0) == (BiasModel.AFFINE, None)
    assert supported_bias_model(BiasModel.AFFINE, 3) == (BiasModel.AFFINE, None)


def test_iteration_limit_is_reported_not_hidden(block):
    sc = make_scenario(block, 8, "srtm_like")
    r = planar_adjustment(sc.problem, sc.dem, PlanarSettings(IterationSettings(max_iterations=1)))
    assert not r.converged and r.reason == "iteration limit of 1 reached" and r.iterations == 1


def test_points_off_the_dem_cover_start_at_its_median_height(block):
    """Half the DEM is nodata up to its edge (partial cover): the run goes
    on, the points there start at the DEM's median height and the note says
    how many; the other half is adjusted as with the full DEM."""
    from rpcblock.core.adjust.start import initial_state
    from rpcblock.core.geometry.dem import Dem
    sc = make_scenario(block, 8, "srtm_like")
    z = sc.dem.heights.copy()
    z[:, : z.shape[1] // 2] = np.nan
    half = Dem(heights=z, geotransform=sc.dem.geotransform, crs_wkt="")
    state, est = initial_state(sc.problem, half)
    at_median = (state.h == half.fallback_height) & (sc.problem.role != 0)
    assert at_median.sum() > 10
    assert f"{at_median.sum()} of {sc.problem.n_points} points" in est.notes[0]
    assert np.all(np.isfinite(state.lon))
    # Their start is their rays at that height: within the height error
    # times the (nadir) view angle of the start on the full DEM, not metres off.
    full, _ = initial_state(sc.problem, sc.dem)
    from rpcblock.core.geometry.geodesy import metres_per_degree
    mx, my = metres_per_degree(full.lat[at_median])
    gap = np.hypot((state.lon - full.lon)[at_median] * mx, (state.lat - full.lat)[at_median] * my)
    assert np.max(gap) < 20.0, np.max(gap)
    r = planar_adjustment(sc.problem, half, state=state)
    assert np.all(np.isfinite(r.state.lon)) and r.converged


@pytest.mark.parametrize("views", [("NAD",), ("NAD", "FWD")])
def test_adaptive_goes_on_over_missing_dem_cover(simulated, views):
    """The 3D method with half the DEM missing: points there keep a weak
    pull to the DEM's median height and the block still converges; the
    check points on the covered half are about as good as with the full
    DEM (the baseline), within 25 %."""
    from rpcblock.core.adjust.adaptive import adaptive_adjustment
    from rpcblock.core.geometry.dem import Dem
    from rpcblock.core.products.accuracy import check_accuracy
    sc = make_scenario(th1_srtm_block(simulated, views), 8, "srtm_like")
    z = sc.dem.heights.copy()
    z[:, : z.shape[1] // 2] = np.nan
    half = Dem(heights=z, geotransform=sc.dem.geotransform, crs_wkt="")
    full = adaptive_adjustment(sc.problem, sc.dem)
    r = adaptive_adjustment(sc.problem, half)
    assert r.converged
    acc, base = check_accuracy(sc.problem, r.state), check_accuracy(sc.problem, full.state)
    covered = np.isfinite(half.sample(*[sc.problem.survey[np.isin(sc.problem.point_ids,
                                                                  acc.point_ids), i]
                                        for i in (0, 1)]))
    assert covered.sum() >= 5
    plane = np.hypot(acc.dx, acc.dy)[covered]
    plane0 = np.hypot(base.dx, base.dy)[covered]
    assert np.sqrt(np.mean(plane ** 2)) < 1.25 * np.sqrt(np.mean(plane0 ** 2))
