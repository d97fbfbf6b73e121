"""The rules of blunder removal (core/blunders.py) on a scripted adjustment:
the standardised residuals of every exclusion state are written out, so each
round's choice, the three-ray settlement, the two-image rule, the round
limit and the note can be checked exactly (the presets' end-to-end runs are
in test_blunders)."""

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from rpcblock.core.adjust.blunders import remove_blunders
from rpcblock.core.data.block import Role

# Measurements (index: point, role)
#   0-3  point 0, tie, four rays, 3 is a blunder that spreads a little
#   4-5  point 1, tie, two rays, 4 is a blunder that shows on 5 too
#   6-8  point 2, tie, three rays, 7 is the blunder but 6 shows it most
#        while 7 is in (a bundle's along-track error seen on a good ray)
#   9-10 point 3, GCP, clean
#  11-13 point 4, tie, three rays, as point 2 (12 the blunder)
OBS_POINT = np.array([0, 0, 0, 0, 1, 1, 2, 2, 2, 3, 3, 4, 4, 4])
ROLE = np.array([Role.TIE, Role.TIE, Role.TIE, Role.CONTROL, Role.TIE])


@dataclass(frozen=True)
class Result:
    std_residual: np.ndarray
    warnings: tuple = ()
    flagged: np.ndarray = None
    ambiguous: np.ndarray = None


def scripted(exclude):
    """Standardised residuals of an adjustment without the measurements in
    ``exclude`` (excluded ones get a large value: the rules must ignore it)."""
    inn = ~exclude
    z = np.full(OBS_POINT.size, 0.5)
    if inn[3]:
        z[3] = 12.0
        z[[0, 1, 2]] = 2.0
    if inn[4]:
        z[4], z[5] = 10.0, 7.0
    for a, b, c in ((6, 7, 8), (11, 12, 13)):
        if inn[b]:
            z[b] = 8.0
            z[a] = 9.0 if inn[a] else 0.5
            z[c] = 5.0 if not inn[a] else 3.0
        elif inn[a]:
            z[c] = 4.0                   # at the threshold: still a good pair
    z[exclude] = 99.0
    return Result(std_residual=z)


def _problem():
    return SimpleNamespace(n_obs=OBS_POINT.size, obs_point=OBS_POINT, n_points=5, role=ROLE)


def test_each_rule_on_a_scripted_adjustment():
    seen = []

    def adjust(exclude):
        seen.append(exclude.copy())
        return scripted(exclude)
    r = remove_blunders(_problem(), adjust, threshold=4.0)
    # Round 1 removes the worst suspect of each point (3, 4 and, wrongly,
    # 6); round 2 removes 7; the three-ray rule then finds that only the
    # pair (6, 8) fits and gives 6 back; point 1, left with one ray of two,
    # is removed whole and marked ambiguous; the GCP is untouched.
    n = OBS_POINT.size
    assert seen[1].tolist() == [i in (3, 4, 6, 11) for i in range(n)]
    assert seen[2].tolist() == [i in (3, 4, 6, 7, 11, 12) for i in range(n)]
    assert np.nonzero(r.flagged)[0].tolist() == [3, 4, 5, 7, 12]
    assert np.nonzero(r.ambiguous)[0].tolist() == [4, 5]
    assert seen[-1].tolist() == r.flagged.tolist()          # the result is of the final state
    assert r.warnings[-1] == (
        "Blunder removal: 5 measurement(s) removed in 2 round(s) and the block adjusted again "
        "without them; 1 two-image tie point(s) removed whole (which measurement was wrong "
        "cannot be told).")


def test_a_clean_block_is_adjusted_once_and_left_alone():
    calls = []

    def adjust(exclude):
        calls.append(exclude.copy())
        return Result(std_residual=np.full(OBS_POINT.size, 1.0), warnings=("kept",))
    r = remove_blunders(_problem(), adjust, threshold=4.0)
    assert len(calls) == 1 and not r.flagged.any() and not r.ambiguous.any()
    assert r.warnings == ("kept", "Blunder removal: 0 measurement(s) removed in 0 round(s) and "
                          "the block adjusted again without them.")


def test_the_round_limit_leaves_the_remaining_suspects_flagged():
    """One round only: 3, 4 and 6 are removed (and 5 with 4, the two-image
    rule); 7 and 8 (which shows 7's error once 6 is out) are still suspects
    and are flagged without being removed; the three-ray rule has nothing
    to do (point 2 keeps two rays)."""
    calls = []

    def adjust(exclude):
        calls.append(exclude.copy())
        return scripted(exclude)
    r = remove_blunders(_problem(), adjust, threshold=4.0, max_rounds=1)
    assert np.nonzero(r.flagged)[0].tolist() == [3, 4, 5, 6, 7, 8, 11, 12, 13]
    assert "removed in 1 round(s)" in r.warnings[-1]
    assert np.nonzero(calls[-1])[0].tolist() == [3, 4, 5, 6, 11]
    # No round at all: the first adjustment's suspects are flagged.
    r = remove_blunders(_problem(), scripted, threshold=4.0, max_rounds=0)
    assert np.nonzero(r.flagged)[0].tolist() == [3, 4, 5, 6, 7, 11, 12]
    assert "removed in 0 round(s)" in r.warnings[-1]


def test_the_default_round_limit_is_ten():
    """A chain: each measurement of one tie point is a suspect only once the
    ones before it are removed; ten rounds remove ten, the eleventh stays a
    flagged suspect."""
    problem = SimpleNamespace(n_obs=14, obs_point=np.zeros(14, int), n_points=1,
                              role=np.array([Role.TIE]))

    def chain(exclude):
        z = np.full(14, 0.5)
        first = int(np.argmin(exclude))          # the first one still in
        z[first] = 10.0
        return Result(std_residual=np.where(exclude, 99.0, z))
    r = remove_blunders(problem, chain, threshold=4.0)
    assert np.nonzero(r.flagged)[0].tolist() == list(range(11))
    assert "10 measurement(s) removed in 10 round(s)" in r.warnings[-1]


def test_the_threshold_is_the_one_given():
    """At 9.5 only the 12 and 10 sigma residuals are suspects; at 10 only
    the 12 (a residual at the threshold is no suspect)."""
    r = remove_blunders(_problem(), scripted, threshold=9.5)
    assert np.nonzero(r.flagged)[0].tolist() == [3, 4, 5]
    r = remove_blunders(_problem(), scripted, threshold=10.0)
    assert np.nonzero(r.flagged)[0].tolist() == [3]


def test_removed_measurements_are_no_suspects_again():
    """At a threshold of 0.75 (the clean residuals are 0.5): two rounds
    remove 3, 4, 6, 11 then 7, 12, and a removed measurement is not looked
    at again. No pair of points 2 and 4 fits within 0.75 (8 and 13 are at
    4), so they and point 1 end with one ray and are removed whole."""
    r = remove_blunders(_problem(), scripted, threshold=0.75)
    assert np.nonzero(r.flagged)[0].tolist() == [3, 4, 5, 6, 7, 8, 11, 12, 13]
    assert r.warnings[-1] == (
        "Blunder removal: 9 measurement(s) removed in 2 round(s) and the block adjusted again "
        "without them; 3 two-image tie point(s) removed whole (which measurement was wrong "
        "cannot be told).")
