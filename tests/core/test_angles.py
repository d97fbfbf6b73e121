"""Intersection angles against a per-point loop over the measurement pairs,
and their cancellation."""

import numpy as np
import pytest
from rpcblock.core.errors import CancelledError
from rpcblock.core.geometry.angles import intersection_angles, lines_of_sight
from rpcblock.core.simulate.block import th1_like


@pytest.fixture(scope="module")
def block(simulated):
    return simulated(th1_like(), with_dems=False)


def _loop_reference(models, point_id, image_id, sample, line):
    """Mean angle (degrees) and count per image pair, one point at a time."""
    total, count = {}, {}
    for p in sorted(set(point_id.tolist())):
        rows = [k for k in np.nonzero(point_id == p)[0] if image_id[k] in models]
        los = {k: lines_of_sight(models[image_id[k]], sample[k:k + 1], line[k:k + 1])[0]
               for k in rows}
        for i, a in enumerate(rows):
            for b in rows[i + 1:]:
                if image_id[a] == image_id[b]:
                    continue
                ang = np.degrees(np.arccos(min(1.0, abs(float(np.dot(los[a], los[b]))))))
                key = tuple(sorted((image_id[a], image_id[b])))
                total[key] = total.get(key, 0.0) + ang
                count[key] = count.get(key, 0) + 1
    return {k: (total[k] / count[k], count[k]) for k in total}


def test_angles_equal_a_loop_over_the_points(block):
    """Every pair's mean angle and common-point count, with a point measured
    twice in one image and a measurement of an image without RPCs (both
    take no part)."""
    m = block.measurements
    pid = np.r_[m.point_id, m.point_id[:1], ["X1"]]
    iid = np.r_[m.image_id, m.image_id[:1], ["no_model"]]
    s = np.r_[m.sample, m.sample[:1] + 0.3, [10.0]]
    l = np.r_[m.line, m.line[:1], [10.0]]
    table = intersection_angles(block.rpcs, pid, iid, s, l)
    ref = _loop_reference(block.rpcs, pid, iid, s, l)
    got = {(a, b): (ang, n) for a, b, ang, n in table.pairs()}
    assert set(got) == set(ref) and len(got) > 10
    for key, (ang, n) in ref.items():
        assert got[key][1] == n, key
        assert got[key][0] == pytest.approx(ang, abs=1e-9), key
    # Same pass, adjacent scenes: near-parallel; across the cameras: degrees.
    assert min(a for a, _ in got.values()) < 0.05 and max(a for a, _ in got.values()) > 10


def test_angles_are_cancelled_at_the_next_poll(block):
    m = block.measurements
    calls = []

    def progress(fraction):
        calls.append(fraction)
        return len(calls) >= 2
    with pytest.raises(CancelledError):
        intersection_angles(block.rpcs, m.point_id, m.image_id, m.sample, m.line,
                            progress=progress)
    assert len(calls) == 2
