"""Measurements of other tools (core/importers.py): pair files linked into
multi-image tracks, and the errors that name the file and line."""

import numpy as np
import pytest
from rpcblock.core.data.importers import link_pairs, pair_of_file, read_multiple_points, read_pairs
from rpcblock.core.errors import MeasurementError


def test_pairs_that_share_a_pixel_become_one_track():
    """A-B and B-C share the B pixel of the first match: one three-image
    track; the other matches stay two-image tracks."""
    ab = np.array([[10.0, 20.0, 110.0, 120.0], [30.0, 40.0, 130.0, 140.0]])
    bc = np.array([[110.0, 120.0, 210.0, 220.0], [150.0, 160.0, 250.0, 260.0]])
    r = link_pairs([("A", "B", ab), ("B", "C", bc)])
    tracks = {}
    for p, i, s, l in zip(r.point_id, r.image_id, r.sample, r.line):
        tracks.setdefault(p, {})[i] = (s, l)
    assert sorted(len(t) for t in tracks.values()) == [2, 2, 3]
    three = next(t for t in tracks.values() if len(t) == 3)
    assert three == {"A": (10.0, 20.0), "B": (110.0, 120.0), "C": (210.0, 220.0)}
    assert list(r.track_lengths) == [0, 0, 2, 1]
    # Ids follow the order of the first match, whatever the graph's labels.
    assert r.point_id[0] == "M0" and tracks["M0"]["A"] == (10.0, 20.0)


def test_a_track_that_lands_twice_in_one_image_is_dropped():
    """A-B links a1-b1, B-C links b1-c1, C-A links c1 to a2 != a1: the
    track holds two pixels of A, which no ground point has."""
    r = link_pairs([("A", "B", np.array([[1.0, 1.0, 5.0, 5.0], [50.0, 50.0, 60.0, 60.0]])),
                    ("B", "C", np.array([[5.0, 5.0, 9.0, 9.0]])),
                    ("C", "A", np.array([[9.0, 9.0, 2.0, 2.0]]))])
    assert set(r.point_id.tolist()) == {"M1"} and len(r.point_id) == 2
    assert "1 track(s) land twice in one image" in r.notes[0]


def test_pair_files_with_header_and_comments(tmp_path):
    path = tmp_path / "left__right.txt"
    path.write_text("x1 y1 x2 y2\n# OTB\n1 2 3 4\n5.5,6.5,7.5,8.5  # trailing\n\n")
    m = read_pairs(str(path))
    assert m.tolist() == [[1, 2, 3, 4], [5.5, 6.5, 7.5, 8.5]]
    assert pair_of_file(str(path)) == ("left", "right")
    assert pair_of_file(str(tmp_path / "whatever.txt"), "a", "b") == ("a", "b")
    with pytest.raises(MeasurementError, match="name it <image1>__<image2>"):
        pair_of_file(str(tmp_path / "matches.txt"))
    bad = tmp_path / "a__b.txt"
    bad.write_text("1 2 3 4\n1 2 x 4\n")
    with pytest.raises(MeasurementError, match="line 2"):
        read_pairs(str(bad))
    short = tmp_path / "c__d.txt"
    short.write_text("1 2 3\n")
    with pytest.raises(MeasurementError, match="holds 3 numbers, 4 expected"):
        read_pairs(str(short))


def test_multiple_points_files(tmp_path):
    (tmp_path / "IMG_1.tif.csv").write_text("Pt.x,Pt.y,Id\n1.5,2.5,7\n3,4,8\n")
    (tmp_path / "IMG_2.tif.csv").write_text("Pt.x,Pt.y,Id\n11,12,7\n")
    r = read_multiple_points([str(tmp_path / "IMG_1.tif.csv"), str(tmp_path / "IMG_2.tif.csv")])
    assert r.image_id.tolist() == ["IMG_1", "IMG_1", "IMG_2"]
    assert r.point_id.tolist() == ["7", "8", "7"] and list(r.track_lengths) == [0, 1, 1]
    (tmp_path / "bad.csv").write_text("x,y,id\n1,2,3\n")
    with pytest.raises(MeasurementError, match="Pt.x, Pt.y and Id"):
        read_multiple_points([str(tmp_path / "bad.csv")])
