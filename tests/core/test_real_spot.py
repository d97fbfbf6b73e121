"""The real SPOT-7 same-orbit pair of ../shared/data/spot_tibesti: DIMAP RPCs
read without pixels, 115,109 tie points imported from MicMac MMVII files, the
vendor's conversion points, no GCP. The free network must converge and keep
the vendor's absolute position. The adjustments are slow (about 30 s each):
run with --full; bench/spot_tibesti.py prints the figures."""

import numpy as np
import pytest
from helpers import shared

IMAGES = ("PMUL-SPOT_1A", "PMUL-SPOT_1B")


def conversion_points(image_id):
    """The vendor's conversion points: line, column (DIMAP, 1-based pixel
    centres), lon, lat (degrees), h (metres), shape (18, 5)."""
    path = shared("spot_tibesti", f"verif_{image_id[-2:]}.txt")
    return np.array([[float(v) for v in row.split()[1:6]] for row in open(path)
                     if row.startswith("<Pt>")])


@pytest.fixture(scope="module")
def spot():
    from rpcblock.core.data.block import BiasModel, Sigmas, build_problem
    from rpcblock.core.data.importers import read_multiple_points
    from rpcblock.core.data.intake import admit
    from rpcblock.core.data.measurements import Measurements
    from rpcblock.core.geometry.dem import Dem
    from rpcblock.core.geometry.rpcformats import read_rpc
    models = {i: read_rpc(shared("spot_tibesti", f"RPC_{i[-2:]}.xml"), i) for i in IMAGES}
    imp = read_multiple_points([shared("spot_tibesti", f"{i}.tif.csv") for i in IMAGES])
    meas = Measurements.from_rows(imp.point_id, imp.image_id, imp.sample, imp.line)
    intake = admit(models, meas)
    problem = build_problem(intake.models, intake.meas, {}, {}, BiasModel.AFFINE,
                            Sigmas(dem=50.0))
    m = models[IMAGES[0]]
    # No DEM comes with the pair: a flat one at the block's mean height, the
    # weakest a user could give (the bundle needs it for start values only).
    dem = Dem(heights=np.full((200, 200), 1340.0), crs_wkt="", path="flat",
              geotransform=(m.lon_off - 1.0, 0.01, 0.0, m.lat_off + 1.0, 0.0, -0.01))
    return problem, dem, imp, intake


def test_the_dimap_rpc_without_pixels_reproduces_the_vendor_conversion(spot):
    """Read from the XML alone (its size from the validity domain), the
    model puts the vendor's 18 conversion points of each image at their
    pixel, 1-based there, 0-based here, within 1e-3 px."""
    problem = spot[0]
    for j, image_id in enumerate(problem.image_ids):
        rpc = problem.rpcs[j]
        v = conversion_points(image_id)
        s, l = rpc.project(v[:, 2], v[:, 3], v[:, 4])
        assert np.max(np.abs(s - (v[:, 1] - 1.0))) < 1e-3
        assert np.max(np.abs(l - (v[:, 0] - 1.0))) < 1e-3
    assert (problem.rpcs[0].width, problem.rpcs[0].height) == (26917, 15189)


def test_the_mmvii_tie_points_import_as_two_image_tracks(spot):
    problem, _, imp, intake = spot
    assert imp.point_id.size == 230218 and list(imp.track_lengths) == [0, 0, 115109]
    assert intake.anomalies == () and problem.n_points == 115109
    assert set(imp.image_id.tolist()) == set(IMAGES)


def _datum_shift(problem, result):
    """Per image, the largest ground shift (metres) of the adjusted model at
    the vendor's conversion points, and the block's: the largest shift of
    the two images' mean."""
    from rpcblock.core.data.block import to_pixel_params
    from rpcblock.core.products.accuracy import ground_shift
    params = to_pixel_params(problem, result.state.bias)
    shifts = []
    for j, image_id in enumerate(problem.image_ids):
        v = conversion_points(image_id)
        shifts.append(ground_shift(problem.rpcs[j], params[j], v[:, 2], v[:, 3], v[:, 4]))
    per_image = [float(np.max(np.hypot(*d.T))) for d in shifts]
    block = float(np.max(np.hypot(*(0.5 * (shifts[0] + shifts[1])).T)))
    return per_image, block


def _tie_rms(result):
    return float(np.sqrt(np.mean(result.residuals[~result.flagged] ** 2)))


@pytest.fixture(scope="module")
def vendor(spot):
    """The vendor's intersection: biases held at zero."""
    from rpcblock.core.adjust.kernel import IterationSettings, PointModel
    from rpcblock.core.adjust.start import initial_state, vendor_solution
    problem, dem = spot[:2]
    start, _ = initial_state(problem, dem)
    return start, vendor_solution(problem, dem, np.full(problem.n_points, PointModel.FREE),
                                  start, IterationSettings())


@pytest.mark.slow
@pytest.mark.parametrize("method", ["bundle", "adaptive"])
def test_the_free_pair_converges_and_keeps_the_vendor_datum(spot, vendor, method):
    """Both methods converge within the iteration limit (the bundle by its
    objective: single blunders keep creeping 0.2 m per iteration); the tie
    residuals fall from the vendor intersection's (0.28 px) to 0.2 px or less (the
    real relative bias, 0.3 px, is removed); each image moves by at most
    1 m at the vendor's conversion points (half the relative bias each),
    the block's mean by less than 0.1 m. Without the inner constraints
    (priors only, the earlier behaviour) the same run moves the images by
    more than 5 m: the constraints are what keeps the datum."""
    from rpcblock.core.adjust.adaptive import AdaptiveSettings, adaptive_adjustment
    from rpcblock.core.adjust.bundle import BundleSettings, bundle_adjustment
    from rpcblock.core.adjust.kernel import IterationSettings
    problem, dem = spot[:2]
    start, before = vendor
    if method == "bundle":
        def run(datum=True):
            return bundle_adjustment(problem, dem, BundleSettings(IterationSettings(datum=datum)),
                                     state=start)
    else:
        def run(datum=True):
            return adaptive_adjustment(problem, dem,
                                       AdaptiveSettings(IterationSettings(datum=datum)),
                                       state=start)
    r = run()
    assert r.converged, r.reason
    assert r.iterations <= 30
    assert _tie_rms(before) > 0.25 and _tie_rms(r) <= min(0.2, 0.75 * _tie_rms(before))
    per_image, block = _datum_shift(problem, r)
    assert max(per_image) < 1.0 and block < 0.1, (per_image, block)
    assert max(_datum_shift(problem, run(datum=False))[0]) > 5.0
