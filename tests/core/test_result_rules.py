"""An adjustment result's own rules on scripted results (no adjustment
runs): its status codes, immutability, defaults, the flags it names and
the source of every point's height. Milliseconds."""

from dataclasses import FrozenInstanceError, replace

import numpy as np
import pytest
from rpcblock.core.adjust.result import AdjustmentResult, Status, height_source
from rpcblock.core.data.block import Role, State


def _result(status=Status.CONVERGED, **fields):
    """A result of three points and four measurements, the required fields
    only unless ``fields`` says otherwise."""
    state = State(bias=np.zeros((1, 6)), lon=np.zeros(3), lat=np.zeros(3), h=np.zeros(3))
    base = dict(method="scripted", state=state, status=status, iterations=2, reason="test",
                history=(), residuals=np.zeros((4, 2)), sigma0=1.0, bias_sigma=None,
                point_sigma=None, flagged=np.array([True, True, False, False]),
                std_residual=np.zeros(4))
    base.update(fields)
    return AdjustmentResult(**base)


def test_the_status_codes_are_fixed():
    """Numbered like scipy's status codes: 0 is success, and the numbers
    are what a script reading a result's status gets."""
    assert [(s.name, int(s)) for s in Status] == [
        ("CONVERGED", 0), ("ITERATION_LIMIT", 1), ("DIVERGED", 2), ("STOPPED", 3)]


@pytest.mark.parametrize("status", list(Status))
def test_converged_is_a_flag_of_the_status(status):
    assert _result(status).converged is (status == Status.CONVERGED)


def test_a_result_is_immutable_and_compared_by_identity():
    r = _result()
    with pytest.raises(FrozenInstanceError):
        r.sigma0 = 2.0
    # Fields are arrays: a field-wise comparison would be ambiguous, so a
    # result equals itself only.
    twin = replace(r)
    assert (r == twin) is False and r == r


def test_the_optional_fields_default_to_empty_or_none():
    r, other = _result(), _result()
    assert r.warnings == () and r.timings == {}
    # Each result has its own timings.
    assert r.timings is not other.timings
    for name in ("ambiguous", "dem_share", "sigma_px", "sigma_dem", "dem_correction",
                 "components", "sigmas", "bias_choice"):
        assert getattr(r, name) is None, name


def test_named_measurements_are_the_flagged_ones_not_left_unresolved():
    flagged = np.array([True, True, False, False])
    r = _result()
    assert r.unresolved().tolist() == [False] * 4
    assert r.named().tolist() == flagged.tolist()
    amb = np.array([False, True, False, False])
    r = _result(ambiguous=amb)
    assert r.unresolved() is amb
    assert r.named().tolist() == [True, False, False, False]


def test_warnings_are_put_before_and_after_its_own():
    r = _result(warnings=("own",))
    out = r.with_warnings(first=["a", "b"], last=("z",))
    assert out.warnings == ("a", "b", "own", "z")
    assert r.warnings == ("own",)
    assert out.with_warnings().warnings == out.warnings


def test_the_height_source_follows_the_dem_share_and_the_role():
    from types import SimpleNamespace
    role = np.array([Role.TIE, Role.TIE, Role.CHECK, Role.CONTROL, Role.TIE, Role.CONTROL,
                     Role.CONTROL])
    # The last two GCPs come from a reference image: their heights are the DEM's.
    reference = np.array([False] * 5 + [True, True])
    problem = SimpleNamespace(n_points=7, role=role, is_reference=lambda: reference)
    r = _result(dem_share=np.array([0.5, 0.4999, 1.0, 1.0, 0.0, 1.0, 0.2]))
    assert height_source(problem, r).tolist() == ["dem", "rays", "dem", "survey", "rays", "dem",
                                                  "rays"]
    # Without a share every height came from the DEM (the planar methods).
    assert height_source(problem, _result()).tolist() == ["dem", "dem", "dem", "survey", "dem",
                                                          "dem", "dem"]
