"""Linear programs for the L1 refinement: HiGHS through highspy; the
structured interior point method of ``ipm`` for large programs, and for every
program of a block when highspy is not installed; SciPy's bundled HiGHS for
programs without point columns when highspy is missing (it cannot be
interrupted).

Every program has the form: minimise sum(p + n) subject to G z + p - n = b,
lower <= z <= upper, p, n >= 0 (the split residuals of weighted L1). HiGHS
solves its dual; large programs of a block go to the structured interior point
method of ``ipm`` instead (see STRUCTURED_MIN_ROWS).
"""

from __future__ import annotations

import contextlib
import enum
import os
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import CancelledError, ConvergenceError


class LpSolver(enum.Enum):
    """Which solver takes the L1 programs (:func:`solve_l1`).

    AUTO: HiGHS through highspy; the structured interior point method of
    ``ipm`` for programs of more than STRUCTURED_MIN_ROWS rows whose point
    columns are known, and for every such program when highspy is missing
    (it can be interrupted; SciPy's HiGHS cannot); SciPy's HiGHS otherwise.
    HIGHSPY: HiGHS through highspy (SciPy's HiGHS when it is missing).
    STRUCTURED: the structured interior point method (needs the point
    columns). SCIPY: SciPy's bundled HiGHS.
    """

    AUTO = "auto"
    HIGHSPY = "highspy"
    STRUCTURED = "structured"
    SCIPY = "scipy"


def highspy_available() -> bool:
    try:
        import highspy  # noqa: F401
        return True
    except ImportError:
        return False


@dataclass(frozen=True)
class LpResult:
    """Solution of one L1 program: ``z`` and the objective (sum of absolute
    weighted residuals), the solver used and its wall time (s)."""

    z: np.ndarray
    objective: float
    solver: str
    seconds: float
    above_target: bool = False


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level stdout (HiGHS's banner) so that qgis_process --json stays
    pure JSON."""
    try:
        fd = os.dup(1)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            try:
                yield
            finally:
                os.dup2(fd, 1)
    finally:
        os.close(fd)


#: Programs with more rows than this go to the structured interior point
#: method when their point columns are known (``points``): above it the
#: structured method is the faster, by a margin that grows with the block
#: (docs/benchmarks.md, *Adjustment scaling*). Below it both are quick, and
#: HiGHS, the well-kept solver, stays the reference.
STRUCTURED_MIN_ROWS = 100_000


def solve_l1(G, b, lower, upper, time_limit: float = 600.0, prefer: LpSolver = LpSolver.AUTO,
             should_stop=None, points=None, target=None) -> LpResult:
    """Minimise ||b - G z||_1 subject to lower <= z <= upper.

    Parameters
    ----------
    G : scipy.sparse matrix, shape (R, Z)
        Weighted partials.
    b : ndarray, shape (R,)
        Weighted residuals.
    lower, upper : ndarray, shape (Z,)
        Bounds on the corrections (the trust region).
    prefer : LpSolver
        The solver (see :class:`LpSolver`).
    should_stop : callable() -> bool, optional
        Polled during the solve (highspy and structured); True interrupts it
        and raises CancelledError. SciPy's HiGHS cannot be interrupted: it is
        polled before and after the program.
    points : ipm.PointColumns, optional
        Where the point unknowns are (for the structured method).
    target : float, optional
        The structured method stops as soon as it proves that no z has an
        objective below ``target`` (``above_target`` is then True and ``z``
        zero); HiGHS ignores it.

    Raises
    ------
    ConvergenceError
        When the program is not solved to optimality (infeasible, time limit);
        the message says which.
    CancelledError
        When ``should_stop`` asked to stop.
    """
    if not isinstance(prefer, LpSolver):
        raise ValueError(f"prefer must be an LpSolver, not {prefer!r}.")
    G = sp.csc_matrix(G)
    R, Z = G.shape
    t0 = time.perf_counter()
    # Without highspy, the structured method takes every program whose point
    # columns are known: unlike SciPy's HiGHS it can be interrupted.
    structured = prefer is LpSolver.STRUCTURED or (
        prefer is LpSolver.AUTO and points is not None
        and (R > STRUCTURED_MIN_ROWS or not highspy_available()))
    if structured and points is not None and np.all(lower < 0) and np.all(upper > 0):
        from .ipm import solve_l1_structured
        res = solve_l1_structured(G, b, lower, upper, points, tol=1e-6, time_limit=time_limit,
                                  should_stop=should_stop, target=target)
        return LpResult(res.z, res.objective, "structured-ipm", time.perf_counter() - t0,
                        res.above_target)
    if prefer is not LpSolver.SCIPY and highspy_available():
        z, obj = _solve_highspy(G, b, lower, upper, time_limit, should_stop)
        return LpResult(z, obj, "highspy", time.perf_counter() - t0)
    if should_stop is not None and should_stop():
        raise CancelledError("The L1 linear program was interrupted (cancelled).")
    z, obj = _solve_scipy(G, b, lower, upper, time_limit)
    if should_stop is not None and should_stop():
        raise CancelledError("The L1 linear program was interrupted (cancelled).")
    return LpResult(z, obj, "scipy-highs", time.perf_counter() - t0)


def _full_matrix(G):
    R = G.shape[0]
    eye = sp.identity(R, format="csc")
    return sp.hstack([G, eye, -eye], format="csc")


def _solve_highspy(G, b, lower, upper, time_limit, should_stop=None):
    """HiGHS on the dual of the L1 program::

        maximise  b.y - upper.su + lower.sl
        subject to  G^T y + sl - su = 0,  -1 <= y <= 1,  su, sl >= 0

    whose rows are the Z unknowns instead of the R residuals; the corrections
    are minus the duals of its rows. The dual is the faster form: on the
    primal program the interior point method factorises a matrix of the size
    of the rows.
    """
    import highspy

    R, Z = G.shape
    lower = np.asarray(lower, float)
    upper = np.asarray(upper, float)
    eye = sp.identity(Z, format="csc")
    M = sp.hstack([G.T.tocsc(), eye, -eye], format="csc")
    n_col = R + 2 * Z
    with _quiet_stdout():
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        h.setOptionValue("time_limit", float(time_limit))
        # Interior point without crossover: an order of magnitude faster than
        # dual simplex on the simulator's L1 programs, to the same objective;
        # a vertex is not needed here.
        h.setOptionValue("solver", "ipm")
        h.setOptionValue("run_crossover", "off")
        lp = highspy.HighsLp()
        lp.num_col_ = n_col
        lp.num_row_ = Z
        lp.col_cost_ = np.r_[-np.asarray(b, float), -lower, upper]
        lp.col_lower_ = np.r_[np.full(R, -1.0), np.zeros(2 * Z)]
        lp.col_upper_ = np.r_[np.full(R, 1.0), np.full(2 * Z, highspy.kHighsInf)]
        lp.row_lower_ = np.zeros(Z)
        lp.row_upper_ = np.zeros(Z)
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = M.indptr.astype(np.int32)
        lp.a_matrix_.index_ = M.indices.astype(np.int32)
        lp.a_matrix_.value_ = M.data.astype(float)
        lp.a_matrix_.num_col_ = n_col
        lp.a_matrix_.num_row_ = Z
        h.passModel(lp)
        if should_stop is not None:
            def interrupt(kind, message, data_out, data_in, user_data):
                if should_stop():
                    data_in.user_interrupt = True
            h.setCallback(interrupt, None)
            h.startCallback(highspy.cb.HighsCallbackType.kCallbackIpmInterrupt)
            h.startCallback(highspy.cb.HighsCallbackType.kCallbackSimplexInterrupt)
        h.run()
        status = h.getModelStatus()
        if should_stop is not None and status == highspy.HighsModelStatus.kInterrupt:
            raise CancelledError("The L1 linear program was interrupted (cancelled).")
        if status != highspy.HighsModelStatus.kOptimal:
            # The interior point method without crossover may stop short on a
            # degenerate program: the simplex method settles it.
            h.setOptionValue("solver", "simplex")
            h.clearSolver()
            h.run()
            status = h.getModelStatus()
    if status != highspy.HighsModelStatus.kOptimal:
        raise ConvergenceError(f"The L1 linear program was not solved: HiGHS reports "
                               f"{h.modelStatusToString(status)} (for its dual program).")
    z = np.clip(-np.asarray(h.getSolution().row_dual), lower, upper)
    return z, float(np.sum(np.abs(np.asarray(b, float) - G @ z)))


def _solve_scipy(G, b, lower, upper, time_limit):
    from scipy.optimize import linprog

    R, Z = G.shape
    M = _full_matrix(G)
    c = np.r_[np.zeros(Z), np.ones(2 * R)]
    bounds = np.c_[np.r_[lower, np.zeros(2 * R)], np.r_[upper, np.full(2 * R, np.inf)]]
    res = linprog(c, A_eq=M, b_eq=b, bounds=bounds, method="highs",
                  options={"time_limit": float(time_limit)})
    if res.status != 0:
        raise ConvergenceError(f"The L1 linear program was not solved: {res.message}")
    return res.x[:Z], float(res.fun)
