#!/usr/bin/env python3
"""The tables of docs/benchmarks.md, written from the JSON line each bench
script ends with.

  .venv/bin/python bench/table.py --run NAME ...   run the benches of the tables NAME
                                                   (all without NAME), keep their JSON
                                                   lines, rewrite the tables
  .venv/bin/python bench/table.py                  rewrite every table from the kept lines
  .venv/bin/python bench/table.py --check          exit 1 when a table differs from them

A table is a list of bench commands and a function that turns their JSON
lines into Markdown. Its place in the document lies between the lines
``<!-- bench-table NAME -->`` and ``<!-- /bench-table NAME -->``; what is
between them is replaced, nothing else. The JSON lines are kept in
docs/benchmarks.jsonl, one record per command run: the table's name, the
start of the table's run (its last run is the one shown), the command, the commit, the UTC time, the machine's cores and load averages
before and after, and the bench's own line. The sizes are those of the
commands below, small enough that every table runs in a few minutes on the
shared 2-core machine; the generated text says the sizes, the load and that
the figures are those of a shared machine.
"""

import argparse
import json
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOC = os.path.join(ROOT, "docs", "benchmarks.md")
STORE = os.path.join(ROOT, "docs", "benchmarks.jsonl")


def _s(x, digits=2):
    """Seconds as text; "-" when missing."""
    return "-" if x is None else f"{x:.{digits}f} s"


def _n(x):
    return "-" if x is None else f"{x:,}"


def _md(columns, rows):
    """A Markdown table: the header of ``columns``, then one line per row
    (a list of cells)."""
    return (["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
            + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows])


def _results(records, key=None):
    """Every bench's JSON, or every element of its list ``key``."""
    for rec in records:
        yield from (rec["result"][key] if key else [rec["result"]])


def qgis_process_rows(records):
    rows = []
    for rec in records:
        j = rec["result"]
        stages = " / ".join(f"{k} {v:.2f}" for k, v in j.get("qgis_stages_s", {}).items()
                            if k != "algorithm")
        sc = j.get("scipy_least_squares")
        scipy = "not run" if sc is None else (
            f"{'more than ' if sc['seconds_is_lower_bound'] else ''}{sc['seconds']:.2f} s "
            f"({sc['nfev']} evaluations, {sc['max_point_difference_m']} m from the "
            f"algorithm's points; {sc['over_algorithm']} x the algorithm)")
        rows.append([f"`{_args(rec)}`", f"{j['images']}, {_n(j['measurements'])}",
                     _s(j["qgis_process_s"]), _s(j["algorithm_s"]), _s(j["qgis_start_s"]),
                     f"{_s(j['core_s'])} ({j['ratio']:.2f})", stages, scipy,
                     f"{j['rms_plane_qgis_m']:.4f} / {j['rms_z_qgis_m']:.4f} m",
                     f"{j['qgis_process_peak_mb']} MB"])
    return _md(["command", "images, measurements", "`qgis_process`", "algorithm's own",
                "QGIS's start", "core only (ratio)", "stages in QGIS (s)",
                "scipy `least_squares`", "check points plane / height",
                "`qgis_process`'s own peak"], rows)


def scaling_rows(records):
    rows, notes = [], []
    for j in _results(records):
        for r in j.get("runs", [j]):
            s = r["stages"]

            def sec(name, digits=2):
                return _s(s[name]["seconds"], digits) if name in s else "-"

            def with_count(name, field, digits=2):
                return f"{sec(name, digits)} ({s[name][field]})" if name in s else "-"
            pl = s["planar"]
            rows.append([_n(r["images"]), _n(r["measurements"]), sec("ray_tracing"),
                         f"{sec('planar')} ({pl['iterations']}, "
                         f"{pl['iteration_over_evaluation']}x)",
                         f"{sec('l1_one_step_highspy')} / {sec('l1_one_step_structured')}",
                         with_count("l1_refinement", "iterations", 1),
                         with_count("adaptive", "iterations"), sec("adaptive_l1"),
                         sec("write_refined_rpcs"),
                         f"{max(v.get('peak_mb', 0) for v in s.values()):.0f} MB"])
        if j.get("exponents"):
            notes.append("Growth exponents (time ~ measurements^k, fitted over these sizes): "
                         + ", ".join(f"{k.replace('_', ' ')} {v}"
                                     for k, v in j["exponents"].items()) + ".")
    return _md(["images", "measurements", "ray tracing",
                "planar (iterations, iteration / evaluation)",
                "one L1 step: HiGHS / structured", "L1 refinement (programs)",
                "adaptive (iterations)", "adaptive with L1", "writing the refined RPCs",
                "peak memory"], rows) + ([""] + notes if notes else [])


def export_rows(records):
    return _md(["images", "wall", "processor", "refining / writing", "re-fit error max / RMS"],
               [[_n(j["images"]), _s(j["export_s"]), _s(j["export_cpu_s"]),
                 f"{j['refine_s']:.2f} / {j['write_s']:.2f} s",
                 f"{j['max_error_px']:.2e} / {j['rms_error_px']:.2e} px"]
                for j in _results(records)])


def raytrace_rows(records):
    return _md(["points", "rpcblock", "GDAL's RPC transformer", "ratio", "largest difference"],
               [[_n(r["points"]), f"{_n(r['rpcblock_pts_per_s'])} points/s "
                 f"({_s(r['rpcblock_s'], 3)})", f"{_n(r['gdal_pts_per_s'])} points/s "
                 f"({_s(r['gdal_s'], 3)})", r["speed_ratio"], f"{r['max_diff_m']} m"]
                for r in _results(records, "results")])


def cancel_rows(records):
    return _md(["images, measurements", "planar adjustment", "its stop after a request, at most",
                "one L1 program", "its stop after a request, at most"],
               [[f"{j['images']}, {_n(j['measurements'])}", _s(j["planar_s"]),
                 _s(max(j["planar_latency_s"], default=None), 3), _s(j["l1_program_s"]),
                 _s(max(j["l1_program_latency_s"], default=None), 3)]
                for j in _results(records)])


def simulate_rows(records):
    return _md(["preset", "images", "measurements", "generated", "written",
                "RPC fit error, largest"],
               [[r["preset"], r["images"], _n(r["measurements"]), _s(r["generate_s"]),
                 _s(r["write_s"]), f"{r['rpc_fit_max_px']:.1e} px"]
                for r in _results(records, "results")])


def spot_rows(records):
    rows = []
    for j in _results(records):
        rows.append([f"vendor's RPCs ({j['points']:,} tie points, {j['measurements']:,} "
                     f"measurements; reading and intake {_s(j['read_s'])})", "",
                     f"{j['tie_rms_px_before']} px", "", "", "", ""])
        for name in ("bundle", "adaptive"):
            r = j[name]
            rows.append([name, f"{r['converged']}, {r['iterations']}", f"{r['tie_rms_px']} px",
                         r["flagged"], " / ".join(f"{v:.2f}" for v in r["datum_shift_m"]) + " m",
                         f"{r['block_shift_m']:.3f} m", _s(r["seconds"], 1)])
    return _md(["method", "converged, iterations", "tie residual RMS", "measurements flagged",
                "each image moved at the vendor's conversion points", "the pair's mean moved",
                "time"], rows)


def matching_rows(records):
    return _md(["command", "matching", "ratio to SIFT over the images once",
                "ratio to SIFT on the same tiles", "megapixels given to SIFT (tiles)",
                "cells with a point", "error to the truth, RMS of those under 1 px",
                "tracks right to 1 px", "tracks, measurements", "peak memory"],
               [[f"`{_args(rec)}`", _s(j["match_s"], 1), j["ratio_to_opencv"],
                 j["ratio_to_opencv_same_tiles"], f"{j['tile_megapixels']} ({j['tiles']})",
                 f"{j['cells_with_point']:.3f}", f"{j['rms_error_px']} px",
                 f"{100 * j['tracks_right']:.1f} %", f"{j['tracks']}, {j['measurements']}",
                 f"{j['peak_memory_mb']:.0f} MB"]
                for rec, j in ((rec, rec["result"]) for rec in records)])


def large_scene_rows(records):
    return _md(["command", "megapixels", "matching", "peak memory (held before matching)",
                "tracks (cells with a point)", "error to the known shift, RMS / largest",
                "megapixels given to SIFT"],
               [[f"`{_args(rec)}`", f"{j['megapixels']:,}", _s(j["match_s"], 1),
                 f"{j['peak_memory_mb']:.0f} MB ({j['memory_before_matching_mb']:.0f})",
                 f"{j['tracks']} ({j['cells_with_point']:.3f})",
                 f"{j['rms_error_px']} / {j['max_error_px']} px", j["detected_megapixels"]]
                for rec, j in ((rec, rec["result"]) for rec in records)])


#: name -> (bench commands, formatter). Sizes chosen to run in minutes.
TABLES = {
    "qgis_process": ([["qgis_process_scale.py", "--images", "40", "--points", "4900",
                       "--scipy-limit", "120"],
                      ["qgis_process_scale.py", "--images", "40", "--points", "4900",
                       "--scipy-limit", "0", "--bias-auto"]], qgis_process_rows),
    "adjustment_scaling": ([["adjustment_scaling.py", "--sizes", "10:1000", "30:3000",
                             "100:10000", "--compare-lp", "--l1", "--no-bundle"]],
                           scaling_rows),
    "export_refined": ([["export_refined.py", "--images", "100", "--points", "4000"]],
                       export_rows),
    "raytrace": ([["raytrace_throughput.py", "--points", "100000", "1000000"]], raytrace_rows),
    "cancel_latency": ([["cancel_latency.py", "--images", "100", "--points", "10000"]],
                       cancel_rows),
    "simulate_presets": ([["simulate_presets.py"]], simulate_rows),
    "spot_tibesti": ([["spot_tibesti.py"]], spot_rows),
    "matching": ([["matching.py", "--images", "4", "--points", "100"]], matching_rows),
    "matching_large_scene": ([["matching_large_scene.py", "--images", "2", "--points", "300",
                               "--size", "10000"]], large_scene_rows),
}


def _args(rec):
    return " ".join(rec["command"])


def _load():
    return [round(x, 2) for x in os.getloadavg()]


def run(name):
    """Run the table's commands; their records, in order."""
    out = []
    started = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
    commit = subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip()
    for cmd in TABLES[name][0]:
        before = _load()
        t0 = time.time()
        proc = subprocess.run([sys.executable, os.path.join(ROOT, "bench", cmd[0])] + cmd[1:],
                              capture_output=True, text=True, cwd=ROOT)
        if proc.returncode != 0:
            sys.exit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
        lines = proc.stdout.strip().splitlines()
        out.append({"table": name, "run": started, "command": ["bench/" + cmd[0]] + cmd[1:], "commit": commit,
                    "utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime(t0)),
                    "cores": os.cpu_count(), "nice": os.nice(0),
                    "omp_threads": os.environ.get("OMP_NUM_THREADS"), "load_before": before, "load_after": _load(),
                    "wall_s": round(time.time() - t0, 1), "result": json.loads(lines[-1])})
        print(f"{name}: {' '.join(cmd)} in {out[-1]['wall_s']} s", file=sys.stderr)
    return out


def read_store(path=STORE):
    """{table: [records]} of the kept JSON lines, the last run of each table."""
    tables = {}
    if os.path.exists(path):
        with open(path) as f:
            for line in f:
                if line.strip():
                    rec = json.loads(line)
                    tables.setdefault(rec["table"], {}).setdefault(rec["run"], []).append(rec)
    return {k: v[max(v)] for k, v in tables.items()}


def render(name, records):
    """The Markdown of a table: what was run, when, on what load, then the
    table."""
    loads = [r["load_before"][0] for r in records] + [r["load_after"][0] for r in records]
    cmds = "; ".join(f"`{_args(r)}`" for r in records)
    how = ", ".join(x for x in (
        f"nice {records[0]['nice']}" if records[0].get("nice") else "",
        f"OMP_NUM_THREADS={records[0]['omp_threads']}" if records[0].get("omp_threads") else "")
        if x)
    intro = (f"*Generated by `bench/table.py` from {cmds}, run {records[0]['utc']} UTC at "
             f"commit {records[0]['commit']}{' (' + how + ')' if how else ''} on "
             f"{records[0]['cores']} cores shared with other "
             f"jobs (1-minute load average {min(loads):.1f} to {max(loads):.1f}): figures of a "
             f"{'loaded' if max(loads) >= 1.0 else 'nearly idle'} machine, small sizes; "
             "compare rows of one run.*")
    return [intro, ""] + TABLES[name][1](records)


def rewrite(text, name, lines):
    """``text`` with the section of table ``name`` replaced by ``lines``."""
    start, end = f"<!-- bench-table {name} -->", f"<!-- /bench-table {name} -->"
    if start not in text or end not in text:
        raise KeyError(f"{DOC} has no section {start} ... {end}")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return head + start + "\n" + "\n".join(lines) + "\n" + end + tail


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help=f"tables (default all): {', '.join(TABLES)}")
    ap.add_argument("--run", action="store_true", help="run the benches first")
    ap.add_argument("--check", action="store_true",
                    help="only compare the document with the kept lines")
    ap.add_argument("--doc", default=DOC)
    ap.add_argument("--store", default=STORE)
    args = ap.parse_args(argv)
    unknown = set(args.names) - set(TABLES)
    if unknown:
        ap.error(f"no table {', '.join(sorted(unknown))}; tables: {', '.join(TABLES)}")
    names = args.names or list(TABLES)
    if args.run:
        for name in names:
            records = run(name)
            with open(args.store, "a") as f:
                for rec in records:
                    f.write(json.dumps(rec) + "\n")
    stored = read_store(args.store)
    with open(args.doc) as f:
        text = f.read()
    new = text
    for name in names:
        if name not in stored:
            print(f"{name}: no kept run (bench/table.py --run {name})", file=sys.stderr)
            continue
        new = rewrite(new, name, render(name, stored[name]))
    if args.check:
        if new != text:
            print(f"{args.doc}: the tables differ from {args.store}; run bench/table.py",
                  file=sys.stderr)
            return 1
        return 0
    if new != text:
        with open(args.doc, "w") as f:
            f.write(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
