"""The benchmark tables of docs/benchmarks.md are those bench/table.py writes
from the kept JSON lines of the benches (docs/benchmarks.jsonl), and its
rewriting touches only the marked sections."""

import importlib.util
import json
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def table():
    spec = importlib.util.spec_from_file_location("bench_table",
                                                  os.path.join(ROOT, "bench", "table.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_page_holds_the_tables_of_the_kept_runs(table):
    assert table.main(["--check"]) == 0
    stored = table.read_store()
    with open(table.DOC) as f:
        text = f.read()
    for name in table.TABLES:
        assert f"<!-- bench-table {name} -->" in text, name
        assert name in stored, f"no kept run of {name}: bench/table.py --run {name}"
        for rec in stored[name]:
            assert f"`{' '.join(rec['command'])}`" in text


def test_rewriting_replaces_the_marked_section_only(table, tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("# Title\n\nprose\n\n<!-- bench-table raytrace -->\nold typed row\n"
                   "<!-- /bench-table raytrace -->\n\nmore prose\n")
    rec = {"table": "raytrace", "run": "2026-01-01 10:00:00", "command": ["bench/raytrace_throughput.py", "--points", "10"],
           "commit": "abc1234", "utc": "2026-01-01 10:00", "cores": 2,
           "load_before": [3.5, 2.0, 1.0], "load_after": [4.25, 2.0, 1.0], "wall_s": 1.0,
           "result": {"benchmark": "raytrace_throughput", "results": [
               {"points": 10, "images": 1, "rpcblock_s": 0.5, "gdal_s": 0.25,
                "rpcblock_pts_per_s": 20, "gdal_pts_per_s": 40, "speed_ratio": 0.5,
                "ok_fraction": 1.0, "max_diff_m": 0.0001}]}}
    store = tmp_path / "runs.jsonl"
    store.write_text(json.dumps(rec) + "\n")
    args = ["--doc", str(doc), "--store", str(store), "raytrace"]
    assert table.main(args + ["--check"]) == 1
    assert table.main(args) == 0
    text = doc.read_text()
    assert text.startswith("# Title\n\nprose\n\n<!-- bench-table raytrace -->\n")
    assert text.endswith("<!-- /bench-table raytrace -->\n\nmore prose\n")
    assert "old typed row" not in text
    assert "| 10 | 20 points/s (0.500 s) | 40 points/s (0.250 s) | 0.5 | 0.0001 m |" in text
    assert "load average 3.5 to 4.2" in text and "loaded machine" in text
    assert "`bench/raytrace_throughput.py --points 10`" in text and "abc1234" in text
    assert table.main(args + ["--check"]) == 0
    with pytest.raises(KeyError, match="cancel_latency"):
        table.rewrite(text, "cancel_latency", ["x"])
