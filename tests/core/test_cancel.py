"""Cancellation through the progress callback stops ray tracing, the planar
adjustment and the L1 refinement (inside a linear program too) within a second
of the request, with the project's CancelledError."""

import time

import pytest

from rpcblock.core.errors import CancelledError
from rpcblock.core.planar import initial_state, planar_adjustment
from rpcblock.core.raytrace import trace_points
from rpcblock.core.simulate.block import generate, large_block
from rpcblock.core.simulate.scenario import make_scenario


@pytest.fixture(scope="module")
def scenario():
    return make_scenario(generate(large_block(n_images=60, n_points=6000), with_dems=True), 8, "srtm_like")


class Canceller:
    """A progress callback that asks to cancel at its first call and records when."""

    def __init__(self):
        self.asked = None

    def __call__(self, fraction):
        if self.asked is None:
            self.asked = time.perf_counter()
        return True


def _latency(fn):
    c = Canceller()
    with pytest.raises(CancelledError):
        fn(c)
    return time.perf_counter() - c.asked


def test_ray_tracing_and_planar_stop_within_a_second(scenario):
    p, dem = scenario.problem, scenario.dem
    names = p.point_ids[p.obs_point]
    images = [p.image_ids[j] for j in p.obs_image]
    models = dict(zip(p.image_ids, p.rpcs))
    assert _latency(lambda cb: trace_points(models, names, images, p.sample, p.line, dem,
                                            progress=cb)) < 1.0
    state, _ = initial_state(p, dem)
    assert _latency(lambda cb: planar_adjustment(p, dem, state=state, progress=cb)) < 1.0


def test_l1_stops_within_a_second_even_inside_a_linear_program(scenario):
    """The request comes while the first (several-second) program runs; HiGHS
    is interrupted through its callback."""
    from rpcblock.core.l1 import l1_refinement
    p, dem = scenario.problem, scenario.dem
    state, _ = initial_state(p, dem)
    start = time.perf_counter()
    asked = []

    def cancel_after_half_a_second(fraction):
        if time.perf_counter() - start > 0.5:
            asked.append(asked[0] if asked else time.perf_counter())
            return True
        return False
    with pytest.raises(CancelledError):
        l1_refinement(p, dem, state, progress=cancel_after_half_a_second)
    assert asked and time.perf_counter() - asked[0] < 1.0
