"""The connected parts of a block (issue 29 item 5): a block in two parts
that share no point, all GCPs in one, is counted, warned about by name, and
its check RMS given per part."""

from dataclasses import replace

import numpy as np
import pytest
from rpcblock.core.data import intake as it
from rpcblock.core.data.block import build_problem
from rpcblock.core.data.connectivity import connected_parts, connectivity_warnings
from rpcblock.core.data.measurements import Measurements
from rpcblock.core.simulate.block import generate, th1_like

NORTH = ("P1_S01_NAD", "P2_S01_NAD")
SOUTH = ("P1_S02_NAD", "P2_S02_NAD")


@pytest.fixture(scope="module")
def scenario():
    from rpcblock.core.simulate.scenario import make_scenario
    spec = th1_like()
    # The nadir camera alone: a block of two passes of two scenes.
    block = generate(replace(spec, cameras=tuple(c for c in spec.cameras if c.name == "NAD"),
                             dems=tuple(d for d in spec.dems if d.name == "srtm_like")))
    return make_scenario(block, 8, "srtm_like")


def _split(sc):
    """The TH-1-like nadir block (two passes of two scenes) cut between its
    northern and southern scenes: a point measured in both keeps the
    measurements of the side where it has more (the north on a tie), the
    GCPs of the south become check points. Returns (intake, problem)."""
    pr = sc.problem
    img = np.array(pr.image_ids)[pr.obs_image]
    north = np.isin(img, NORTH)
    n_north = np.bincount(pr.obs_point, weights=north, minlength=pr.n_points)
    n_all = pr.images_of_point()
    keep_north = n_north >= n_all - n_north
    keep = np.where(keep_north[pr.obs_point], north, ~north)
    m = Measurements(pr.point_ids[pr.obs_point][keep], img[keep], pr.sample[keep],
                     pr.line[keep], np.arange(1, keep.sum() + 1))
    gcp, chk = {}, {}
    for k, p in enumerate(pr.point_ids.tolist()):
        if pr.role[k] == 0 and keep_north[k]:
            gcp[p] = tuple(pr.survey[k])
        elif pr.role[k] in (0, 1):
            chk[p] = tuple(pr.survey[k])
    r = it.admit(dict(zip(pr.image_ids, pr.rpcs)), m, gcp, chk)
    return r, build_problem(r.models, r.meas, r.control, r.check, pr.bias_model, pr.sigmas)


def test_a_block_in_two_parts_is_counted_warned_and_scored_per_part(scenario, tmp_path):
    from rpcblock.core.adjust.planar import planar_adjustment
    from rpcblock.core.products.accuracy import accuracy_by_part, check_accuracy
    from rpcblock.core.products.report import write_report
    whole, _, _ = connected_parts(scenario.problem)
    assert len(whole) == 1 and connectivity_warnings(whole) == []
    _, problem = _split(scenario)
    parts, point_part, image_part = connected_parts(problem)
    assert [p.images for p in parts] == [NORTH, SOUTH]
    assert parts[0].n_control > 0 and parts[1].n_control == 0 and parts[1].n_check > 0
    assert image_part.tolist() == [0 if i in NORTH else 1 for i in problem.image_ids]
    warnings = connectivity_warnings(parts)
    assert len(warnings) == 2 and "falls into 2 parts" in warnings[0]
    assert "part 2 (images P1_S02_NAD, P2_S02_NAD) has no GCP" in warnings[1]
    result = planar_adjustment(problem, scenario.dem)
    by_part = accuracy_by_part(problem, result.state)
    block = check_accuracy(problem, result.state)
    assert [p.number for p, _ in by_part] == [1, 2]
    n = np.array([a.n for _, a in by_part])
    assert n.sum() == block.n
    # The parts' RMS make the block's (the baseline).
    for key in ("rms_plane", "rms_z"):
        ms = np.array([getattr(a, key) for _, a in by_part]) ** 2
        assert np.sqrt(np.sum(ms * n) / n.sum()) == pytest.approx(getattr(block, key),
                                                                  rel=1e-9)
    north, south = (a for _, a in by_part)
    report = str(tmp_path / "r.html")
    write_report(report, problem, result)
    html = open(report).read()
    section = html[html.index("Per connected part"):]
    assert "part 2 (images P1_S02_NAD, P2_S02_NAD)" in section
    assert f"{south.rms_plane:.2f}" in section and f"{north.rms_plane:.2f}" in section
