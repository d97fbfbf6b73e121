"""The settings of the adjustment check every value where they are made: a
bad value of each kind raises SettingsError (a ValueError) naming the class,
the field and the value, before any computation; every method carries the
iteration's settings as one embedded IterationSettings."""

import math
from dataclasses import fields, replace

import numpy as np
import pytest
from rpcblock.core.adjust.adaptive import AdaptiveSettings, Robust
from rpcblock.core.adjust.bundle import BundleSettings
from rpcblock.core.adjust.dem_correction import DemCorrectionMode
from rpcblock.core.adjust.kernel import IterationSettings
from rpcblock.core.adjust.l1 import L1_ITERATION, L1Settings
from rpcblock.core.adjust.lp import LpSolver, solve_l1
from rpcblock.core.adjust.planar import PlanarSettings
from rpcblock.core.errors import RpcBlockError, SettingsError

POSITIVE_INTEGER = "a positive integer"
POSITIVE_FINITE = "a positive finite number"
POSITIVE = "a positive number"
AT_LEAST_0 = "a finite number of at least 0"
BOOLEAN = "True or False"

BAD = [
    (IterationSettings, "max_iterations", 0, POSITIVE_INTEGER),
    (IterationSettings, "max_iterations", 2.0, POSITIVE_INTEGER),
    (IterationSettings, "max_iterations", True, POSITIVE_INTEGER),
    (IterationSettings, "tol_plane", 0.0, POSITIVE_FINITE),
    (IterationSettings, "tol_height", -1e-3, POSITIVE_FINITE),
    (IterationSettings, "tol_bias", math.inf, POSITIVE_FINITE),
    (IterationSettings, "tol_plane", math.nan, POSITIVE_FINITE),
    (IterationSettings, "tol_plane", "0.001", POSITIVE_FINITE),
    (IterationSettings, "huber_k", 0.0, "None or " + POSITIVE_FINITE),
    (IterationSettings, "precision", 1, BOOLEAN),
    (IterationSettings, "datum", "yes", BOOLEAN),
    (PlanarSettings, "iteration", {"max_iterations": 3}, "an instance of IterationSettings"),
    (BundleSettings, "iteration", None, "an instance of IterationSettings"),
    (BundleSettings, "min_angle", -1.0, AT_LEAST_0),
    (BundleSettings, "max_condition", 0.0, POSITIVE),
    (L1Settings, "bound_plane", 0.0, POSITIVE_FINITE),
    (L1Settings, "bound_bias", math.inf, POSITIVE_FINITE),
    (L1Settings, "shrink", 1.0, "a number between 0 and 1 (exclusive)"),
    (L1Settings, "keep_region", -0.1, AT_LEAST_0),
    (L1Settings, "tol_objective", math.nan, AT_LEAST_0),
    (L1Settings, "time_limit", 0.0, POSITIVE),
    (L1Settings, "solver", "highspy",
     "one of LpSolver.AUTO, LpSolver.HIGHSPY, LpSolver.STRUCTURED, LpSolver.SCIPY"),
    (L1Settings, "min_gcps_dem_bias", 0, POSITIVE_INTEGER),
    (L1Settings, "polish", None, BOOLEAN),
    (AdaptiveSettings, "robust", "huber", "one of Robust.HUBER, Robust.L1, Robust.NONE"),
    (AdaptiveSettings, "dem_correction", "gcps",
     "one of DemCorrectionMode.GCPS, DemCorrectionMode.JOINT, DemCorrectionMode.NONE"),
    (AdaptiveSettings, "max_rounds", 0, POSITIVE_INTEGER),
    (AdaptiveSettings, "tol_sigma", 0.0, POSITIVE_FINITE),
    (AdaptiveSettings, "dem_cluster", -1.0, AT_LEAST_0),
    (AdaptiveSettings, "estimate_sigmas", "no", BOOLEAN),
]


@pytest.mark.parametrize("cls, name, value, what", BAD,
                         ids=[f"{c.__name__}.{n}={v!r}" for c, n, v, _ in BAD])
def test_a_bad_value_is_named_where_it_is_made(cls, name, value, what):
    with pytest.raises(SettingsError) as info:
        cls(**{name: value})
    assert str(info.value) == f"{cls.__name__}.{name} must be {what}, not {value!r}."
    # A ValueError for Python callers; an RpcBlockError, so that the
    # algorithms report it as a Processing error.
    assert isinstance(info.value, ValueError) and isinstance(info.value, RpcBlockError)


def test_a_changed_copy_is_checked_too():
    with pytest.raises(SettingsError, match=r"^IterationSettings\.max_iterations must be"):
        replace(L1_ITERATION, max_iterations=-3)


def test_the_limits_of_each_range_and_numpy_scalars_are_accepted():
    IterationSettings(max_iterations=np.int64(5), tol_plane=np.float64(1e-3), tol_bias=1,
                      huber_k=None, precision=np.bool_(False))
    BundleSettings(min_angle=0.0, max_condition=math.inf)
    L1Settings(time_limit=math.inf, tol_objective=0.0, keep_region=2.0, min_gcps_dem_bias=1)
    AdaptiveSettings(dem_cluster=0.0)


def test_a_robust_stage_needs_a_huber_threshold():
    plain = IterationSettings(huber_k=None)
    for robust in (Robust.HUBER, Robust.L1):
        with pytest.raises(SettingsError, match=(
                rf"^AdaptiveSettings\.robust is {robust} but iteration\.huber_k is None")):
            AdaptiveSettings(plain, robust=robust)
    AdaptiveSettings(plain, robust=Robust.NONE)


def test_the_lp_solver_is_an_enum():
    G = np.eye(2)
    with pytest.raises(ValueError, match=r"^prefer must be an LpSolver, not 'scipy'\.$"):
        solve_l1(G, np.zeros(2), -np.ones(2), np.ones(2), prefer="scipy")


@pytest.mark.parametrize("cls", [PlanarSettings, BundleSettings, L1Settings, AdaptiveSettings])
def test_every_method_embeds_the_iteration_and_repeats_none_of_it(cls):
    """One type for what every method shares: a method's own fields never
    repeat the iteration's (as BundleSettings' tol_point once did)."""
    shared = {f.name for f in fields(IterationSettings)}
    own = {f.name: f for f in fields(cls)}
    assert own["iteration"].type in (IterationSettings, "IterationSettings")
    assert not shared & set(own), shared & set(own)
    assert isinstance(cls().iteration, IterationSettings)


def test_the_choices_are_enums():
    a = AdaptiveSettings()
    assert (a.robust, a.dem_correction) == (Robust.HUBER, DemCorrectionMode.GCPS)
    assert L1Settings().solver is LpSolver.AUTO
