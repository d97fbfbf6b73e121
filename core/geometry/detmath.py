"""Transcendental functions that give the same bits on every run.

On this project's reference machine (numpy 1.24 with AVX-512), numpy's
vectorised sin, cos, arctan, log, exp, ... return results that differ in the
last bit from run to run when their input is a strided view (a column of an
(N, 3) array): such inputs are copied chunk by chunk into internal buffers
whose alignment varies, and the vectorised kernel rounds differently with it.
Contiguous inputs are deterministic (checked at every offset). These wrappers
pass contiguous inputs; results are those of numpy otherwise. Angles in
radians, as numpy's.
"""

from __future__ import annotations

import numpy as np


def _c(x):
    if isinstance(x, np.ndarray) and x.ndim > 0 and not x.flags.c_contiguous:
        return np.ascontiguousarray(x)
    return x


def _contiguous(ufunc):
    def f(*args):
        return ufunc(*(_c(a) for a in args))
    f.__name__ = ufunc.__name__
    f.__doc__ = f"numpy.{ufunc.__name__} with contiguous inputs (same bits on every run)."
    return f


sin = _contiguous(np.sin)
cos = _contiguous(np.cos)
tan = _contiguous(np.tan)
arcsin = _contiguous(np.arcsin)
arccos = _contiguous(np.arccos)
arctan = _contiguous(np.arctan)
arctan2 = _contiguous(np.arctan2)
hypot = _contiguous(np.hypot)
log = _contiguous(np.log)
log10 = _contiguous(np.log10)
exp = _contiguous(np.exp)
cbrt = _contiguous(np.cbrt)
