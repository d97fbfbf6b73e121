"""The measurement table read from a CSV file: the reader the plugin uses for
a CSV path (large tables from qgis_process) and the core benchmark shares."""

import pytest
from rpcblock.core.data.measurements import Measurements, read_csv_columns
from rpcblock.core.errors import CancelledError, MeasurementError

FOUR = ("point_id", "image_id", "sample", "line")


def _choose(header):
    return [header.index(n) for n in FOUR]


def _write(tmp_path, text, name="m.csv", encoding="utf-8"):
    path = tmp_path / name
    path.write_bytes(text.encode(encoding))
    return str(path)


def test_columns_in_any_order_with_bom_blank_lines_and_extra_columns(tmp_path):
    path = _write(tmp_path, "score, line ,image_id,point_id,sample\r\n"
                            "0.9,12.5,a,P1,3.25\r\n\r\n"
                            "0.8,7,b,\"P,2\",4\r\n\n", encoding="utf-8-sig")
    pid, iid, smp, lin = read_csv_columns(path, _choose)
    assert pid == ["P1", "P,2"]
    assert iid == ["a", "b"]
    assert smp == ["3.25", "4"]
    assert lin == ["12.5", "7"]


def test_a_short_row_gets_empty_cells_that_the_table_names(tmp_path):
    path = _write(tmp_path, "point_id,image_id,sample,line\nP1,a,1,2\nP2,a,3\n")
    cols = read_csv_columns(path, _choose)
    assert [c[1] for c in cols] == ["P2", "a", "3", ""]
    with pytest.raises(MeasurementError, match=r"row 2 \(point 'P2', image 'a'\): line is empty"):
        Measurements.from_rows(*cols)


def test_bad_cells_are_named_by_row(tmp_path):
    path = _write(tmp_path, "point_id,image_id,sample,line\nP1,a,1,2\nP2,b,x7,2\nP3,c,inf,1\n")
    cols = read_csv_columns(path, _choose)
    with pytest.raises(MeasurementError, match=r"row 2 \(point 'P2', image 'b'\): sample = 'x7' "
                                               "is not a number"):
        Measurements.from_rows(*cols)
    cols[2][1] = "7"
    with pytest.raises(MeasurementError, match=r"row 3 \(point 'P3', image 'c'\): sample is not "
                                               "a finite number"):
        Measurements.from_rows(*cols)
    cols[2][2] = "5"
    m = Measurements.from_rows(*cols)
    assert m.sample.tolist() == [1.0, 7.0, 5.0]


def test_an_empty_file_is_refused_by_name(tmp_path):
    path = _write(tmp_path, "")
    with pytest.raises(MeasurementError, match="m.csv is empty"):
        read_csv_columns(path, _choose)


def test_cancelling_stops_the_reading(tmp_path):
    rows = "".join(f"P{k},a,1,2\n" for k in range(70_000))
    path = _write(tmp_path, "point_id,image_id,sample,line\n" + rows)
    calls = []

    def cancelled():
        calls.append(1)
        return len(calls) > 1             # the second poll, after 65,536 rows

    with pytest.raises(CancelledError):
        read_csv_columns(path, _choose, cancelled)
    assert len(calls) == 2
    assert len(read_csv_columns(path, _choose, lambda: False)[0]) == 70_000
