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


def sin(x):
    return np.sin(_c(x))


def cos(x):
    return np.cos(_c(x))


def tan(x):
    return np.tan(_c(x))


def arcsin(x):
    return np.arcsin(_c(x))


def arccos(x):
    return np.arccos(_c(x))


def arctan(x):
    return np.arctan(_c(x))


def arctan2(y, x):
    return np.arctan2(_c(y), _c(x))


def hypot(x, y):
    return np.hypot(_c(x), _c(y))


def log(x):
    return np.log(_c(x))


def log10(x):
    return np.log10(_c(x))


def exp(x):
    return np.exp(_c(x))


def cbrt(x):
    return np.cbrt(_c(x))
