"""Interior point method for the L1 programs of large blocks, with the point
unknowns eliminated at every iteration (Schur complement).

The program is the one HiGHS solves (``lp.solve_l1``)::

    minimise  sum_i |b_i - g_i . z|   subject to  lower <= z <= upper

written as  G z + p - n = b,  p, n >= 0.  A primal-dual path-following method
with Mehrotra's predictor-corrector takes Newton steps on its optimality
conditions; every step solves

    (G^T D^-1 G + E) dz = rhs,      D, E diagonal and positive,

which has the structure of the normal equations of a bundle adjustment: the
columns of one point (d = 3: east, north, up, metres) are coupled only with
themselves and with the "camera" columns (bias parameters of the images that
see the point, the block's DEM correction). The d x d point blocks are inverted
in closed form and eliminated; the reduced camera system is sparse and
factorised once per iteration. Time and memory of an iteration grow like one
iteration of the planar adjustment. The camera-point blocks go through SciPy's
block sparse (BSR) kernels, and up to two centrality correctors (Gondzio)
follow each Mehrotra step: fewer iterations, each of them cheaper. Its time
grows about linearly with the number of measurements, that of HiGHS'
interior point method (on the dual) faster (the growth exponents of
docs/benchmarks.md, *Adjustment scaling*).

Units are those of the program: weighted residuals (dimensionless), pixels for
the bias corrections, metres for the point corrections.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import CancelledError, ConvergenceError
from .normal import BlockPattern, _accumulate, _block_diag, _poll, block_times, invert_small

#: Relative duality gap accepted when the iteration stalls at the limit of
#: double precision (the reported objective is then within this of optimal).
#: On degenerate programs the objective settles at the optimum while the
#: proven bound stays short of it: the Newton steps no longer reduce the
#: dual residual.
STALL_GAP = 1e-4


@dataclass(frozen=True)
class PointColumns:
    """Where the point unknowns are in the program's columns: ``count`` points
    of ``size`` consecutive columns each, starting at column ``start``. Every
    row of the program may touch at most one point. The ``start`` columns
    before the points are the images' bias parameters, ``camera_block``
    consecutive columns per image; columns after the points (the DEM
    correction) couple with every point."""

    start: int
    count: int
    size: int = 3
    camera_block: int = 1


@dataclass(frozen=True)
class IpmResult:
    """``z`` and its objective; with ``above_target`` the program was stopped
    as soon as it was proven that no z reaches the target: then ``z`` is zero
    and ``objective`` that lower bound."""

    z: np.ndarray
    objective: float
    iterations: int
    gap: float
    above_target: bool = False
    trace: tuple = ()           # (relative gap, primal step, dual step) per iteration


class _Structure:
    """Column partition of G into camera columns and point blocks, the per-row
    point entries, and the fixed sparsity pattern of the camera-point block of
    the normal matrix, computed once per program (only the values change
    from one interior point iteration to the next).

    The camera columns are the images' bias parameters (``camera_block`` per
    image: their coupling with a point is one dense block, handled by
    ``normal.BlockPattern``) and a few extra columns (the DEM correction:
    each couples with every point, kept in CSR)."""

    def __init__(self, G: sp.csc_matrix, pc: PointColumns):
        R, Z = G.shape
        d = pc.size
        P = pc.count
        kb = pc.camera_block if pc.camera_block > 0 and pc.start % pc.camera_block == 0 else 1
        nm = pc.start                                  # bias columns
        pts = np.arange(pc.start, pc.start + P * d)
        cam = np.r_[np.arange(0, nm), np.arange(pc.start + P * d, Z)]
        self.cam, self.pts, self.d, self.P, self.nm = cam, pts, d, P, nm
        Gc = G[:, cam].tocsr()
        Gp = G[:, pts].tocsr()
        self._camera_pairs(Gc)
        # Dense per-row view of the point part: row -> point, d values.
        row_of = np.repeat(np.arange(R), np.diff(Gp.indptr))
        point_of = Gp.indices // d
        first = np.full(R, -1)
        first[row_of[::-1]] = point_of[::-1]
        if np.any(point_of != first[row_of]):
            raise ValueError("A row of the L1 program touches more than one point.")
        V = np.zeros((R, d))
        V[row_of, Gp.indices % d] = Gp.data
        self.row_point = np.where(first >= 0, first, 0)
        self.V = V
        rows_c = np.repeat(np.arange(R), np.diff(Gc.indptr))
        keep = first[rows_c] >= 0
        c_rows, c_cols, c_data = rows_c[keep], Gc.indices[keep], Gc.data[keep]
        # Bias columns: one (camera_block x d) block per (image, point), each
        # entry from the rows that carry it.
        main = c_cols < nm
        m_rows, m_cols = c_rows[main], c_cols[main]
        key = (m_cols // kb).astype(np.int64) * P + first[m_rows]
        uniq, blk = np.unique(key, return_inverse=True)
        self.pattern = BlockPattern(uniq // P, uniq % P, nm // kb, P, kb, d)
        self.n_blk = uniq.size
        m_pos = blk * kb + m_cols % kb                   # row of the (n_blk * kb, d) values
        m_data = c_data[main]
        # Usually every block row comes from exactly one row of G (a bias
        # parameter of one image axis): the values are then a product of
        # arrays stored in block order, nothing to scatter or sum.
        self.m_full = bool(m_pos.size == self.n_blk * kb and
                           np.array_equal(np.sort(m_pos), np.arange(m_pos.size)))
        if self.m_full:
            order = np.argsort(m_pos)
            m_rows, m_data, m_pos = m_rows[order], m_data[order], m_pos[order]
        self.m_pos, self.m_rows, self.m_data, self.m_V = m_pos, m_rows, m_data, V[m_rows]
        # Extra columns: one slot per (column, point), d values each (CSR).
        e_rows = c_rows[~main]
        self.e_rows, self.e_data, self.e_V = e_rows, c_data[~main], V[e_rows]
        self.ne = cam.size - nm
        ekey = (c_cols[~main] - nm).astype(np.int64) * P + first[e_rows]
        euniq, self.e_slot = np.unique(ekey, return_inverse=True)
        self.e_slots = euniq.size
        self.e_slot_point = euniq % P
        counts = np.bincount(euniq // P, minlength=self.ne)
        self.e_indptr = np.r_[0, np.cumsum(counts * d)]
        self.e_indices = (self.e_slot_point[:, None] * d + np.arange(d)[None, :]).ravel()
        self._buffers = {}

    def _camera_pairs(self, Gc):
        """The fixed pattern of the camera block G_c^T W G_c + E (CSR, with
        its whole diagonal) and, for every pair of camera entries a <= b in
        one row of G, that row, the product of the two entries and the slot
        of (a, b) in the pattern's upper triangle: the block's values are
        then one weighted sum per slot, mirrored to the lower triangle.
        A row carries a few camera entries (the bias parameters of one image
        axis), so this is a few products per row instead of a sparse matrix
        product per iteration."""
        nc = Gc.shape[1]
        counts = np.diff(Gc.indptr)
        rows, col_a, col_b, prods = [], [], [], []
        for c in np.unique(counts[counts > 0]):
            r = np.nonzero(counts == c)[0]
            start = Gc.indptr[r]
            for i in range(c):
                for j in range(i, c):
                    pa, pb = start + i, start + j
                    ca, cb = Gc.indices[pa], Gc.indices[pb]
                    rows.append(r)
                    col_a.append(np.minimum(ca, cb))
                    col_b.append(np.maximum(ca, cb))
                    prods.append(Gc.data[pa] * Gc.data[pb])
        diag = np.arange(nc, dtype=np.int64)
        upper = np.r_[np.concatenate(col_a).astype(np.int64) * nc + np.concatenate(col_b)
                      if rows else np.zeros(0, np.int64), diag * nc + diag]
        keys, slot = np.unique(upper, return_inverse=True)
        n_pairs = upper.size - nc
        self.cc_rows = (np.concatenate(rows) if rows else np.zeros(0)).astype(np.int32)
        self.cc_prods = np.concatenate(prods) if rows else np.zeros(0)
        self.cc_slot = slot[:n_pairs]
        self.cc_diag = slot[n_pairs:]
        self.cc_slots = keys.size
        a, b = keys // nc, keys % nc
        # Every entry of the full pattern and the upper slot it takes.
        full_r = np.r_[a, b[a != b]]
        full_c = np.r_[b, a[a != b]]
        take = np.r_[np.arange(keys.size), np.nonzero(a != b)[0]]
        order = np.lexsort((full_c, full_r))
        self.cc_take = take[order]
        self.cc_indices = full_c[order]
        self.cc_indptr = np.r_[0, np.cumsum(np.bincount(full_r, minlength=nc))]

    def _camera_block(self, W, Ec):
        """G_c^T diag(W) G_c + diag(Ec) on its fixed pattern (CSR)."""
        upper = np.bincount(self.cc_slot, weights=W[self.cc_rows] * self.cc_prods,
                            minlength=self.cc_slots)
        upper[self.cc_diag] += Ec
        nc = Ec.size
        return sp.csr_matrix((upper[self.cc_take], self.cc_indices, self.cc_indptr),
                             shape=(nc, nc))

    def _buffer(self, name, shape):
        """A work array kept from one iteration to the next (arrays of this
        size are fresh pages from the system every time otherwise)."""
        buf = self._buffers.get(name)
        if buf is None or buf.shape != shape:
            buf = self._buffers[name] = np.empty(shape)
        return buf

    def _bias_blocks(self, W):
        """Values of the bias-point blocks of G^T W G, shape (n_blk, kb, d)."""
        kb, d = self.pattern.kb, self.d
        base = np.take(W, self.m_rows, out=self._buffer("base", self.m_rows.shape))
        base *= self.m_data
        if self.m_full:
            vals = np.multiply(base[:, None], self.m_V, out=self._buffer("Nm", self.m_V.shape))
        else:
            vals = _accumulate(self.m_pos, base[:, None] * self.m_V, self.n_blk * kb)
        return vals.reshape(self.n_blk, kb, d)

    def _extra_rows(self, W, Ninv):
        """Extra columns' rows of Ncp and of K = Ncp Npp^-1 (CSR, ne x P*d)."""
        d = self.d
        base = self.e_data * W[self.e_rows]
        vals = _accumulate(self.e_slot, base[:, None] * self.e_V, self.e_slots)
        kv = block_times(vals[:, None, :], Ninv[self.e_slot_point])[:, 0, :]
        shape = (self.ne, self.P * d)
        return (sp.csr_matrix((vals.ravel(), self.e_indices, self.e_indptr), shape=shape),
                sp.csr_matrix((kv.ravel(), self.e_indices, self.e_indptr), shape=shape))

    def solve(self, W, E, should_stop=None):
        """Factorise G^T diag(W) G + diag(E); return a function rhs -> dz.
        ``should_stop`` is polled between the stages (CancelledError)."""
        d, P, nm = self.d, self.P, self.nm
        nc = self.cam.size
        Ec, Ep = E[self.cam], E[self.pts]
        Ncc = self._camera_block(W, Ec)
        wV = self.V * W[:, None]
        Npp = np.empty((P, d, d))
        for a in range(d):
            for c in range(a, d):
                Npp[:, a, c] = np.bincount(self.row_point, weights=wV[:, a] * self.V[:, c],
                                           minlength=P)
                Npp[:, c, a] = Npp[:, a, c]
        Npp += Ep.reshape(P, d)[:, :, None] * np.eye(d)[None]
        Ninv = invert_small(Npp)
        # Bias-point blocks and K = Ncp Npp^-1 on the same blocks, products
        # written out.
        # Work arrays are reused: the function returned by the previous call
        # must not be used after this one.
        Nm = self._bias_blocks(W)
        Ng = np.take(Ninv, self.pattern.col, axis=0,
                     out=self._buffer("Ng", (self.n_blk, d, d)))
        Km = block_times(Nm, Ng, out=self._buffer("Km", Nm.shape))
        _poll(should_stop)
        NcpT_m = self.pattern.transposed(Nm, out=self._buffer("NT", (Nm.size,)))
        Smm = self.pattern.product(Km, NcpT_m) if nm else sp.csr_matrix((0, 0))
        _poll(should_stop)
        Ncp_m = self.pattern.matrix(Nm)
        K_m = self.pattern.matrix(Km)
        if self.ne:
            Ncp_e, K_e = self._extra_rows(W, Ninv)
            Sme = Ncp_m @ K_e.T.toarray()               # (nm, ne), dense
            See = (K_e @ Ncp_e.T).toarray()
            KN = sp.bmat([[Smm, sp.csr_matrix(Sme)], [sp.csr_matrix(Sme.T), See]])
            NcpT_e = Ncp_e.T.tocsr()
        else:
            KN = Smm
        S = (Ncc - KN).tocsc()
        _poll(should_stop)
        # S is symmetric positive definite (a Schur complement of
        # G^T W G + E, E > 0): pivots on its diagonal after a symmetric
        # fill-reducing ordering. SuperLU's default row pivoting wanders off
        # the diagonal once W spans many orders of magnitude near the
        # optimum, and its factor fills in several times over.
        lu = spla.splu(S, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True}) if nc else None
        Dinv = _block_diag(Ninv)

        def apply(rhs):
            rc, rp = rhs[self.cam], rhs[self.pts]
            dc = np.zeros(0)
            back = np.zeros_like(rp)
            if nc:
                Krp = K_m @ rp
                if self.ne:
                    Krp = np.r_[Krp, K_e @ rp]
                dc = lu.solve(rc - Krp)
                back = NcpT_m @ dc[:nm]
                if self.ne:
                    back = back + NcpT_e @ dc[nm:]
            out = np.empty_like(rhs)
            out[self.cam] = dc
            out[self.pts] = Dinv @ (rp - back)
            return out
        return apply


#: Iterative refinement of every Newton solve: at most this many extra solves
#: (with the factorisation already made), while the residual of the normal
#: equations exceeds REFINE_BELOW times the right-hand side.
REFINEMENTS = 2
REFINE_BELOW = 1e-12


#: Centrality correctors per iteration at most (each costs one solve with the
#: factorisation already made).
CORRECTORS = 2


def _centring(v, target):
    """Corrector target for complementarity products ``v``: the distance to
    the box [0.1, 10] * target, large negative parts clipped."""
    t = np.clip(v, 0.1 * target, 10.0 * target) - v
    return np.maximum(t, -10.0 * target)


def _max_step(x, dx):
    """Largest alpha in (0, 1] with x + alpha dx >= 0 (x > 0)."""
    worst = float(np.max(-dx / x)) if x.size else 0.0
    return 1.0 if worst <= 1.0 else 1.0 / worst


@dataclass
class _PrimalDual:
    """A point of the interior point method: ``z`` (Z,) the program's
    unknowns (pixels for the bias corrections, metres for the points); ``p``
    and ``n`` (R,) the positive and negative parts of the weighted residuals
    b - G z (dimensionless); ``y`` (R,) the rows' duals, with ``lp`` = 1 - y
    and ``ln`` = 1 + y kept as variables of their own; ``su`` = upper - z and
    ``sl`` = z - lower the bound slacks (units of z), ``wu`` and ``wl``
    their multipliers."""

    z: np.ndarray
    p: np.ndarray
    n: np.ndarray
    y: np.ndarray
    lp: np.ndarray
    ln: np.ndarray
    su: np.ndarray
    sl: np.ndarray
    wu: np.ndarray
    wl: np.ndarray


def _start_point(b: np.ndarray, lo: np.ndarray, up: np.ndarray, R: int, Z: int) -> _PrimalDual:
    """The starting point of a program of R rows and Z columns: z = 0,
    p - n = b, y = 0, equal bound multipliers."""
    z = np.zeros(Z)
    r = b.copy()
    delta = max(float(np.mean(np.abs(r))), 1.0) * 0.1
    # The dual slacks 1 - y and 1 + y are kept as variables of their own and
    # updated by their own steps, like the bound slacks: recomputed from y
    # they lose every digit once |y| is within rounding of 1.
    return _PrimalDual(z=z, p=np.maximum(r, 0.0) + delta, n=np.maximum(-r, 0.0) + delta,
                       y=np.zeros(R), lp=np.ones(R), ln=np.ones(R), su=up - z, sl=z - lo,
                       wu=np.ones(Z), wl=np.ones(Z))


def _duality_gap(x: _PrimalDual, b, Gr, GT, lo, up):
    """At ``x``: the residuals b - G z (R,), G^T y (Z,), the objective
    ||b - G z||_1, its proven lower bound and their relative gap.

    Both ends of the gap are exact, whatever the accuracy of the Newton
    steps: z is inside the bounds, so the objective is that of a feasible
    point; |y| <= 1, so for every z in the bounds ||b - G z||_1 >= y.(b - G
    z) >= b.y - sum(max(upper c, lower c))."""
    res = b - Gr @ x.z
    c = GT @ x.y
    primal = float(np.sum(np.abs(res)))
    yb, cb = x.y, c
    if np.any(np.abs(x.y) > 1.0):             # rounding drift of y + lp = 1
        yb = np.clip(x.y, -1.0, 1.0)
        cb = GT @ yb
    bound = float(b @ yb - np.sum(np.maximum(up * cb, lo * cb)))
    gap = (primal - bound) / (1.0 + abs(primal))
    return res, c, primal, bound, gap


class _Newton:
    """The Newton system of one iteration at ``x``: ``solve`` (the
    factorised (G^T D^-1 G + E), :meth:`_Structure.solve`) with D^-1 =
    ``Wt`` (R,) and E (Z,), the primal residuals ``rp`` (R,) and the dual
    residuals ``rd`` (Z,)."""

    def __init__(self, x: _PrimalDual, Gr, GT, Wt, E, solve, rp, rd):
        self.x, self.Gr, self.GT, self.Wt, self.E = x, Gr, GT, Wt, E
        self.solve, self.rp, self.rd = solve, rp, rd

    def direction(self, t1, t2, t3, t4, residuals=True):
        """The Newton direction (dz, dy, dp, dn, dwu, dwl) for the
        complementarity targets t1..t4 (of p lp, n ln, su wu, sl wl); without
        ``residuals`` the primal and dual residuals are left out (a corrector
        added to a direction that already carries them)."""
        x, Gr, GT, Wt, E = self.x, self.Gr, self.GT, self.Wt, self.E
        q = (self.rp if residuals else 0.0) - t1 / x.lp + t2 / x.ln
        rhs = GT @ (q * Wt) - (self.rd if residuals else 0.0) - t3 / x.su + t4 / x.sl
        dz = self.solve(rhs)
        # Iterative refinement: near the optimum Wt spans tens of orders
        # of magnitude, and one solve can leave a residual of the normal
        # equations that becomes dual infeasibility (the lower bound then
        # stalls while the objective is already optimal).
        scale = float(np.linalg.norm(rhs))
        for _ in range(REFINEMENTS):
            resid = rhs - GT @ (Wt * (Gr @ dz)) - E * dz
            if not np.linalg.norm(resid) > REFINE_BELOW * scale:
                break
            dz = dz + self.solve(resid)
        dy = (q - Gr @ dz) * Wt
        dp = (t1 + x.p * dy) / x.lp
        dn = (t2 - x.n * dy) / x.ln
        dwu = (t3 + x.wu * dz) / x.su
        dwl = (t4 - x.wl * dz) / x.sl
        return dz, dy, dp, dn, dwu, dwl

    def steps(self, dz, dy, dp, dn, dwu, dwl):
        """The largest primal and dual step lengths in (0, 1] that keep
        every variable of ``x`` positive along the direction."""
        x = self.x
        ap = min(_max_step(x.p, dp), _max_step(x.n, dn), _max_step(x.su, -dz),
                 _max_step(x.sl, dz))
        ad = min(_max_step(x.lp, -dy), _max_step(x.ln, dy), _max_step(x.wu, dwu),
                 _max_step(x.wl, dwl))
        return ap, ad


def _predictor_corrector(newton: _Newton, mu: float, R: int, Z: int):
    """One step's direction and its primal and dual lengths: Mehrotra's
    predictor (affine scaling) and corrector (centring at sigma mu plus the
    predictor's second-order term), then at most CORRECTORS centrality
    correctors; ``mu`` the mean complementarity product at ``newton.x``,
    R rows and Z columns."""
    x = newton.x
    p, n, lp, ln, su, sl, wu, wl = x.p, x.n, x.lp, x.ln, x.su, x.sl, x.wu, x.wl
    aff = newton.direction(-p * lp, -n * ln, -su * wu, -sl * wl)
    ap, ad = newton.steps(*aff)
    dz, dy, dp, dn, dwu, dwl = aff
    mu_aff = ((p + ap * dp) @ (lp - ad * dy) + (n + ap * dn) @ (ln + ad * dy)
              + (su - ap * dz) @ (wu + ad * dwu) + (sl + ap * dz) @ (wl + ad * dwl)) \
        / (2 * R + 2 * Z)
    sigma = min(1.0, (mu_aff / mu) ** 3)
    # Corrector: centring plus the second-order term of the predictor.
    t1 = sigma * mu - p * lp + dp * dy
    t2 = sigma * mu - n * ln - dn * dy
    t3 = sigma * mu - su * wu + dz * dwu
    t4 = sigma * mu - sl * wl - dz * dwl
    step = newton.direction(t1, t2, t3, t4)
    ap, ad = newton.steps(*step)
    # Multiple centrality correctors: aim the complementarity products
    # of a longer trial step at a box around sigma mu; keep a corrector
    # while it lengthens the step enough.
    target_mu = sigma * mu
    for _ in range(CORRECTORS):
        if min(ap, ad) >= 1.0:
            break
        tp, td = min(1.0, 1.5 * ap + 0.2), min(1.0, 1.5 * ad + 0.2)
        dz, dy, dp, dn, dwu, dwl = step
        ts = [_centring(v, target_mu) for v in (
            (p + tp * dp) * (lp - td * dy), (n + tp * dn) * (ln + td * dy),
            (su - tp * dz) * (wu + td * dwu), (sl + tp * dz) * (wl + td * dwl))]
        corr = newton.direction(*ts, residuals=False)
        trial = tuple(a + c for a, c in zip(step, corr))
        ap2, ad2 = newton.steps(*trial)
        if min(ap2, ad2) < min(ap, ad) + 0.1 * (min(tp, td) - min(ap, ad)):
            break
        step, ap, ad = trial, ap2, ad2
    return step, ap, ad


def _advance(x: _PrimalDual, step, ap: float, ad: float) -> _PrimalDual:
    """``x`` moved by ``ap`` along the primal and ``ad`` along the dual
    parts of ``step`` (dz, dy, dp, dn, dwu, dwl)."""
    dz, dy, dp, dn, dwu, dwl = step
    # The bound slacks are updated by their own steps, not recomputed from
    # z: near an active bound up - z would lose all its digits.
    return _PrimalDual(z=x.z + ap * dz, p=x.p + ap * dp, n=x.n + ap * dn, y=x.y + ad * dy,
                       lp=x.lp - ad * dy, ln=x.ln + ad * dy, su=x.su - ap * dz,
                       sl=x.sl + ap * dz, wu=x.wu + ad * dwu, wl=x.wl + ad * dwl)


def solve_l1_structured(G, b, lower, upper, points: PointColumns, tol: float = 1e-8,
                        max_iterations: int = 200, time_limit: float = 600.0,
                        should_stop: Optional[Callable[[], bool]] = None,
                        target: Optional[float] = None) -> IpmResult:
    """Minimise ||b - G z||_1 subject to lower <= z <= upper (lower < 0 < upper).

    Stops when the relative gap between the objective and a proven lower
    bound is below ``tol``, or, with ``target``, as soon as the lower bound
    reaches it (nothing better than ``target`` exists). Raises
    ConvergenceError when that does not happen within ``max_iterations`` or
    ``time_limit`` seconds, CancelledError when ``should_stop`` returns True
    (polled once per iteration). Programs of the 1,008-image benchmark block
    took 20-80 iterations.
    """
    t0 = time.perf_counter()
    G = sp.csc_matrix(G, dtype=float)
    R, Z = G.shape
    b = np.asarray(b, float)
    lo, up = np.asarray(lower, float), np.asarray(upper, float)
    if np.any(lo >= 0) or np.any(up <= 0):
        raise ValueError("The trust region must contain zero strictly.")
    st = _Structure(G, points)
    GT = G.T.tocsr()
    Gr = G.tocsr()
    x = _start_point(b, lo, up, R, Z)
    gap = np.inf
    last_primal = np.inf

    trace = []

    def _result(z, iterations, gap):
        z = np.clip(z, lo, up)
        return IpmResult(z, float(np.sum(np.abs(b - Gr @ z))), iterations, gap,
                         trace=tuple(trace))

    best = (x.z, np.inf)          # best iterate by its proven gap
    it = 0
    for it in range(1, max_iterations + 1):
        if should_stop is not None and should_stop():
            raise CancelledError("The L1 linear program was interrupted (cancelled).")
        if time.perf_counter() - t0 > time_limit:
            break
        res, c, primal, bound, gap = _duality_gap(x, b, Gr, GT, lo, up)
        if target is not None and bound >= target:
            return IpmResult(np.zeros(Z), bound, it - 1, gap, above_target=True,
                             trace=tuple(trace))
        # Near the optimum the scaling spans 30 orders of magnitude and the
        # gap can stall just above tol: a stalled primal objective with a
        # small gap is the precision limit, not a failure.
        stalled = gap < STALL_GAP and abs(primal - last_primal) <= 1e-12 * (1.0 + abs(primal))
        if gap < best[1]:
            best = (x.z.copy(), gap)
        if gap < tol or stalled:
            return _result(x.z, it - 1, gap)
        last_primal = primal
        mu = (x.p @ x.lp + x.n @ x.ln + x.su @ x.wu + x.sl @ x.wl) / (2 * R + 2 * Z)
        D = x.p / x.lp + x.n / x.ln
        Wt = 1.0 / D
        E = x.wu / x.su + x.wl / x.sl
        if not (np.all(np.isfinite(Wt)) and np.all(np.isfinite(E))):
            break
        try:
            solve = st.solve(Wt, E, should_stop)
        except RuntimeError:                      # singular reduced system
            break
        newton = _Newton(x, Gr, GT, Wt, E, solve, rp=res - x.p + x.n, rd=x.wu - x.wl - c)
        step, ap, ad = _predictor_corrector(newton, mu, R, Z)
        trace.append((gap, ap, ad))
        x = _advance(x, step, 0.995 * ap, 0.995 * ad)
    # Stopped by a breakdown of the Newton system at the limit of precision,
    # the iteration limit or the time limit: the best iterate if its proven
    # gap is small enough.
    z, gap = best
    if gap < STALL_GAP:
        return _result(z, it, gap)
    raise ConvergenceError(
        f"The L1 linear program (structured interior point) did not converge in "
        f"{it} iterations / {time.perf_counter() - t0:.0f} s: relative gap {gap:.1e}.")
