"""Block-sparse Schur products: the same values as plain sparse algebra, in
threads or not, and repeated (image, point) pairs summed."""

import numpy as np
import pytest
import scipy.sparse as sp
from helpers import dense_step
from rpcblock.core.adjust import normal
from rpcblock.core.adjust.normal import BlockPattern, block_times, measurement_blocks


def _blocks(rng, n_row, n_col, kb, d, density=0.3):
    pairs = [(r, c) for r in range(n_row) for c in range(n_col) if rng.random() < density]
    row = np.array([p[0] for p in pairs])
    col = np.array([p[1] for p in pairs])
    return row, col, rng.normal(size=(row.size, kb, d)), rng.normal(size=(row.size, kb, d))


def _csr(row, col, data, n_row, n_col):
    nb, kb, d = data.shape
    r = (row[:, None, None] * kb + np.arange(kb)[None, :, None]) + np.zeros((1, 1, d), int)
    c = (col[:, None, None] * d + np.arange(d)[None, None, :]) + np.zeros((1, kb, 1), int)
    return sp.csr_matrix((data.ravel(), (r.ravel(), c.ravel())), shape=(n_row * kb, n_col * d))


@pytest.mark.parametrize("kb,d", [(6, 3), (6, 2), (1, 3)])
def test_product_matches_sparse_algebra(kb, d):
    rng = np.random.default_rng(3)
    row, col, K, N = _blocks(rng, 40, 60, kb, d)
    pat = BlockPattern(row, col, 40, 60, kb, d)
    ref = (_csr(row, col, K, 40, 60) @ _csr(row, col, N, 40, 60).T).toarray()
    one = pat.product(K, pat.transposed(N), min_rows=10 ** 9).toarray()     # single product
    two = pat.product(K, pat.transposed(N), min_rows=1).toarray()           # rows in threads
    assert np.allclose(one, ref, rtol=1e-13, atol=1e-12)
    assert np.array_equal(one, two)
    assert np.array_equal(pat.matrix(K).toarray(), _csr(row, col, K, 40, 60).toarray())


def test_unsorted_or_repeated_blocks_are_refused():
    with pytest.raises(ValueError, match="sorted"):
        BlockPattern(np.array([1, 0]), np.array([0, 0]), 2, 1, 1, 1)
    whole = r"^Blocks must be sorted by \(row, column\), each pair once\.$"
    with pytest.raises(ValueError, match=whole):
        BlockPattern(np.array([0, 0]), np.array([1, 1]), 1, 2, 1, 1)
    BlockPattern(np.array([0, 0, 1]), np.array([0, 1, 0]), 2, 2, 1, 1)     # sorted, distinct


def test_block_times_is_the_matrix_product():
    rng = np.random.default_rng(4)
    X, Y = rng.normal(size=(50, 6, 3)), rng.normal(size=(50, 3, 3))
    assert np.allclose(block_times(X, Y), X @ Y, rtol=1e-14, atol=1e-14)


def test_repeated_measurement_pairs_are_summed():
    normal._measurement_cache.clear()
    img = np.array([1, 0, 1, 0])
    pnt = np.array([2, 0, 2, 1])                     # (image 1, point 2) twice
    pat, order, inverse = measurement_blocks(img, pnt, 2, 3, 2, 2)
    assert inverse is not None and pat.row.size == 3
    assert list(zip(pat.row, pat.col)) == [(0, 0), (0, 1), (1, 2)]
    assert inverse[0] == inverse[2] == 2
    again = measurement_blocks(img, pnt, 2, 3, 2, 2)
    assert again[0] is pat                            # kept for the next iteration
    other = measurement_blocks(img, pnt, 2, 3, 6, 3)  # same arrays, other unknowns
    assert other[0] is not pat and (other[0].kb, other[0].d) == (6, 3)
    # The step sums the two measurements' normal blocks: the dense normal
    # equations, one row per measurement, give the same solution.
    rng = np.random.default_rng(11)
    M, k, d = img.size, 2, 2
    r, w = rng.normal(size=(M, 2)), rng.uniform(0.5, 2.0, size=(M, 2))
    A, B = rng.normal(size=(M, 2, k)), rng.normal(size=(M, 2, d))
    Nee0, bee0 = np.tile(np.eye(k)[None], (2, 1, 1)), np.zeros((2, k))
    Npp0, bpp0 = np.tile(np.eye(d)[None] * 0.5, (3, 1, 1)), np.zeros((3, d))
    normal._measurement_cache.clear()
    sol = normal.solve_step(r, w, A, B, img, pnt, 2, 3, Nee0, bee0, Npp0, bpp0)
    x, _ = dense_step(r, w, A, B, img, pnt, 2, 3, Nee0, bee0, Npp0, bpp0)
    assert np.allclose(sol.d_bias.ravel(), x[:2 * k], rtol=1e-10, atol=1e-12)
    assert np.allclose(sol.d_point.ravel(), x[2 * k:], rtol=1e-10, atol=1e-12)


def test_a_step_without_repeated_pairs_equals_the_dense_solution():
    """Every (image, point) pair measured once: the blocks are taken as
    they are, not summed."""
    rng = np.random.default_rng(8)
    I, P, k, d = 3, 5, 3, 2
    obs_image = np.repeat(np.arange(I), P)
    obs_point = np.tile(np.arange(P), I)
    M = obs_image.size
    r, w = rng.normal(size=(M, 2)), rng.uniform(0.5, 2.0, size=(M, 2))
    A, B = rng.normal(size=(M, 2, k)), rng.normal(size=(M, 2, d))
    Nee0, bee0 = np.tile(np.eye(k)[None], (I, 1, 1)), np.zeros((I, k))
    Npp0, bpp0 = np.tile(np.eye(d)[None] * 0.5, (P, 1, 1)), np.zeros((P, d))
    normal._measurement_cache.clear()
    assert measurement_blocks(obs_image, obs_point, I, P, k, d)[2] is None
    sol = normal.solve_step(r, w, A, B, obs_image, obs_point, I, P, Nee0, bee0, Npp0, bpp0)
    x, _ = dense_step(r, w, A, B, obs_image, obs_point, I, P, Nee0, bee0, Npp0, bpp0)
    assert np.allclose(sol.d_bias.ravel(), x[:I * k], rtol=1e-10, atol=1e-12)
    assert np.allclose(sol.d_point.ravel(), x[I * k:], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("with_globals", [False, True])
def test_schur_step_equals_the_dense_solution(with_globals):
    """Cameras, points and (optionally) two global unknowns coupled with the
    points: the Schur solve gives the dense solution, and its global
    cofactors the corresponding block of the dense inverse."""
    rng = np.random.default_rng(7)
    I, P, k, d, M = 4, 12, 6, 3, 40
    obs_image = np.concatenate([np.arange(M // 2) % I, (np.arange(M // 2) + 1) % I])
    obs_point = np.concatenate([np.arange(M // 2) % P, np.arange(M // 2) % P])
    assert len(set(zip(obs_image, obs_point))) < M        # some pairs measured twice
    r = rng.normal(size=(M, 2))
    w = rng.uniform(0.5, 2.0, size=(M, 2))
    A = rng.normal(size=(M, 2, k))
    B = rng.normal(size=(M, 2, d))
    Nee0 = np.tile(np.eye(k)[None] * 0.5, (I, 1, 1))
    bee0 = rng.normal(size=(I, k)) * 0.1
    Npp0 = np.tile(np.eye(d)[None] * 0.3, (P, 1, 1))
    bpp0 = rng.normal(size=(P, d)) * 0.1
    glob = None
    if with_globals:
        Npg = rng.normal(size=(P, d, 2)) * 0.1
        glob = (Npg, np.eye(2) * 3.0 + 0.1, rng.normal(size=2))
    normal._measurement_cache.clear()
    sol = normal.solve_step(r, w, A, B, obs_image, obs_point, I, P, Nee0, bee0, Npp0, bpp0,
                            globals_=glob)
    x, N = dense_step(r, w, A, B, obs_image, obs_point, I, P, Nee0, bee0, Npp0, bpp0, glob)
    assert np.allclose(sol.d_bias.ravel(), x[:I * k], rtol=1e-10, atol=1e-12)
    assert np.allclose(sol.d_point.ravel(), x[I * k:I * k + P * d], rtol=1e-10, atol=1e-12)
    if with_globals:
        assert np.allclose(sol.d_global, x[I * k + P * d:], rtol=1e-10, atol=1e-12)
        Q = np.linalg.inv(N)[I * k + P * d:, I * k + P * d:]
        assert np.allclose(sol.global_cofactor, Q, rtol=1e-10, atol=1e-12)
    else:
        assert sol.d_global.size == 0


def _random_step(rng, I=4, P=12, k=6, d=3, M=40):
    """A random step: every point seen twice, some (image, point) pairs
    measured twice; priors make it regular."""
    obs_image = np.concatenate([np.arange(M // 2) % I, (np.arange(M // 2) + 1) % I])
    obs_point = np.concatenate([np.arange(M // 2) % P, np.arange(M // 2) % P])
    args = dict(r=rng.normal(size=(M, 2)), w=rng.uniform(0.5, 2.0, size=(M, 2)),
                A=rng.normal(size=(M, 2, k)), B=rng.normal(size=(M, 2, d)),
                obs_image=obs_image, obs_point=obs_point, n_images=I, n_points=P,
                Nee_prior=np.tile(np.eye(k)[None] * 0.5, (I, 1, 1)),
                bee_prior=rng.normal(size=(I, k)) * 0.1,
                Npp_prior=np.tile(np.eye(d)[None] * 0.3, (P, 1, 1)),
                bpp_prior=rng.normal(size=(P, d)) * 0.1)
    return args


@pytest.mark.parametrize("d", [1, 2, 3])
def test_invert_small_against_numpy(d):
    """Closed-form inverses of symmetric blocks equal numpy's; a singular
    block gives NaN without a floating-point warning."""
    rng = np.random.default_rng(d)
    X = rng.normal(size=(20, d, d))
    N = X @ np.transpose(X, (0, 2, 1)) + 0.1 * np.eye(d)
    N[3] = 0.0
    if d > 1:
        N[5] = np.outer(np.arange(1.0, d + 1), np.arange(1.0, d + 1))     # rank 1
    with np.errstate(all="raise"):
        inv = normal.invert_small(N)
    good = np.ones(20, bool)
    good[[3, 5] if d > 1 else [3]] = False
    assert np.allclose(inv[good], np.linalg.inv(N[good]), rtol=1e-9, atol=1e-12)
    assert np.all(np.isnan(inv[~good]))


def test_covariances_equal_the_dense_inverse(monkeypatch):
    """Bias and point covariances from the Schur solution against the
    inverse of the dense normal matrix, scaled by sigma0^2; the same when
    the points are gathered one at a time (chunk of one point); without
    global unknowns the solution has none."""
    rng = np.random.default_rng(12)
    args = _random_step(rng)
    I, P, k, d = 4, 12, 6, 3
    normal._measurement_cache.clear()
    sol = normal.solve_step(**args)
    assert sol.d_global.shape == (0,) and sol.global_cofactor.shape == (0, 0)
    _, N = dense_step(args["r"], args["w"], args["A"], args["B"], args["obs_image"],
                       args["obs_point"], I, P, args["Nee_prior"], args["bee_prior"],
                       args["Npp_prior"], args["bpp_prior"])
    Q = np.linalg.inv(N)
    for chunk in (normal.COV_CHUNK, 1):
        monkeypatch.setattr(normal, "COV_CHUNK", chunk)
        C_bias, C_point = normal.covariances(sol, 2.5)
        assert np.allclose(C_bias, 2.5 * Q[:I * k, :I * k], rtol=1e-9, atol=1e-12)
        for p in range(P):
            s = I * k + p * d
            assert np.allclose(C_point[p], 2.5 * Q[s:s + d, s:s + d], rtol=1e-9, atol=1e-12), p


def test_point_covariances_of_chosen_points_equal_the_dense_inverse():
    """The covariances of a few chosen points, from solves with the reduced
    system's factor, against the inverse of the dense normal matrix scaled
    by sigma0^2 (points in any order, one repeated)."""
    rng = np.random.default_rng(13)
    args = _random_step(rng)
    I, P, k, d = 4, 12, 6, 3
    normal._measurement_cache.clear()
    sol = normal.solve_step(**args)
    _, N = dense_step(args["r"], args["w"], args["A"], args["B"], args["obs_image"],
                       args["obs_point"], I, P, args["Nee_prior"], args["bee_prior"],
                       args["Npp_prior"], args["bpp_prior"])
    Q = np.linalg.inv(N)
    pick = np.array([7, 0, 11, 7, 3])
    C = normal.point_covariances(sol, pick, 2.5)
    assert C.shape == (5, d, d)
    for c, p in zip(C, pick):
        s = I * k + p * d
        assert np.allclose(c, 2.5 * Q[s:s + d, s:s + d], rtol=1e-9, atol=1e-12), p
    for axis in range(d):
        assert np.allclose(normal.point_covariances(sol, pick, 2.5, axis=axis), C[:, axis, axis],
                           rtol=1e-12, atol=1e-15)
    # No point chosen: an empty stack of d x d blocks.
    assert normal.point_covariances(sol, np.zeros(0, int), 2.5).shape == (0, d, d)
    assert normal.point_covariances(sol, np.zeros(0, int), 2.5, axis=2).shape == (0,)


def test_dense_inverse_of_an_indefinite_system():
    """Where the reduced system is not positive definite (Cholesky fails),
    the LU factor gives its inverse."""
    from types import SimpleNamespace

    import scipy.sparse.linalg as spla
    M = np.array([[2.0, 3.0, 0.0], [3.0, 1.0, 0.5], [0.0, 0.5, -1.0]])
    sol = SimpleNamespace(S=sp.csc_matrix(M), lu=spla.splu(sp.csc_matrix(M)))
    assert np.allclose(normal._dense_inverse(sol), np.linalg.inv(M), rtol=1e-12)


def test_solve_step_polls_between_its_stages():
    """Four polls per step; a request at any of them stops the step."""
    from rpcblock.core.errors import CancelledError
    rng = np.random.default_rng(5)
    args = _random_step(rng)
    calls = []
    normal._measurement_cache.clear()
    normal.solve_step(**args, should_stop=lambda: calls.append(1) and False)
    assert len(calls) == 4
    for after in range(1, 5):
        seen = []

        def stop():
            seen.append(1)
            return len(seen) >= after
        whole = r"^Cancelled while solving the normal equations\.$"
        with pytest.raises(CancelledError, match=whole):
            normal.solve_step(**args, should_stop=stop)
        assert len(seen) == after



def test_cholesky_inverse_is_lapacks_and_leaves_the_interpreter_free(monkeypatch):
    """The inverse of S equals what SciPy's LAPACK wrappers give, bit for
    bit (same routines), is None for a matrix that is not positive definite,
    and its two LAPACK calls go through ctypes C function pointers, which
    release the interpreter lock (SciPy's wrappers hold it, and a desktop
    then stops answering on large blocks: README)."""
    import ctypes

    from rpcblock.core.adjust import normal as nm
    from scipy.linalg import lapack
    for name in ("dpotrf", "dpotri"):
        f = nm._lapack_without_gil(name)
        assert isinstance(f, ctypes._CFuncPtr) and not f._flags_ & ctypes._FUNCFLAG_PYTHONAPI
    calls = []
    real = nm._lapack_without_gil

    def counted(name):
        f = real(name)
        return lambda *args: (calls.append(name), f(*args))[1]
    monkeypatch.setattr(nm, "_lapack_without_gil", counted)
    rng = np.random.default_rng(3)
    for n in (1, 7, 200):
        X = rng.normal(size=(n, n + 2))
        A = X @ X.T + np.eye(n)
        L, _ = lapack.dpotrf(A, lower=1)
        inv, _ = lapack.dpotri(L, lower=1)
        assert np.array_equal(nm.cholesky_inverse(A), np.tril(inv) + np.tril(inv, -1).T)
    assert calls == ["dpotrf", "dpotri"] * 3
    assert nm.cholesky_inverse(np.diag([1.0, -1.0, 2.0])) is None
    assert calls[-1] == "dpotrf"                 # the factor failed: no inverse asked


@pytest.mark.parametrize("zero", [None, "axis", "partial"])
def test_structured_normal_sums_are_the_plain_ones_to_the_last_bit(zero):
    """The normal blocks summed entry by entry, the products that are zero by
    structure not formed (``_normal_sum``, ``_outer_terms``), against the
    per-measurement outer products summed by group: bit for bit, with the
    affine bias model's pattern (each image axis sees three of the six
    parameters), with columns zero in one row only, and with none."""
    rng = np.random.default_rng(11)
    M, n = 500, 37
    X = rng.normal(size=(M, 2, 6))
    Y = rng.normal(size=(M, 2, 3))
    if zero == "axis":
        X[:, 0, 3:] = 0.0
        X[:, 1, :3] = 0.0
    elif zero == "partial":
        X[:, 0, 4:] = 0.0
        X[:, 1, :2] = 0.0
        X[:, :, 5] = 0.0
    w = rng.uniform(0.5, 2.0, size=(M, 2))
    index = rng.integers(0, n, M)
    plain = normal._accumulate(index, normal._outer_sum(X, w, X), n)
    assert np.array_equal(normal._normal_sum(index, X, w, X, n), plain)
    assert np.array_equal(normal._outer_terms(X, w, Y), normal._outer_sum(X, w, Y))
    assert np.array_equal(normal._normal_sum(index, Y, w, Y, n),
                          normal._accumulate(index, normal._outer_sum(Y, w, Y), n))
    v = rng.normal(size=(M, 2))
    plain_vec = X[:, 0, :] * (w[:, 0] * v[:, 0])[:, None] + X[:, 1, :] * (w[:, 1] * v[:, 1])[:, None]
    assert np.array_equal(normal._Columns(w).vec_sum(index, X, v, n),
                          normal._accumulate(index, plain_vec, n))
    order = rng.permutation(M)
    cols = normal._Columns(w).outer_terms(X, Y, order)
    assert np.array_equal(normal._rows(cols), normal._outer_sum(X, w, Y)[order])
    Z = rng.normal(size=(M, 3, 3))
    assert np.array_equal(normal._rows(normal._column_times(cols, normal._columns(Z[order]))),
                          block_times(normal._outer_sum(X, w, Y)[order], Z[order]))
