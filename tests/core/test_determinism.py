"""Same inputs, same bits: the transcendental functions of the core on
strided views (numpy's vectorised kernels vary in the last bit there on
AVX-512 machines), and the simulator's camera and RPC fit repeated in one
process with different allocation patterns."""

from dataclasses import replace

import numpy as np
import pytest
from rpcblock.core.geometry import detmath as dm

FUNCTIONS = ["sin", "cos", "tan", "arcsin", "arccos", "arctan", "log", "log10", "exp", "cbrt"]


@pytest.mark.parametrize("name", FUNCTIONS)
def test_strided_inputs_give_the_contiguous_result(name):
    rng = np.random.default_rng(1)
    X = rng.uniform(0.1, 0.9, size=(3087, 3))
    f, ref = getattr(dm, name), getattr(np, name)
    expected = ref(np.ascontiguousarray(X[:, 1]))
    keep = []
    for trial in range(40):
        keep.append(np.empty(trial + 1))          # shift later allocations
        assert np.array_equal(f(X[:, 1]), expected), trial
    assert np.array_equal(dm.arctan2(X[:, 0], X[:, 2]),
                          np.arctan2(np.ascontiguousarray(X[:, 0]), np.ascontiguousarray(X[:, 2])))
    assert dm.sin(0.5) == np.sin(0.5)                                 # scalars pass through


def test_camera_and_rpc_fit_repeat_bit_for_bit():
    from rpcblock.core.simulate.block import generate, th1_like
    from rpcblock.core.simulate.rpcfit import fit_rpc
    block = generate(replace(th1_like(), dems=()), with_dems=False)
    cam = block.images[0].true_camera
    s = np.linspace(0, cam.width - 1, 50)
    first = fit_rpc(cam, "x", 0.0, 500.0)
    lon0, lat0 = cam.image_to_ground(s, s, 100.0)
    keep = []
    for trial in range(10):
        keep.append(np.empty(7 * trial + 3))
        again = fit_rpc(cam, "x", 0.0, 500.0)
        assert np.array_equal(again.model.samp_num, first.model.samp_num), trial
        assert np.array_equal(again.model.line_den, first.model.line_den), trial
        assert again.rms_error == first.rms_error, trial
        lon, lat = cam.image_to_ground(s, s, 100.0)
        assert np.array_equal(lon, lon0) and np.array_equal(lat, lat0), trial
