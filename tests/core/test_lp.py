"""L1 programs: highspy and the SciPy fallback give the same answers; without
highspy, programs with point columns go to the structured method."""

import sys

import numpy as np
import pytest
import scipy.sparse as sp
from rpcblock.core.adjust import lp
from rpcblock.core.adjust.ipm import PointColumns
from rpcblock.core.errors import CancelledError, ConvergenceError


def _problem():
    rng = np.random.default_rng(0)
    G = sp.csr_matrix(rng.normal(size=(80, 4)))
    z0 = np.array([1.0, -2.0, 0.5, 3.0])
    b = G @ z0 + rng.normal(0, 0.01, 80)
    b[[3, 17, 40]] += [50.0, -80.0, 30.0]          # outliers L1 ignores
    return G, b, z0


@pytest.mark.highspy
def test_l1_solution_ignores_outliers_with_both_solvers():
    G, b, z0 = _problem()
    lo, hi = np.full(4, -10.0), np.full(4, 10.0)
    a = lp.solve_l1(G, b, lo, hi, prefer=lp.LpSolver.HIGHSPY)
    c = lp.solve_l1(G, b, lo, hi, prefer=lp.LpSolver.SCIPY)
    assert a.solver == "highspy" and c.solver == "scipy-highs"
    assert np.allclose(a.z, z0, atol=0.01) and np.allclose(c.z, a.z, atol=1e-6)
    assert a.objective == pytest.approx(c.objective, rel=1e-6)


def test_bounds_are_respected():
    G, b, _ = _problem()
    r = lp.solve_l1(G, b, np.full(4, -0.5), np.full(4, 0.5))
    assert np.all(np.abs(r.z) <= 0.5 + 1e-9)


def test_fallback_when_highspy_is_missing(monkeypatch):
    """Without highspy: SciPy's HiGHS for a program without point columns,
    the structured method (same optimum) for one with them."""
    monkeypatch.setitem(sys.modules, "highspy", None)     # import highspy -> ImportError
    assert not lp.highspy_available()
    G, b, z0 = _problem()
    r = lp.solve_l1(G, b, np.full(4, -10.0), np.full(4, 10.0))
    assert r.solver == "scipy-highs" and np.allclose(r.z, z0, atol=0.01)
    # The same unknowns read as one "point" of 3 columns after one camera column.
    s = lp.solve_l1(G, b, np.full(4, -10.0), np.full(4, 10.0), points=PointColumns(1, 1, 3))
    assert s.solver == "structured-ipm" and np.allclose(s.z, r.z, atol=1e-3)
    assert s.objective == pytest.approx(r.objective, rel=1e-6)


def test_scipy_fallback_is_polled_around_the_program():
    G, b, _ = _problem()
    with pytest.raises(CancelledError):
        lp.solve_l1(G, b, np.full(4, -10.0), np.full(4, 10.0), prefer=lp.LpSolver.SCIPY,
                    should_stop=lambda: True)


def test_unsolvable_program_is_reported():
    G = sp.csr_matrix(np.ones((2, 1)))
    with pytest.raises(ConvergenceError, match="not solved"):
        lp.solve_l1(G, np.array([1.0, 2.0]), np.array([1.0]), np.array([0.0]))
