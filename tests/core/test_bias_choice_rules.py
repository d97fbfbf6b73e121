"""The choice of the bias model, rule by rule, with a scripted fit (no
adjustment runs): the leave-one-out RMS of the GCPs against errors put in
by hand and summed here, the folds and their starts as recorded, the
choice among the candidates and its reasons, cancellation, and the
settings the quick fit hands to the kernel. Errors east, north, up in
metres; lon, lat in degrees. Milliseconds."""

from dataclasses import FrozenInstanceError, replace
from types import SimpleNamespace

import numpy as np
import pytest
import rpcblock.core.adjust.bias_choice as bc
from rpcblock.core.adjust.kernel import HUBER_K, IterationSettings, PointModel
from rpcblock.core.data.block import BiasModel, Problem, Role, State
from rpcblock.core.errors import CancelledError

A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)


def _metres_per_degree(lat):
    """WGS84 radii of curvature (prime vertical, meridian) in metres per
    degree of longitude and latitude, written out."""
    phi = np.radians(lat)
    w = np.sqrt(1 - E2 * np.sin(phi) ** 2)
    return np.radians(1.0) * A / w * np.cos(phi), np.radians(1.0) * A * (1 - E2) / w ** 3


def _problem(n_gcp, n_images=3, model=BiasModel.AFFINE, n_other=6):
    rng = np.random.default_rng(n_gcp)
    P = n_gcp + n_other
    role = np.full(P, Role.TIE)
    role[:n_gcp] = Role.CONTROL
    role[n_gcp:n_gcp + 2] = Role.CHECK
    survey = np.full((P, 3), np.nan)
    survey[:n_gcp + 2] = np.stack([30.0 + rng.uniform(-0.1, 0.1, n_gcp + 2),
                                   -20.0 + rng.uniform(-0.1, 0.1, n_gcp + 2),
                                   rng.uniform(100, 900, n_gcp + 2)], axis=1)
    e = np.zeros(0, int)
    return Problem(image_ids=[f"im{k}" for k in range(n_images)], rpcs=[],
                   point_ids=np.array([f"g{k}" for k in range(P)]), role=role, survey=survey,
                   obs_point=e, obs_image=e, sample=np.zeros(0), line=np.zeros(0), obs_row=e,
                   bias_model=model)


class ScriptedFit:
    """``fit(problem, start=None)``: every left-out GCP (a CHECK among the
    problem's original GCPs) lands ``error[model][p] * (1 + 0.1 * k)``
    metres (east, north, up) from its survey, k the number left out
    together; records every call."""

    def __init__(self, problem, seed=0, scale=None):
        self.gcps = np.nonzero(problem.role == Role.CONTROL)[0]
        rng = np.random.default_rng(seed)
        scale = scale or {BiasModel.SHIFT: 2.0, BiasModel.SHIFT_DRIFT: 1.0,
                          BiasModel.AFFINE: 1.5}
        self.error = {m: rng.normal(0, s, (problem.n_points, 3)) for m, s in scale.items()}
        self.calls = []

    def offsets(self, model, out):
        return self.error[model][out] * (1 + 0.1 * out.size)

    def __call__(self, problem, start=None):
        out = self.gcps[problem.role[self.gcps] == Role.CHECK]
        lon, lat, h = (problem.survey[:, c].copy() for c in range(3))
        if out.size:
            d = self.offsets(problem.bias_model, out)
            mx, my = _metres_per_degree(problem.survey[out, 1])
            lat[out] += d[:, 1] / my
            lon[out] += d[:, 0] / mx
            h[out] += d[:, 2]
        state = State(bias=np.zeros((problem.n_images, 6)), lon=lon, lat=lat, h=h)
        self.calls.append(SimpleNamespace(model=problem.bias_model, out=out, start=start,
                                          state=state))
        return SimpleNamespace(state=state)


def _folds(gcps):
    k = min(gcps.size, 5)
    return [gcps[i::k] for i in range(k)]


def _loo_sq_by_hand(fit, model):
    """Each GCP's left-out squared error, in the GCPs' order."""
    sq = np.zeros(fit.gcps.size)
    folds = min(fit.gcps.size, 5)
    for k, out in enumerate(_folds(fit.gcps)):
        sq[k::folds] = np.sum(fit.offsets(model, out) ** 2, axis=1)
    return sq


def _loo_by_hand(fit, model):
    return float(np.sqrt(np.mean(_loo_sq_by_hand(fit, model))))


def _choice_by_hand(fit):
    """The simplest candidate, replaced by each richer one whose mean
    left-out squared error is lower by more than the standard error of the
    paired differences (written out with a loop)."""
    best, best_sq = None, None
    for m in bc.CANDIDATES:
        sq = _loo_sq_by_hand(fit, m)
        if best is None:
            best, best_sq = m, sq
            continue
        d = [a - b for a, b in zip(sq, best_sq)]
        mean = sum(d) / len(d)
        se = (sum((x - mean) ** 2 for x in d) / (len(d) - 1)) ** 0.5 / len(d) ** 0.5
        if mean < -se:
            best, best_sq = m, sq
    return best


def test_the_limits_are_those_documented():
    assert bc.CANDIDATES == (BiasModel.SHIFT, BiasModel.SHIFT_DRIFT, BiasModel.AFFINE)
    assert (bc.MIN_GCPS, bc.MAX_CAMERA_UNKNOWNS, bc.MAX_FOLDS) == (3, 600, 5)
    assert (bc.QUICK_TOLERANCE, bc.QUICK_MAX_ITERATIONS, bc.FOLD_ITERATIONS) == (10.0, 10, 2)
    assert bc.NAMES == {BiasModel.SHIFT: "shift", BiasModel.SHIFT_DRIFT: "shift + drift",
                        BiasModel.AFFINE: "affine"}
    with pytest.raises(FrozenInstanceError):
        bc.BiasChoice(BiasModel.SHIFT, "", {}).model = BiasModel.AFFINE


@pytest.mark.parametrize("n_gcp", [3, 7, 12])
def test_the_left_out_rms_sums_each_folds_errors(n_gcp):
    """Fold k leaves out every fifth GCP from the k-th on (each GCP once),
    starts from the fit with every GCP, and the RMS is over all GCPs of
    their 3D errors in metres."""
    problem = _problem(n_gcp)
    fit = ScriptedFit(problem)
    stops = []
    got = bc.loo_rms(problem, fit, lambda: stops.append(len(fit.calls)))
    assert got == pytest.approx(_loo_by_hand(fit, BiasModel.AFFINE), rel=1e-6)
    whole, *folds = fit.calls
    assert whole.start is None and whole.out.size == 0
    assert [c.out.tolist() for c in folds] == [f.tolist() for f in _folds(fit.gcps)]
    assert all(c.start is whole.state for c in folds)
    # stop() before every fit, the first one included.
    assert stops == list(range(len(fit.calls)))
    assert bc.loo_rms(problem, ScriptedFit(problem)) == pytest.approx(got, rel=1e-12)


@pytest.mark.parametrize("given, n_gcp, n_images, model, reason", [
    (BiasModel.SHIFT, 8, 3, BiasModel.SHIFT, "shift (as given)"),
    (BiasModel.AFFINE, 0, 3, BiasModel.AFFINE, "affine: a free network, no GCP to choose by"),
    (BiasModel.SHIFT_DRIFT, 0, 3, BiasModel.SHIFT_DRIFT,
     "shift + drift: a free network, no GCP to choose by"),
    (BiasModel.AFFINE, 2, 3, BiasModel.SHIFT, "shift: 2 GCP(s) cannot fix the linear terms"),
    (BiasModel.AFFINE, 8, 101, BiasModel.AFFINE,
     "affine: the block is too large to fit every candidate (101 images, 606 camera "
     "unknowns; at most 600)"),
])
def test_blocks_that_need_no_choice_keep_a_model_without_fitting(given, n_gcp, n_images, model,
                                                                 reason):
    problem = _problem(n_gcp, n_images, given)
    fit = ScriptedFit(problem)
    choice = bc.choose_bias_model(problem, fit)
    assert (choice.model, choice.reason, choice.scores) == (model, reason, {})
    assert fit.calls == []


def test_the_smallest_left_out_error_wins_and_the_reason_lists_them():
    problem = _problem(7)
    fit = ScriptedFit(problem)
    polls = []
    choice = bc.choose_bias_model(problem, fit, lambda f: polls.append(f) and False)
    want = {bc.NAMES[m]: _loo_by_hand(fit, m) for m in bc.CANDIDATES}
    assert choice.scores == pytest.approx(want, rel=1e-6)
    assert list(choice.scores) == ["shift", "shift + drift", "affine"]
    best = _choice_by_hand(fit)
    assert best == BiasModel.SHIFT_DRIFT and choice.model == best
    listed = ", ".join(f"{k} {v:.2f} m" for k, v in choice.scores.items())
    assert choice.reason == ("shift + drift: the leave-one-out errors of the 7 GCPs "
                             f"({listed}, left out in 5 folds; a richer model only where "
                             "smaller by more than one standard error)")
    # Polled with 0.0 before every fit: three candidates, six fits each.
    assert polls == [0.0] * 18 and len(fit.calls) == 18
    # Each candidate's fits were of that model.
    assert [c.model for c in fit.calls] == [m for m in bc.CANDIDATES for _ in range(6)]


def test_a_richer_model_within_its_standard_error_is_not_taken():
    """Affine errors slightly below the shift's at every GCP but one, where
    they are far above: the mean is lower, by less than one standard error
    of the paired differences, and the shift stays; the same affine errors
    without that GCP's excess are clearly better, and win."""
    problem = _problem(6, model=BiasModel.AFFINE)
    fit = ScriptedFit(problem)
    fit.error[BiasModel.SHIFT_DRIFT] = 10.0 * fit.error[BiasModel.SHIFT]
    shift = fit.error[BiasModel.SHIFT]
    fit.error[BiasModel.AFFINE] = 0.5 * shift
    g = fit.gcps[0]
    d_shift = _loo_sq_by_hand(fit, BiasModel.SHIFT)

    def within_one_se():
        diff = _loo_sq_by_hand(fit, BiasModel.AFFINE) - d_shift
        return 0 > diff.mean() > -diff.std(ddof=1) / np.sqrt(diff.size)
    # GCP g's affine error grown until the mean gain falls within one
    # standard error.
    for f in np.linspace(0.5, 10.0, 400):
        fit.error[BiasModel.AFFINE][g] = f * shift[g]
        if within_one_se():
            break
    sq_a = _loo_sq_by_hand(fit, BiasModel.AFFINE)
    diff = sq_a - d_shift
    assert diff.mean() < 0 and diff.mean() > -diff.std(ddof=1) / np.sqrt(diff.size)
    assert bc.choose_bias_model(problem, fit).model == BiasModel.SHIFT == _choice_by_hand(fit)
    fit.error[BiasModel.AFFINE][g] = 0.5 * shift[g]
    assert bc.choose_bias_model(problem, fit).model == BiasModel.AFFINE == _choice_by_hand(fit)


@pytest.mark.parametrize("sq, best, want", [
    # One GCP: no standard error, never clearly better.
    ([0.0], [5.0], False),
    # Two GCPs, both far better: mean -10.25 below minus 0.25.
    ([0.0, 0.0], [10.0, 10.5], True),
    # Three: mean -0.667 below minus the standard error with n - 1 (0.601),
    # not below it with n - 2 (0.850).
    ([1.5, 0.0, 0.5], [1.0, 1.0, 2.0], True),
    # Three: better on average (-0.333) but within one standard error (0.882).
    ([3.0, 0.0, 0.0], [1.0, 1.0, 2.0], False),
])
def test_clearly_better_is_the_one_standard_error_rule_written_out(sq, best, want):
    """``_clearly_better`` against the rule written out with loops: the mean
    of the paired differences (square metres) below minus its standard
    error, the sample standard deviation (n - 1) over sqrt(n); false with
    fewer than two GCPs (no standard error)."""
    d = [a - b for a, b in zip(sq, best)]
    n = len(d)
    if n < 2:
        by_hand = False
    else:
        m = sum(d) / n
        s = (sum((x - m) ** 2 for x in d) / (n - 1)) ** 0.5
        by_hand = m < -s / n ** 0.5
    assert by_hand == want
    assert bool(bc._clearly_better(np.array(sq), np.array(best))) == want


def test_the_candidates_stop_at_the_model_given_and_a_tie_keeps_the_simpler():
    problem = _problem(5, model=BiasModel.SHIFT_DRIFT)
    fit = ScriptedFit(problem)
    fit.error[BiasModel.SHIFT_DRIFT] = fit.error[BiasModel.SHIFT].copy()
    choice = bc.choose_bias_model(problem, fit)
    assert list(choice.scores) == ["shift", "shift + drift"]
    assert choice.scores["shift"] == choice.scores["shift + drift"]
    assert choice.model == BiasModel.SHIFT
    # A block of exactly MAX_CAMERA_UNKNOWNS camera unknowns is fitted, and
    # so is a block of exactly MIN_GCPS GCPs.
    for n_gcp, n_images in ((5, 100), (3, 3)):
        block = _problem(n_gcp, n_images=n_images)
        fit = ScriptedFit(block, scale={BiasModel.SHIFT: 3.0, BiasModel.SHIFT_DRIFT: 0.5,
                                        BiasModel.AFFINE: 2.0})
        choice = bc.choose_bias_model(block, fit)
        assert choice.model == BiasModel.SHIFT_DRIFT and len(choice.scores) == 3
        assert len(fit.calls) == 3 * (min(n_gcp, 5) + 1)


@pytest.mark.parametrize("at", [0, 5])
def test_a_cancelled_choice_raises_before_the_next_fit(at):
    problem = _problem(4)
    fit = ScriptedFit(problem)
    asked = []

    def progress(fraction):
        asked.append(fraction)
        return len(asked) > at
    with pytest.raises(CancelledError, match="^Cancelled while choosing the bias model.$"):
        bc.choose_bias_model(problem, fit, progress)
    assert len(fit.calls) == at


def test_the_quick_fit_hands_the_kernel_loose_settings(monkeypatch):
    calls = []

    def fake_iterate(problem, dem, models, settings, state, method, progress, exclude):
        calls.append(SimpleNamespace(problem=problem, dem=dem, models=models, settings=settings,
                                     state=state, method=method, progress=progress,
                                     exclude=exclude))
        return "result"
    monkeypatch.setattr(bc, "iterate", fake_iterate)
    problem = _problem(5)
    state0 = State(bias=np.zeros((3, 6)), lon=np.zeros(11), lat=np.zeros(11), h=np.zeros(11))
    other = State(bias=np.ones((3, 6)), lon=np.zeros(11), lat=np.zeros(11), h=np.zeros(11))
    exclude = np.zeros(4, bool)
    fit = bc.quick_fit("dem", state0, exclude)
    assert fit(problem) == "result"
    c = calls[-1]
    base = IterationSettings()
    assert c.problem is problem and c.dem == "dem" and c.state is state0
    assert c.method == "bias choice" and c.progress is None and c.exclude is exclude
    assert np.array_equal(c.models, np.full(11, PointModel.DEM_WEIGHTED))
    s = c.settings
    assert s.max_iterations == 10
    assert (s.tol_plane, s.tol_height, s.tol_bias) == pytest.approx(
        (10 * base.tol_plane, 10 * base.tol_height, 10 * base.tol_bias), rel=1e-12)
    assert s.huber_k == HUBER_K and s.precision is False
    fit(problem, other)
    assert calls[-1].state is other and calls[-1].settings.max_iterations == 2
    assert replace(calls[-1].settings, max_iterations=10) == s
    few = bc.quick_fit("dem", state0, max_iterations=1)
    few(problem)
    assert calls[-1].settings.max_iterations == 1 and calls[-1].exclude is None
    few(problem, other)
    assert calls[-1].settings.max_iterations == 1
    assert bc.quick_fit("dem", state0, max_iterations=50).__call__(problem) == "result"
    assert calls[-1].settings.max_iterations == 10


def test_the_reason_says_when_the_gcps_are_left_out_in_folds():
    """Up to MAX_FOLDS GCPs each is left out alone; beyond, several at once,
    and the reason says so (it is then no longer leave-one-out)."""
    for n_gcp, folded in ((5, False), (6, True)):
        problem = _problem(n_gcp)
        reason = bc.choose_bias_model(problem, ScriptedFit(problem)).reason
        assert (", left out in 5 folds;" in reason) == folded, reason
