"""The stacked evaluation of many RPC models (``geometry.rpcstack``) against
each model on its own: the same values to the last bit, which is what lets
the adjustment use it without changing any result."""

import numpy as np
from rpcblock.core.geometry.angles import lines_of_sight, stacked_lines_of_sight
from rpcblock.core.geometry.rpcformats import read_rpc
from rpcblock.core.geometry.rpcstack import CHUNK, RpcStack, stack_of


def _models(rpc_rasters):
    models = [read_rpc(path) for _, path in sorted(rpc_rasters.items())]
    # Real RPCs have zero coefficients (terms the stacked evaluation adds as
    # exact zeros instead of skipping): the test needs some.
    assert any(np.any(m.samp_den[1:] == 0) or np.any(m.line_num == 0) for m in models)
    return models


def _mixed_points(models, rng, per_model=700):
    """Ground points across every model's domain, the images interleaved and
    more of them than one chunk of the stacked evaluation."""
    idx = np.repeat(np.arange(len(models)), per_model)
    rng.shuffle(idx)
    assert idx.size > 2 * CHUNK
    u = rng.uniform(-1, 1, (3, idx.size))
    lon = np.array([m.lon_off for m in models])[idx] + u[0] * np.abs([m.lon_scale for m in models])[idx]
    lat = np.array([m.lat_off for m in models])[idx] + u[1] * np.abs([m.lat_scale for m in models])[idx]
    h = np.array([m.height_off for m in models])[idx] \
        + u[2] * np.abs([m.height_scale for m in models])[idx]
    return idx, lon, lat, h


def test_stacked_projection_is_each_models_own(rpc_rasters, rng):
    models = _models(rpc_rasters)
    idx, lon, lat, h = _mixed_points(models, rng)
    stack = RpcStack(models)
    s, l = stack.project(idx, lon, lat, h)
    s2, l2, jac = stack.project_with_partials(idx, lon, lat, h)
    for j, m in enumerate(models):
        sel = idx == j
        ms, ml = m.project(lon[sel], lat[sel], h[sel])
        ps, pl, pj = m.project_with_partials(lon[sel], lat[sel], h[sel])
        assert np.array_equal(s[sel], ms) and np.array_equal(l[sel], ml), m.image_id
        assert np.array_equal(s2[sel], ps) and np.array_equal(l2[sel], pl), m.image_id
        assert np.array_equal(jac[sel], pj), m.image_id


def test_stacked_localisation_and_lines_of_sight_are_each_models_own(rpc_rasters, rng):
    models = _models(rpc_rasters)
    idx, lon, lat, h = _mixed_points(models, rng, per_model=700)
    stack = stack_of(models)
    assert stack_of(list(models)) is stack          # kept for the same models
    s, l = stack.project(idx, lon, lat, h)
    loc = stack.localize(idx, s, l, h)
    los = stacked_lines_of_sight(stack, idx, s, l)
    assert loc.converged.mean() > 0.9
    for j, m in enumerate(models):
        sel = idx == j
        own = m.localize(s[sel], l[sel], h[sel])
        assert np.array_equal(loc.lon[sel], own.lon), m.image_id
        assert np.array_equal(loc.lat[sel], own.lat), m.image_id
        assert np.array_equal(loc.converged[sel], own.converged), m.image_id
        assert np.array_equal(los[sel], lines_of_sight(m, s[sel], l[sel]), equal_nan=True), \
            m.image_id
