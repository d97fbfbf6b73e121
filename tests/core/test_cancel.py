"""Cancellation through the progress callback: ray tracing, the planar and
the bundle adjustments stop at the first check after the request (checks sit
between the stages of every normal-equation solve, not only between
iterations), and the L1 refinement is interrupted inside a running linear
program (HiGHS callback; the structured method polls like the normal
equations), so no stage runs on after a request. Asserted on where the run stopped, not on seconds;
the latency is printed (with -s) for the record."""

import sys
import time

import pytest
from rpcblock.core.adjust.bundle import bundle_adjustment
from rpcblock.core.adjust.l1 import l1_refinement
from rpcblock.core.adjust.planar import planar_adjustment
from rpcblock.core.adjust.start import initial_state
from rpcblock.core.errors import CancelledError
from rpcblock.core.geometry.raytrace import trace_points
from rpcblock.core.simulate.block import large_block
from rpcblock.core.simulate.scenario import make_scenario


@pytest.fixture(scope="module")
def scenario(simulated):
    return make_scenario(simulated(large_block(n_images=60, n_points=6000)), 8, "srtm_like")


class Canceller:
    """A progress callback that asks to cancel from its ``after``-th call on.

    ``calls == after`` afterwards means the request was honoured at the first
    poll that saw it; the polls' places are fixed by the code, not by timing
    (the HiGHS test, whose polls come from the solver's clock, asserts no
    count)."""

    def __init__(self, after=1):
        self.after = after
        self.calls = 0
        self.asked = None

    def __call__(self, fraction):
        self.calls += 1
        if self.calls >= self.after:
            self.asked = self.asked or time.perf_counter()
            return True
        return False


def test_ray_tracing_and_planar_stop_at_the_first_check(scenario):
    p, dem = scenario.problem, scenario.dem
    models = dict(zip(p.image_ids, p.rpcs))
    c = Canceller()
    with pytest.raises(CancelledError):
        trace_points(models, p.point_ids[p.obs_point], [p.image_ids[j] for j in p.obs_image],
                     p.sample, p.line, dem, progress=c)
    assert c.calls == 1          # one image traced, then stopped
    state, _ = initial_state(p, dem)
    c = Canceller()
    with pytest.raises(CancelledError):
        planar_adjustment(p, dem, state=state, progress=c)
    assert c.calls == 1          # stopped at the first check, inside the first step
    print(f"planar stopped {time.perf_counter() - c.asked:.3f} s after the request")


def test_bundle_stops_inside_its_first_step(scenario):
    """The block has all three views (well-converging): the bundle runs, and
    the first poll (between the stages of the normal equations) stops it."""
    p, dem = scenario.problem, scenario.dem
    state, _ = initial_state(p, dem)
    c = Canceller()
    with pytest.raises(CancelledError):
        bundle_adjustment(p, dem, state=state, progress=c)
    assert c.calls == 1
    c = Canceller(after=3)
    with pytest.raises(CancelledError):
        bundle_adjustment(p, dem, state=state, progress=c)
    assert c.calls == 3          # two checks passed, the third stops it: all in the first iteration


@pytest.mark.parametrize("stage", [pytest.param("huber", marks=pytest.mark.slow),
                                   "least squares"])
def test_adaptive_stops_in_its_robust_and_its_least_squares_stage(scenario, stage):
    """A request honoured at the next poll: in the first step of the Huber
    stage (progress 0-30 %), and in the least-squares stage (60-100 %). The
    bias model is given here (its choice has a test of its own)."""
    from rpcblock.core.adjust.adaptive import AdaptiveSettings, adaptive_adjustment
    p, dem = scenario.problem, scenario.dem
    state, _ = initial_state(p, dem)
    given = AdaptiveSettings(choose_bias_model=False)
    seen = []
    adaptive_adjustment(p, dem, given, state=state, progress=lambda f: seen.append(f) and False)
    first_ls = next(k for k, f in enumerate(seen) if f >= 0.6)
    after = 1 if stage == "huber" else first_ls + 2
    c = Canceller(after=after)
    fractions = []

    def progress(f):
        fractions.append(f)
        return c(f)
    with pytest.raises(CancelledError):
        adaptive_adjustment(p, dem, given, state=state, progress=progress)
    assert c.calls == after
    assert (fractions[-1] <= 0.3) if stage == "huber" else (fractions[-1] >= 0.6)


def test_adaptive_stops_while_choosing_the_bias_model(scenario):
    """The bias model's leave-one-out fits poll too: a request at the third
    poll stops the run there, before the robust stage."""
    from rpcblock.core.adjust.adaptive import adaptive_adjustment
    p, dem = scenario.problem, scenario.dem
    state, _ = initial_state(p, dem)
    c = Canceller(after=3)
    with pytest.raises(CancelledError, match="bias model"):
        adaptive_adjustment(p, dem, state=state, progress=c)
    assert c.calls == 3


@pytest.mark.highspy
def test_l1_is_interrupted_inside_a_linear_program(scenario):
    p, dem = scenario.problem, scenario.dem
    state, _ = initial_state(p, dem)
    c = Canceller(after=3)       # HiGHS polls during the first program
    with pytest.raises(CancelledError, match="linear program was interrupted"):
        l1_refinement(p, dem, state, progress=c)
    print(f"L1 stopped {time.perf_counter() - c.asked:.3f} s after the request")


def test_l1_without_highspy_is_interrupted_inside_a_linear_program(scenario, monkeypatch):
    """Without highspy the programs go to the structured method, which polls
    once per interior point iteration and between the stages of its solve."""
    monkeypatch.setitem(sys.modules, "highspy", None)     # import highspy -> ImportError
    p, dem = scenario.problem, scenario.dem
    state, _ = initial_state(p, dem)
    c = Canceller(after=3)
    with pytest.raises(CancelledError, match="interrupted|normal equations"):
        l1_refinement(p, dem, state, progress=c)
    assert c.calls == 3          # the third poll, inside the first program, stopped it
