"""A plain QGIS has no highspy: the L1 refinement then solves its programs
with the structured interior point method (and SciPy's bundled HiGHS for the
programs without point columns). On the L1 cases of the suite it must give
HiGHS's results. The reference is HiGHS itself: through highspy when it is
installed, through SciPy's copy of HiGHS otherwise."""

import sys

import numpy as np
import pytest
from helpers import with_blunders
from rpcblock.core.adjust import lp
from rpcblock.core.adjust.l1 import L1Settings, l1_refinement
from rpcblock.core.adjust.planar import planar_adjustment
from rpcblock.core.products.accuracy import check_accuracy
from rpcblock.core.simulate.block import subset
from rpcblock.core.simulate.scenario import make_scenario


@pytest.fixture(scope="module")
def blocks(presets):
    return presets


REFERENCE = lp.LpSolver.HIGHSPY if lp.highspy_available() else lp.LpSolver.SCIPY


# (block, GCPs, DEM, polish, blunders): the L1 cases of test_adjustment,
# test_adaptive and the README's tables.
CASES = [
    ("th1", 8, "srtm_like", True, False),
    ("th1", 8, "srtm_like", False, False),
    ("th1", 0, "srtm_like", True, False),
    ("th1", 8, "srtm_like", True, True),
    pytest.param("zy3", 4, "aster_like", True, False, marks=pytest.mark.slow),
    # A degenerate program: the interior point bound stops short (ipm.STALL_GAP).
    pytest.param("zy3", 8, "srtm_like", False, False, marks=pytest.mark.slow),
    pytest.param("zy3", 8, "aster_like", True, False, marks=pytest.mark.slow),
]


@pytest.mark.parametrize("name,n_gcp,dem,polish,dirty", CASES)
def test_without_highspy_the_l1_refinement_gives_highs_results(blocks, monkeypatch, name,
                                                               n_gcp, dem, polish, dirty):
    sc = make_scenario(subset(blocks[name], cameras=("NAD",)), n_gcp, dem)
    prob = with_blunders(sc.problem, 0.05, seed=42, signed=True)[0] if dirty else sc.problem
    start = planar_adjustment(prob, sc.dem).state
    ref = l1_refinement(prob, sc.dem, start, L1Settings(polish=polish, solver=REFERENCE))
    monkeypatch.setitem(sys.modules, "highspy", None)          # import highspy -> ImportError
    assert not lp.highspy_available()
    got = l1_refinement(prob, sc.dem, start, L1Settings(polish=polish))
    assert ref.converged and got.converged, (ref.reason, got.reason)
    assert ref.timings["solver"] in ("highspy", "scipy-highs")
    assert got.timings["solver"] == "structured-ipm"
    # Every program's optimum is unique in its objective, not in its
    # solution, so the sequences of programs may part slightly: the final
    # objective agrees to 1e-4 and no program is refused by one solver only.
    assert got.history[-1]["objective"] == pytest.approx(ref.history[-1]["objective"], rel=1e-4)
    assert got.history[0]["lp_objective"] == pytest.approx(ref.history[0]["lp_objective"],
                                                           rel=1e-6)
    assert np.array_equal(got.flagged, ref.flagged)
    a, b = check_accuracy(prob, ref.state), check_accuracy(prob, got.state)
    # Same check-point accuracy: 1 % of it (the spread between two optimal
    # L1 solutions of one program), or 3 cm after the least-squares polish.
    tol = (lambda v: 0.03) if polish else (lambda v: 0.01 * v)
    assert abs(b.rms_plane - a.rms_plane) <= tol(a.rms_plane), (a.rms_plane, b.rms_plane)
    assert abs(b.rms_z - a.rms_z) <= tol(a.rms_z), (a.rms_z, b.rms_z)
