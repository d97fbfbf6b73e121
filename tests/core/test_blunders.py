"""Blunder removal on the simulator presets: 1-10 % of the tie-point
measurements replaced by gross errors of 20-100 pixels."""

import numpy as np
import pytest
from helpers import preset_spec, with_blunders
from rpcblock.core.adjust.blunders import remove_blunders
from rpcblock.core.adjust.bundle import bundle_adjustment
from rpcblock.core.adjust.planar import planar_adjustment
from rpcblock.core.products.accuracy import check_accuracy
from rpcblock.core.simulate.block import th1_like, zy3_like
from rpcblock.core.simulate.scenario import make_scenario


@pytest.mark.parametrize("preset", [th1_like, zy3_like])
@pytest.mark.parametrize("method", ["planar", "bundle"])
def test_blunders_are_found_and_removed(simulated, preset, method):
    sc = make_scenario(simulated(preset_spec(preset, ("srtm_like",), n_tp=300)), 8, "srtm_like")
    fn = planar_adjustment if method == "planar" else bundle_adjustment
    clean = check_accuracy(sc.problem, fn(sc.problem, sc.dem).state)
    for fraction in (0.01, 0.05, 0.10):
        prob, bad = with_blunders(sc.problem, fraction, seed=int(fraction * 1000))
        r = remove_blunders(prob, lambda ex: fn(prob, sc.dem, exclude=ex))
        a = check_accuracy(prob, r.state)
        truth = np.zeros(prob.n_obs, dtype=bool)
        truth[bad] = True
        recall = (r.flagged & truth).sum() / truth.sum()
        false = (r.flagged & ~truth).sum() / (~truth).sum()
        named = r.flagged & ~r.ambiguous
        false_named = (named & ~truth).sum() / (~truth).sum()
        recall_named = (named & truth).sum() / truth.sum()
        print(f"{preset.__name__} {method} {fraction:.0%}: recall {recall:.3f} (named "
              f"{recall_named:.3f}), false flags "
              f"{false:.4f} (named blunders {false_named:.4f}, with unresolved points "
              f"{false - false_named:.4f}), plane {a.rms_plane:.2f} m "
              f"(clean {clean.rms_plane:.2f} m)")
        assert recall >= 0.95, (fraction, recall)
        assert not np.any(r.ambiguous & ~r.flagged)
        # Good measurements named as blunders: under 1 %. Good measurements
        # left out unresolved: no more than those no method can check, the
        # good ones of tie points where at most one good measurement stands
        # against a blunder (ZY-3-like, tie points in three images: 0.19 % at
        # 5 %, 0.99 % at 10 % blunders). Before the pairs of three-measurement
        # points were tried, the bundle left up to 4.8 % out.
        assert false_named < 0.01, (fraction, false_named)
        n = np.bincount(prob.obs_point, minlength=prob.n_points)
        nb = np.bincount(prob.obs_point[truth], minlength=prob.n_points)
        hopeless = (prob.role == 2) & (nb > 0) & (n - nb <= 1)
        floor = ((~truth) & hopeless[prob.obs_point]).sum() / (~truth).sum()
        print(f"    good measurements no method can check: {floor:.4f}")
        assert false - false_named <= floor + 1e-9, (fraction, false - false_named, floor)
        assert a.rms_plane <= 1.10 * clean.rms_plane, (fraction, a.rms_plane, clean.rms_plane)

