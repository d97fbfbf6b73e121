"""The structured interior point method for large L1 programs: same optimum
as HiGHS on the programs of a simulated block, same L1 refinement."""

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp
from rpcblock.core.adjust import lp
from rpcblock.core.adjust.ipm import PointColumns, solve_l1_structured
from rpcblock.core.adjust.kernel import IterationSettings
from rpcblock.core.adjust.l1 import L1_ITERATION, L1Settings, _Frame, _program, l1_refinement
from rpcblock.core.adjust.lp import LpSolver
from rpcblock.core.adjust.planar import PlanarSettings, planar_adjustment
from rpcblock.core.errors import CancelledError
from rpcblock.core.simulate.block import generate, large_block
from rpcblock.core.simulate.scenario import make_scenario

#: HiGHS is the reference: through highspy, or SciPy's copy without it.
HIGHS = LpSolver.HIGHSPY if lp.highspy_available() else LpSolver.SCIPY
#: The L1 refinement's iteration without the precision (not compared here).
FAST = replace(L1_ITERATION, precision=False)


@pytest.fixture(scope="module")
def block_program():
    sc = make_scenario(generate(large_block(12, 800)), 8, "srtm_like")
    p = planar_adjustment(sc.problem, sc.dem, PlanarSettings(IterationSettings(precision=False)))
    active = list(sc.problem.bias_model.active)
    G, b = _program(sc.problem, sc.dem, p.state, _Frame(p.state.lon, p.state.lat), 1,
                    sc.problem.obs_sigma(), active)
    nb = sc.problem.n_images * len(active)
    return sc, p, G, b, PointColumns(nb, sc.problem.n_points, 3, len(active))


@pytest.mark.parametrize("bound", [0.05, 2.0])
def test_same_optimum_as_highspy(block_program, bound):
    """Tight bounds (many active) and loose ones (few)."""
    _, _, G, b, pc = block_program
    lo, hi = np.full(G.shape[1], -bound), np.full(G.shape[1], bound)
    # HiGHS is the reference: through highspy, or SciPy's copy without it.
    a = lp.solve_l1(G, b, lo, hi, prefer=HIGHS)
    s = lp.solve_l1(G, b, lo, hi, prefer=LpSolver.STRUCTURED, points=pc)
    assert a.solver in ("highspy", "scipy-highs") and s.solver == "structured-ipm"
    assert np.all(s.z >= lo - 1e-12) and np.all(s.z <= hi + 1e-12)
    # Within the tolerance the L1 refinement asks for (a relative gap of
    # 1e-6, proven by the method's own lower bound), never below the optimum;
    # asked for more, it gets more.
    assert s.objective == pytest.approx(a.objective, rel=1e-6)
    assert s.objective >= a.objective * (1 - 1e-9)
    tight = solve_l1_structured(G, b, lo, hi, pc, tol=1e-9)
    assert tight.objective == pytest.approx(a.objective, rel=1e-8)
    # Both are optimal; the objective is what an L1 solution is unique in, and
    # the start (z = 0) is far worse.
    assert s.objective < 0.99 * np.abs(b).sum()


@pytest.mark.highspy
def test_auto_picks_the_structured_method_for_large_programs(block_program, monkeypatch):
    _, _, G, b, pc = block_program
    lo, hi = np.full(G.shape[1], -1.0), np.full(G.shape[1], 1.0)
    assert lp.solve_l1(G, b, lo, hi, points=pc).solver == "highspy"
    monkeypatch.setattr(lp, "STRUCTURED_MIN_ROWS", G.shape[0] - 1)
    assert lp.solve_l1(G, b, lo, hi, points=pc).solver == "structured-ipm"
    assert lp.solve_l1(G, b, lo, hi).solver == "highspy"      # structure unknown


def test_l1_refinement_is_the_same_with_either_solver(block_program):
    """The L1 solution itself is not unique (a point may slide along a
    segment at equal cost), so the two solvers must reach the same
    objective; with the polish, which is least squares, the same points."""
    sc, p, *_ = block_program
    ra = l1_refinement(sc.problem, sc.dem, p.state, L1Settings(FAST, solver=HIGHS))
    rs = l1_refinement(sc.problem, sc.dem, p.state,
                       L1Settings(FAST, solver=LpSolver.STRUCTURED))
    assert rs.timings["solver"] == "structured-ipm"
    assert ra.history[-1]["objective"] == pytest.approx(rs.history[-1]["objective"], rel=1e-6)
    ra = l1_refinement(sc.problem, sc.dem, p.state, L1Settings(FAST, solver=HIGHS, polish=True))
    rs = l1_refinement(sc.problem, sc.dem, p.state,
                       L1Settings(FAST, solver=LpSolver.STRUCTURED, polish=True))
    d = np.hypot((ra.state.lon - rs.state.lon) * 85e3, (ra.state.lat - rs.state.lat) * 111e3)
    assert np.max(d) < 0.05                                       # metres
    assert np.array_equal(ra.flagged, rs.flagged)
    assert ra.state.dem_bias[0] == pytest.approx(rs.state.dem_bias[0], abs=0.05)


def test_rows_touching_two_points_are_refused():
    G = sp.csr_matrix(np.array([[1.0, 0, 0, 1.0, 0, 0], [0, 1.0, 0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="more than one point"):
        solve_l1_structured(G, np.ones(2), -np.ones(6), np.ones(6), PointColumns(0, 2, 3))


def test_cancellation_stops_the_structured_method(block_program):
    _, _, G, b, pc = block_program
    calls = []

    def stop():
        calls.append(1)
        return len(calls) >= 3
    with pytest.raises(CancelledError):
        solve_l1_structured(G, b, -np.ones(G.shape[1]), np.ones(G.shape[1]), pc,
                            should_stop=stop)
    assert len(calls) == 3


def test_target_stops_early_with_a_proven_bound(block_program):
    """Asked to beat a target below the optimum, the method stops with a lower
    bound above the target; asked to beat one above it, it solves."""
    _, _, G, b, pc = block_program
    lo, hi = np.full(G.shape[1], -1.0), np.full(G.shape[1], 1.0)
    full = solve_l1_structured(G, b, lo, hi, pc, tol=1e-6)
    early = solve_l1_structured(G, b, lo, hi, pc, tol=1e-6, target=0.999 * full.objective)
    assert early.above_target and not np.any(early.z)
    assert 0.999 * full.objective <= early.objective <= full.objective
    assert early.iterations < full.iterations
    solved = solve_l1_structured(G, b, lo, hi, pc, tol=1e-6, target=1.001 * full.objective)
    assert not solved.above_target
    assert solved.objective == pytest.approx(full.objective, rel=1e-6)


def test_l1_refinement_large_program_path(block_program, monkeypatch):
    """With the structured method chosen by size, the refinement converges
    and every program after the first is stopped by its bound or its gain."""
    sc, p, *_ = block_program
    monkeypatch.setattr(lp, "STRUCTURED_MIN_ROWS", 0)
    r = l1_refinement(sc.problem, sc.dem, p.state, L1Settings(FAST))
    assert r.timings["solver"] == "structured-ipm" and r.converged
    assert "objective" in r.reason


@pytest.mark.parametrize("solver", [LpSolver.HIGHSPY, LpSolver.STRUCTURED],
                         ids=lambda s: s.value)
def test_unsolved_program_stops_with_the_last_good_state(block_program, solver):
    """A linear program that hits its time limit ends the L1 refinement with
    the reason, a warning and the last accepted state (here: the start)."""
    sc, p, *_ = block_program
    r = l1_refinement(sc.problem, sc.dem, p.state, L1Settings(
        FAST, solver=solver, time_limit=1e-9, polish=False, intersect=False))
    assert not r.converged and "was not solved" in r.reason
    assert any("was not solved" in w for w in r.warnings)
    assert np.array_equal(r.state.lon, p.state.lon) and np.array_equal(r.state.bias, p.state.bias)
    polished = l1_refinement(sc.problem, sc.dem, p.state, L1Settings(
        FAST, solver=solver, time_limit=1e-9))
    assert not polished.converged and any("was not solved" in w for w in polished.warnings)


def test_camera_block_is_the_sparse_product(block_program):
    """The camera block of the Newton system, built from the program's fixed
    row pairs (``_Structure._camera_block``), against G_c^T W G_c + E by
    sparse algebra with weights over many orders of magnitude (as near an
    optimum): the same values to rounding, exactly symmetric."""
    from rpcblock.core.adjust.ipm import _Structure
    _, _, G, _, pc = block_program
    G = sp.csc_matrix(G)
    st = _Structure(G, pc)
    rng = np.random.default_rng(5)
    W = 10.0 ** rng.uniform(-8, 8, G.shape[0])
    E = 10.0 ** rng.uniform(-6, 2, G.shape[1])
    Gc = G[:, st.cam].tocsr()
    ref = (Gc.T @ sp.diags(W) @ Gc + sp.diags(E[st.cam])).toarray()
    got = st._camera_block(W, E[st.cam]).toarray()
    assert np.array_equal(got, got.T)
    scale = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
    assert np.max(np.abs(got - ref) / scale) < 1e-13
    assert np.count_nonzero(ref - np.diag(np.diag(ref))) > ref.shape[0]   # not diagonal
