"""Block-sparse Schur products: the same values as plain sparse algebra, in
threads or not, and repeated (image, point) pairs summed."""

import numpy as np
import pytest
import scipy.sparse as sp

from rpcblock.core import normal
from rpcblock.core.normal import BlockPattern, block_times, measurement_blocks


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
