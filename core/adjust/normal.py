"""Sparse normal equations with the point unknowns eliminated (Schur complement).

The unknowns are the bias parameters of every image (k per image) and the
corrections of every point (d = 2 planimetric or d = 3 in 3D, metres). Points
are independent given the images, so their d x d blocks are inverted in closed
form and eliminated; the reduced camera system (I*k unknowns) is sparse (two
images couple only through shared points) and solved with a sparse LU.
No dense matrix larger than the reduced camera system is ever formed.

Every small product is written out elementwise and summed with ``bincount``,
and the block products run on SciPy's block sparse (BSR) kernels in a fixed
order, so results do not depend on BLAS code paths and are reproducible.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Optional

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import CancelledError


def _outer_sum(X, w, Y):
    """sum_r X[:, r, :, None] * w[:, r] * Y[:, r, None, :] -> (M, a, b)."""
    out = X[:, 0, :, None] * (w[:, 0, None, None] * Y[:, 0, None, :])
    for r in range(1, X.shape[1]):
        out = out + X[:, r, :, None] * (w[:, r, None, None] * Y[:, r, None, :])
    return out


def _columns(X):
    """``X`` (M, ...) with the measurements last, contiguous: every column
    of every row one contiguous (M,) array, which the elementwise products
    below read several times faster than the strided columns of ``X``."""
    return np.ascontiguousarray(np.moveaxis(X, 0, -1))


class _Columns:
    """The measurements' weights (M, 2), and any of their Jacobians
    (M, 2, a), in the layout of :func:`_columns`, each made once, with
    which of their columns are not all zero (a bias parameter of the
    other image axis is zero by structure: its products add exact
    zeros and are not formed)."""

    def __init__(self, w):
        self.w = _columns(w)
        self._made = {}

    def of(self, X):
        hit = self._made.get(id(X))
        if hit is None or hit[0] is not X:
            Xc = _columns(X)
            hit = self._made[id(X)] = (X, Xc, Xc.any(axis=-1))
        return hit[1], hit[2]

    def products(self, X, Y):
        """For every entry (i, j) the list of its nonzero products
        X[:, r, i] * (w[:, r] * Y[:, r, j]) over r, each an (M,) array."""
        Xc, live_x = self.of(X)
        Yc, live_y = self.of(Y)
        rows = Xc.shape[0]
        wy = [[self.w[r] * Yc[r, j] if live_y[r, j] else None for j in range(Yc.shape[1])]
              for r in range(rows)]

        def entry(i, j):
            return [(Xc[r, i], wy[r][j]) for r in range(rows) if live_x[r, i] and live_y[r, j]]
        return entry

    def normal_sum(self, index, X, Y, n):
        """``_accumulate(index, _outer_sum(X, w, Y), n)`` (n, a, b): each
        entry's products summed and accumulated on their own, in the same
        order (the same values to the last bit)."""
        entry = self.products(X, Y)
        a, b = X.shape[2], Y.shape[2]
        out = np.zeros((n, a, b))
        tmp = np.empty(X.shape[0])
        for i in range(a):
            for j in range(b):
                t = _sum_terms(entry(i, j), tmp)
                if t is not None:
                    out[:, i, j] = np.bincount(index, weights=t, minlength=n)
        return out

    def vec_sum(self, index, X, v, n):
        """sum_r X[:, r, :] * (w[:, r] * v[:, r]) accumulated by ``index``
        (n, a), ``v`` (M, rows)."""
        Xc, live = self.of(X)
        vc = _columns(v)
        wv = [self.w[r] * vc[r] for r in range(Xc.shape[0])]
        out = np.zeros((n, Xc.shape[1]))
        tmp = np.empty(X.shape[0])
        for i in range(Xc.shape[1]):
            t = _sum_terms([(Xc[r, i], wv[r]) for r in range(Xc.shape[0]) if live[r, i]], tmp)
            if t is not None:
                out[:, i] = np.bincount(index, weights=t, minlength=n)
        return out

    def outer_terms(self, X, Y, order=None):
        """``_outer_sum(X, w, Y)`` as columns (a, b, M), with ``order``
        (M,) the measurements taken in that order."""
        entry = self.products(X, Y)
        a, b = X.shape[2], Y.shape[2]
        out = np.empty((a, b, X.shape[0]))
        for i in range(a):
            for j in range(b):
                if _sum_terms(entry(i, j), out[i, j]) is None:
                    out[i, j] = 0.0
        return out if order is None else np.take(out, order, axis=-1)


def _sum_terms(terms, out=None):
    """Sum of the products of ``terms`` in their order (None when empty)."""
    if not terms:
        return None
    acc = np.multiply(terms[0][0], terms[0][1], out=out)
    for x, y in terms[1:]:
        acc += x * y
    return acc


def _normal_sum(index, X, w, Y, n):
    """``_accumulate(index, _outer_sum(X, w, Y), n)`` without the (M, a, b)
    array of every measurement's products: each entry's products are summed
    and accumulated on their own, in the same order (the same values to the
    last bit), and products that are zero by structure are not formed."""
    return _Columns(w).normal_sum(index, X, Y, n)


def _outer_terms(X, w, Y):
    """``_outer_sum(X, w, Y)`` (M, a, b) without the products of the columns
    of X that are zero by structure (a bias parameter of the other image
    axis): the same values to the last bit."""
    return _rows(_Columns(w).outer_terms(X, Y))


def _rows(C):
    """Columns (a, b, n) back to the stack (n, a, b), contiguous."""
    return np.ascontiguousarray(np.moveaxis(C, -1, 0))


def _column_times(X, Y):
    """The products X[b] @ Y[b] of stacks given as columns, (a, c, n) and
    (c, e, n), as columns (a, e, n): each entry's products summed in the
    order of :func:`block_times` (the same values to the last bit)."""
    a_, c_, n = X.shape
    out = np.empty((a_, Y.shape[1], n))
    tmp = np.empty(n)
    for i in range(a_):
        for j in range(Y.shape[1]):
            acc = np.multiply(X[i, 0], Y[0, j], out=out[i, j])
            for c in range(1, c_):
                acc += np.multiply(X[i, c], Y[c, j], out=tmp)
    return out


def _accumulate(index, values, n):
    """Sum (M, ...) values into (n, ...) groups by index, in a fixed order."""
    flat = values.reshape(values.shape[0], -1)
    out = np.empty((n, flat.shape[1]))
    for c in range(flat.shape[1]):
        out[:, c] = np.bincount(index, weights=flat[:, c], minlength=n)
    return out.reshape((n,) + values.shape[1:])


def invert_small(N):
    """Inverses of a stack of 2 x 2 or 3 x 3 symmetric matrices (closed form);
    NaN where singular (without a floating-point warning: the callers test
    for it)."""
    d = N.shape[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        if d == 1:
            return np.where(N != 0, 1.0 / np.where(N != 0, N, 1.0), np.nan)
        if d == 2:
            a, b, c = N[:, 0, 0], N[:, 0, 1], N[:, 1, 1]
            det = a * c - b * b
            inv = np.empty_like(N)
            inv[:, 0, 0] = c / det
            inv[:, 1, 1] = a / det
            inv[:, 0, 1] = inv[:, 1, 0] = -b / det
        else:
            a, b, c = N[:, 0, 0], N[:, 0, 1], N[:, 0, 2]
            e, f, i = N[:, 1, 1], N[:, 1, 2], N[:, 2, 2]
            A = e * i - f * f
            B = -(b * i - c * f)
            C = b * f - c * e
            E = a * i - c * c
            F = -(a * f - b * c)
            I_ = a * e - b * b
            det = a * A + b * B + c * C
            inv = np.empty_like(N)
            inv[:, 0, 0], inv[:, 0, 1], inv[:, 0, 2] = A, B, C
            inv[:, 1, 0], inv[:, 1, 1], inv[:, 1, 2] = B, E, F
            inv[:, 2, 0], inv[:, 2, 1], inv[:, 2, 2] = C, F, I_
            inv = inv / det[:, None, None]
    inv[det == 0] = np.nan
    return inv


@dataclass(eq=False)
class SchurSolution:
    """Solution of one Gauss-Newton step.

    Attributes
    ----------
    d_bias : ndarray, shape (I, k)
    d_point : ndarray, shape (P, d)
        Metres (east, north[, up]).
    S : scipy.sparse matrix, shape (I*k, I*k)
        Reduced camera system.
    Npp_inv : ndarray, shape (P, d, d)
        Inverses of the point blocks.
    Nep : scipy.sparse matrix, shape (I*k, P*d)
    lu : object
        Sparse LU factor of S (for covariances).
    d_global : ndarray, shape (g,)
        Corrections of the global unknowns (empty without them).
    global_cofactor : ndarray, shape (g, g)
        Their cofactor matrix (inverse of their Schur complement).
    """

    d_bias: np.ndarray
    d_point: np.ndarray
    S: object
    Npp: np.ndarray
    Npp_inv: np.ndarray
    Nep: object
    lu: object
    d_global: np.ndarray
    global_cofactor: np.ndarray


def solve_step(r, w, A, B, obs_image, obs_point, n_images, n_points,
               Nee_prior, bee_prior, Npp_prior, bpp_prior, should_stop=None,
               globals_=None) -> SchurSolution:
    """Solve the normal equations of weighted least squares for one step.

    Parameters
    ----------
    r : ndarray, shape (M, 2)
        Residuals (pixels).
    w : ndarray, shape (M, 2)
        Weights (1 / pixels^2).
    A : ndarray, shape (M, 2, k)
        Partials by the bias parameters.
    B : ndarray, shape (M, 2, d)
        Partials by the point corrections (pixels per metre).
    Nee_prior, bee_prior : ndarray, shapes (I, k, k), (I, k)
        Prior normal matrix and right-hand side of the bias parameters.
    Npp_prior, bpp_prior : ndarray, shapes (P, d, d), (P, d)
        Prior normal matrix and right-hand side of the points (GCPs, DEM).
    should_stop : callable() -> bool, optional
        Polled between the stages of the solve (one step of a large block is
        long enough to want it); True raises CancelledError.
    globals_ : tuple (Npg, Ngg, bg), optional
        A few global unknowns (g of them, e.g. a DEM correction) coupled
        with the points only: Npg (P, d, g), their normal matrix Ngg (g, g)
        and right-hand side bg (g,). The points are eliminated from them as
        from the cameras; the cameras' system is then bordered by the g
        columns and solved through its LU factor (g more solves).
    """
    k = A.shape[2]
    d = B.shape[2]
    _poll(should_stop)
    cols = _Columns(w)
    Nee = cols.normal_sum(obs_image, A, A, n_images) + Nee_prior
    be = cols.vec_sum(obs_image, A, r, n_images) + bee_prior
    Npp = cols.normal_sum(obs_point, B, B, n_points) + Npp_prior
    bp = cols.vec_sum(obs_point, B, r, n_points) + bpp_prior
    _poll(should_stop)
    Npp_inv = invert_small(Npp)
    # One (k x d) block per (image, point) pair; K = Nep Npp^-1 block by block,
    # formed as columns (each entry's products over contiguous arrays).
    pattern, order, inverse = measurement_blocks(obs_image, obs_point, n_images, n_points, k, d)
    if inverse is None:
        Nab = cols.outer_terms(A, B, order)                            # (k, d, blocks)
    else:
        Nab = _accumulate(inverse, _rows(cols.outer_terms(A, B)), pattern.row.size)
        Nab = _columns(Nab)
    blocks = _rows(Nab)
    K = _rows(_column_times(Nab, np.take(_columns(Npp_inv), pattern.col, axis=-1)))
    NepT = pattern.transposed(blocks)
    Dinv = _block_diag(Npp_inv)
    Dee = _block_diag(Nee)
    _poll(should_stop)
    S = (Dee - pattern.product(K, NepT)).tocsc()
    _poll(should_stop)
    Kmat = pattern.matrix(K)
    rhs = be.ravel() - Kmat @ bp.ravel()
    lu = spla.splu(S)
    de = lu.solve(rhs)
    dg = np.zeros(0)
    Qgg = np.zeros((0, 0))
    if globals_ is not None:
        Npg, Ngg, bg = globals_
        g = Ngg.shape[0]
        W = np.einsum("pij,pjg->pig", Npp_inv, Npg)                # Npp^-1 Npg
        Seg = -(Kmat @ Npg.reshape(n_points * d, g))               # (I*k, g)
        Sgg = Ngg - np.einsum("pig,pih->gh", Npg, W)
        rg = bg - np.einsum("pig,pi->g", W, bp)
        X = lu.solve(np.asarray(Seg))
        try:
            Qgg = np.linalg.inv(Sgg - Seg.T @ X)
        except np.linalg.LinAlgError:
            # Conditions that depend on one another (a free network of one
            # image: its own bias already is the block's affine motion) are
            # consistent; the pseudo-inverse keeps the step they allow.
            Qgg = np.linalg.pinv(Sgg - Seg.T @ X)
        dg = Qgg @ (rg - Seg.T @ de)
        de = de - X @ dg
        dp = Dinv @ (bp.ravel() - NepT @ de) - (W @ dg).ravel()
    else:
        dp = Dinv @ (bp.ravel() - NepT @ de)
    Nep = pattern.matrix(blocks)
    return SchurSolution(d_bias=de.reshape(n_images, k), d_point=dp.reshape(n_points, d), S=S,
                         Npp=Npp, Npp_inv=Npp_inv, Nep=Nep, lu=lu, d_global=dg,
                         global_cofactor=Qgg)


def _poll(should_stop):
    if should_stop is not None and should_stop():
        raise CancelledError("Cancelled while solving the normal equations.")


def block_times(X, Y, out=None):
    """X[b] @ Y[b] for stacks (n, a, c) and (n, c, e), products written out
    (the same order of operations for every block, no BLAS); ``out`` may
    be given (n, a, e) to reuse memory."""
    n, a_, c_ = X.shape
    if out is None:
        out = np.empty((n, a_, Y.shape[2]))
    acc = np.empty((n, a_))
    tmp = np.empty((n, a_))
    for j in range(Y.shape[2]):
        np.multiply(X[:, :, 0], Y[:, 0, j][:, None], out=acc)
        for a in range(1, c_):
            np.multiply(X[:, :, a], Y[:, a, j][:, None], out=tmp)
            acc += tmp
        out[:, :, j] = acc
    return out


_measurement_cache: dict = {}


def measurement_blocks(obs_image, obs_point, n_images, n_points, k, d):
    """BlockPattern of the (image, point) blocks of the measurements, the
    order that sorts the measurements into it and, when a pair occurs more
    than once, the block of every measurement (else None). The last pattern
    is kept (the arrays of one problem do not change between iterations)."""
    key = (id(obs_image), id(obs_point), n_images, n_points, k, d)
    hit = _measurement_cache.get(key)
    if hit is not None and hit[0] is obs_image and hit[1] is obs_point:
        return hit[2]
    pair = np.asarray(obs_image, np.int64) * n_points + np.asarray(obs_point, np.int64)
    order = np.argsort(pair, kind="stable")
    sp_ = pair[order]
    first = np.r_[True, sp_[1:] != sp_[:-1]]
    uniq = sp_[first]
    inverse = None
    if uniq.size != pair.size:
        inverse = np.empty(pair.size, np.int64)
        inverse[order] = np.cumsum(first) - 1
    pattern = BlockPattern(uniq // n_points, uniq % n_points, n_images, n_points, k, d)
    result = (pattern, order, inverse)
    _measurement_cache.clear()
    _measurement_cache[key] = (obs_image, obs_point, result)
    return result


class BlockPattern:
    """Fixed pattern of a block-sparse matrix of (camera, point) blocks: block
    b couples camera group ``row[b]`` (kb consecutive camera unknowns) with
    point ``col[b]`` (d unknowns); blocks sorted by (row, col), each pair at
    most once. Built once, then used with new block values (nblk, kb, d).

    Products of such matrices run on SciPy's block sparse (BSR) kernels,
    which handle a block at a time: several times faster than the same
    product in CSR on the large L1 programs, with identical values.
    """

    def __init__(self, row, col, n_row, n_col, kb, d):
        row = np.asarray(row, np.int64)
        col = np.asarray(col, np.int64)
        key = row * n_col + col
        if key.size and np.any(np.diff(key) <= 0):
            raise ValueError("Blocks must be sorted by (row, column), each pair once.")
        self.row, self.col, self.n_row, self.n_col, self.kb, self.d = row, col, n_row, n_col, kb, d
        self.indptr = np.r_[0, np.cumsum(np.bincount(row, minlength=n_row))]
        t_perm = np.lexsort((row, col))
        self.t_indices = row[t_perm]
        self.t_indptr = np.r_[0, np.cumsum(np.bincount(col, minlength=n_col))]
        # Where each value of the transposed blocks comes from in the flat
        # values (one gather instead of a permuted, transposed copy).
        a = np.arange(kb)[None, None, :]
        j = np.arange(d)[None, :, None]
        self.t_take = ((t_perm[:, None, None] * kb + a) * d + j).ravel()

    def matrix(self, data, first=0, last=None):
        """BSR matrix of block rows ``first:last`` (kb*(last-first), d*n_col)."""
        last = self.n_row if last is None else last
        a, b = self.indptr[first], self.indptr[last]
        return sp.bsr_matrix((data[a:b], self.col[a:b], self.indptr[first:last + 1] - a),
                             shape=((last - first) * self.kb, self.n_col * self.d))

    def transposed(self, data, out=None):
        """BSR matrix of the transpose (d*n_col, kb*n_row); its values go to
        ``out`` (flat, n_blk*kb*d) when given."""
        values = np.take(np.ascontiguousarray(data).ravel(), self.t_take, out=out)
        return sp.bsr_matrix((values.reshape(-1, self.d, self.kb), self.t_indices,
                              self.t_indptr), shape=(self.n_col * self.d, self.n_row * self.kb))

    def product(self, K, NT, min_rows: int = 200):
        """K N^T for block values K on this pattern and N^T given as
        ``transposed(N)``: kb*n_row square, CSR, by blocks of rows in
        threads; every row as in the single product."""
        n = min(os.cpu_count() or 1, 4)
        if n < 2 or self.n_row < min_rows:
            return (self.matrix(K) @ NT).tocsr()
        cuts = np.linspace(0, self.n_row, n + 1).astype(int)
        with ThreadPoolExecutor(n) as ex:
            parts = list(ex.map(lambda k: (self.matrix(K, cuts[k], cuts[k + 1]) @ NT).tocsr(),
                                range(n)))
        return sp.vstack(parts, format="csr")


def _block_diag(blocks):
    """Sparse block-diagonal matrix of a stack of square blocks (n, b, b)."""
    n, b, _ = blocks.shape
    # Written as CSR directly: row i of block p holds blocks[p, i, :] at the
    # block's b columns, which is the stack's own row-major order.
    cols = (np.arange(n)[:, None, None] * b + np.arange(b)[None, None, :]
            + np.zeros((1, b, 1), int)).ravel()
    indptr = np.arange(0, n * b * b + 1, b)
    return sp.csr_matrix((np.ascontiguousarray(blocks).ravel(), cols, indptr),
                         shape=(n * b, n * b))


def _lapack_without_gil(name):
    """LAPACK routine ``name`` (dpotrf, dpotri: uplo, n, a, lda, info) of
    SciPy's Cython LAPACK, called through ctypes, which releases the
    interpreter lock for the call; None where SciPy does not export it.

    SciPy's own wrappers (scipy.linalg.lapack) hold the lock for the whole
    call, and on a large block a QGIS desktop running the adjustment in its
    background thread stops answering while they work (figures: docs/benchmarks.md)."""
    import ctypes

    try:
        from scipy.linalg import cython_lapack
        capsule = cython_lapack.__pyx_capi__[name]
    except (ImportError, AttributeError, KeyError):
        return None
    api = ctypes.pythonapi
    api.PyCapsule_GetName.restype = ctypes.c_char_p
    api.PyCapsule_GetName.argtypes = [ctypes.py_object]
    api.PyCapsule_GetPointer.restype = ctypes.c_void_p
    api.PyCapsule_GetPointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
    address = api.PyCapsule_GetPointer(capsule, api.PyCapsule_GetName(capsule))
    if not address:
        return None
    c_int_p = ctypes.POINTER(ctypes.c_int)
    return ctypes.CFUNCTYPE(None, ctypes.c_char_p, c_int_p, ctypes.c_void_p, c_int_p,
                            c_int_p)(address)


def cholesky_inverse(A: np.ndarray):
    """Inverse of the symmetric positive definite matrix ``A`` (dense, any
    units) by LAPACK's Cholesky factor and inverse (dpotrf, dpotri), or
    None when ``A`` is not positive definite. The LAPACK calls run without
    the interpreter lock when SciPy exports them (see
    :func:`_lapack_without_gil`), through scipy.linalg.lapack otherwise."""
    import ctypes

    n = A.shape[0]
    potrf, potri = _lapack_without_gil("dpotrf"), _lapack_without_gil("dpotri")
    if potrf is None or potri is None or n >= 2 ** 31:
        from scipy.linalg import lapack
        L, info = lapack.dpotrf(A, lower=1)
        if info != 0:
            return None
        inv, info = lapack.dpotri(L, lower=1)
    else:
        # Column-major, so that LAPACK's lower triangle is numpy's.
        inv = np.array(A, dtype=np.float64, order="F")
        size, status = ctypes.c_int(n), ctypes.c_int(0)
        potrf(b"L", ctypes.byref(size), inv.ctypes.data, ctypes.byref(size),
              ctypes.byref(status))
        if status.value == 0:
            potri(b"L", ctypes.byref(size), inv.ctypes.data, ctypes.byref(size),
                  ctypes.byref(status))
        info = status.value
    if info != 0:
        return None
    full = np.tril(inv)
    full += np.tril(inv, -1).T
    return full


def _dense_inverse(sol: SchurSolution) -> np.ndarray:
    """S^-1 (dense, symmetric) of the reduced camera system: LAPACK's
    Cholesky inverse (dense BLAS, much faster than solving the sparse LU
    factor for every column of a large system), the LU factor where S is
    not positive definite."""
    n = sol.S.shape[0]
    if n:
        inv = cholesky_inverse(sol.S.toarray())
        if inv is not None:
            return inv
    Sinv = sol.lu.solve(np.eye(n))
    return 0.5 * (Sinv + Sinv.T)


def point_covariances(sol: SchurSolution, points: np.ndarray, sigma0_sq: float,
                      axis: Optional[int] = None) -> np.ndarray:
    """A-posteriori covariances (m, d, d) of the points ``points`` (indices,
    shape (m,)), as :func:`covariances` gives them (metres^2), from solves
    with the reduced system's factor instead of its inverse: for a few
    points of a large block, where the dense inverse would cost the most.
    With ``axis`` (0 east, 1 north, 2 up) only the variances (m,) of that
    coordinate, from one solve per point instead of d."""
    points = np.asarray(points, int)
    P, d, _ = sol.Npp_inv.shape
    inv = sol.Npp_inv[points]
    if not sol.S.shape[0] or not points.size:
        return sigma0_sq * (inv if axis is None else inv[:, axis, axis])
    cols = (points[:, None] * d + np.arange(d)[None, :]).ravel()
    Nep = sol.Nep.tocsc()[:, cols].toarray().reshape(-1, points.size, d)  # (n, m, d)
    # G_p^T = Nep_p Npp_p^-1 (n x d) for each point, then S^-1 G_p^T.
    Gt = np.einsum("nmi,mij->nmj", Nep, inv)
    if axis is not None:
        g = np.ascontiguousarray(Gt[:, :, axis])
        return sigma0_sq * (inv[:, axis, axis] + np.einsum("nm,nm->m", g, sol.lu.solve(g)))
    X = sol.lu.solve(Gt.reshape(Gt.shape[0], -1)).reshape(Gt.shape)
    return sigma0_sq * (inv + np.einsum("nmi,nmj->mij", Gt, X))


#: Entries of the gathered S^-1 blocks held at once (points x K x K).
COV_CHUNK = 4_000_000


def covariances(sol: SchurSolution, sigma0_sq: float):
    """A-posteriori covariances of the bias parameters and of every point.

    Returns
    -------
    C_bias : ndarray, shape (I*k, I*k)
        sigma0^2 S^-1 (dense: the size of the reduced camera system).
    C_point : ndarray, shape (P, d, d)
        sigma0^2 (Npp^-1 + G S^-1 G^T) with G = Npp^-1 Npe. A point couples
        only with the bias parameters of the images that see it: each point
        gathers those K columns of G and the K x K block of S^-1 they
        need, instead of multiplying dense rows of S^-1 (units: metres^2 for
        the points, pixels^2 for the biases).
    """
    Sinv = _dense_inverse(sol)
    P, d, _ = sol.Npp_inv.shape
    C_point = sol.Npp_inv.copy()
    NepT = sol.Nep.T.tocsr()                                      # (P*d, n)
    NepT.sum_duplicates()
    NepT = NepT.tocoo()
    if NepT.nnz:
        point = NepT.row // d
        pair = point.astype(np.int64) * sol.S.shape[0] + NepT.col
        uniq, slot_of = np.unique(pair, return_inverse=True)
        first = np.searchsorted(uniq // sol.S.shape[0], np.arange(P + 1))
        count = np.diff(first)
        K = int(count.max())
        slot = np.arange(uniq.size) - np.repeat(first[:-1], count)
        J = np.zeros((P, K), dtype=np.int64)
        J[uniq // sol.S.shape[0], slot] = uniq % sol.S.shape[0]
        B = np.zeros((P, d, K))
        B[point, NepT.row % d, slot[slot_of]] = NepT.data            # no duplicates in COO
        chunk = max(1, COV_CHUNK // max(K * K, 1))
        for a in range(0, P, chunk):
            b = min(P, a + chunk)
            G = np.einsum("pij,pjk->pik", sol.Npp_inv[a:b], B[a:b])      # (c, d, K)
            Jc = J[a:b]
            S_sub = Sinv[Jc[:, :, None], Jc[:, None, :]]                 # (c, K, K)
            C_point[a:b] += np.einsum("pik,pkl,pjl->pij", G, S_sub, G, optimize=True)
    return sigma0_sq * Sinv, sigma0_sq * C_point
