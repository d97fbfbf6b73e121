"""Check-point accuracy of the four geoposition methods on the simulator's
presets in nadir-only (N), nadir + forward (N + F: every point in stereo),
mixed (a stereo pair beside adjacent nadir scenes: ``stereo_beside_nadir``)
and three-view (N + F + B) blocks, with SRTM-like and ASTER-like DEMs.

Prints one row per block: check-point RMS plane / height (metres) of no
adjustment (ray-traced start, zero bias), METHOD 0 planar, 1 planar + L1,
2 bundle, 3 adaptive; the adaptive method's estimated sigma_DEM next to the
DEM's true RMS error at the tie and check points after the DEM correction it
applied; and ends with one JSON line.

    .venv/bin/python scripts/methods_table.py [--quick] [--seeds N] [--views N+F ...]
        [--presets ZY-3-like ...]

``--seeds N`` repeats every block with N seeds (the preset's and the next
ones: new errors, points and noise) and prints the mean RMS over them.

    .venv/bin/python scripts/methods_table.py --family train|test [--draws N] [--start K]
        [--markdown FILE]

runs the draws of the simulated family (``core/simulate/family.py``) instead
of the presets, every method with the a-priori sigmas a user starts from
(the dialog's defaults, nothing taken from the truth), and ends with a
summary: the share of draws where the default (adaptive) is within 5 % of
the best explicit method (planar, planar + L1, bundle) in plane and in
height, each taken on its own, the worst ratios, and the same by geometry
class and by DEM class. Tune on ``train``; report ``test``.
"""

import argparse
import json
import sys
import time
from dataclasses import replace

import numpy as np

VIEWS = {"N": ("NAD",), "N+F": ("NAD", "FWD"), "mixed": None, "N+F+B": ("NAD", "FWD", "BWD")}
GCPS = {"TH-1-like": 8, "ZY-3-like": 4}


def run_methods(block, n_gcp, dem_name, scenario=None, explicit_auto=False):
    """Accuracy of each method on one block: dict name -> (plane, height) in
    metres, or None where the method refuses the block. ``scenario`` (a
    family draw's) replaces the preset block's. With ``explicit_auto`` each
    explicit method runs with the bias model the default chose as well (as
    rpcblock:geoposition runs it with BIAS_MODEL Auto), and keeps the better
    of the two runs per coordinate."""
    from rpcblock.core.adjust.adaptive import adaptive_adjustment
    from rpcblock.core.adjust.bundle import IllConditionedError, bundle_adjustment
    from rpcblock.core.adjust.l1 import L1_ITERATION, L1Settings, l1_refinement
    from rpcblock.core.adjust.planar import planar_adjustment
    from rpcblock.core.adjust.start import initial_state
    from rpcblock.core.geometry.dem import CorrectedDem
    from rpcblock.core.products.accuracy import check_accuracy
    from rpcblock.core.simulate.scenario import make_scenario

    sc = make_scenario(block, n_gcp, dem_name) if scenario is None else scenario
    prob, dem = sc.problem, sc.dem
    out = {}
    start, _ = initial_state(prob, dem)
    acc = check_accuracy(prob, start)
    out["none"] = (acc.rms_plane, acc.rms_z)

    def explicit(problem):
        """The explicit methods' states on ``problem`` (None where the
        bundle refuses it)."""
        p = planar_adjustment(problem, dem, state=start)
        states = {"planar": p.state, "planar+L1": l1_refinement(
            problem, dem, p.state,
            L1Settings(iteration=replace(L1_ITERATION, precision=False))).state}
        try:
            states["bundle"] = bundle_adjustment(problem, dem, state=start).state
        except IllConditionedError:
            states["bundle"] = None
        return states
    for name, st in explicit(prob).items():
        acc = None if st is None else check_accuracy(prob, st)
        out[name] = None if acc is None else (acc.rms_plane, acc.rms_z)
    r = adaptive_adjustment(prob, dem, state=start)
    acc = check_accuracy(prob, r.state)
    out["adaptive"] = (acc.rms_plane, acc.rms_z)
    if explicit_auto and r.bias_choice is not None and r.bias_choice.model != prob.bias_model:
        for name, st in explicit(replace(prob, bias_model=r.bias_choice.model)).items():
            if st is not None:
                acc = check_accuracy(prob, st)
                old = out[name] or (np.inf, np.inf)
                out[name] = (min(old[0], acc.rms_plane), min(old[1], acc.rms_z))
    # The DEM's true error at the tie and check points, after the correction
    # the adaptive method applied (what its DEM observations carry).
    free = prob.role != 0
    err = dem.sample(sc.truth[free, 0], sc.truth[free, 1]) - sc.truth[free, 2]
    c = r.dem_correction
    if c is not None:
        err = err + CorrectedDem(dem, c.lon0, c.lat0, c.applied).correction(
            sc.truth[free, 0], sc.truth[free, 1])
    out["sigma_dem"] = (r.sigma_dem, float(np.sqrt(np.nanmean(err ** 2))))
    out["sigma_px"] = (r.sigma_px, None if block is None else block.spec.image_sigma_tp)
    return out


def _mean(runs):
    """Mean of each figure over the seeds (None where a method refused any)."""
    out = {}
    for key in runs[0]:
        vals = [r[key] for r in runs]
        if any(v is None for v in vals):
            out[key] = None
        else:
            out[key] = tuple(float(np.mean([v[i] for v in vals])) for i in range(2))
    return out


EXPLICIT = ("planar", "planar+L1", "bundle")
#: Within this factor of the best explicit method counts as "as good".
WITHIN = 1.05


def ratios(res):
    """The default's plane and height RMS over the best explicit method's
    (each coordinate's best on its own)."""
    best = [min(res[n][i] for n in EXPLICIT if res[n] is not None) for i in range(2)]
    return tuple(res["adaptive"][i] / max(best[i], 1e-9) for i in range(2))


def _summary(label, rows):
    ok = [r for r in rows if r["ratio"] is not None]
    if not ok:
        return {"class": label, "draws": 0}
    both = sum(1 for r in ok if r["ratio"][0] <= WITHIN and r["ratio"][1] <= WITHIN)
    return {"class": label, "draws": len(ok), "within_5pct": both / len(ok),
            "worst_plane": max(r["ratio"][0] for r in ok),
            "worst_height": max(r["ratio"][1] for r in ok)}


def family_markdown(split, start, n, rows, summary, explicit_auto=False):
    """The family's summary and the draws the default misses, as Markdown
    (for docs/results.md)."""
    out = [f"Draws {split}-{start:03d} .. {split}-{start + n - 1:03d}, "
           f"`scripts/methods_table.py --family {split} --draws {n} --start {start}"
           f"{' --explicit-auto' if explicit_auto else ''}`: "
           "the share of draws where the default (adaptive) is within 5 % of the best explicit "
           "method (planar, planar + L1, bundle; each coordinate's best on its own) in plane "
           "and in height, and the worst ratios.", "",
           "| class | draws | within 5 % | worst plane | worst height |", "|---|---|---|---|---|"]
    for s_ in summary:
        if s_["draws"]:
            out.append(f"| {s_['class']} | {s_['draws']} | {100 * s_['within_5pct']:.0f} % | "
                       f"{s_['worst_plane']:.2f} | {s_['worst_height']:.2f} |")
    miss = [r for r in rows if r["ratio"] is not None
            and (r["ratio"][0] > WITHIN or r["ratio"][1] > WITHIN)]
    if miss:
        out += ["", "Draws the default misses (check-point RMS plane / height, metres):", "",
                "| draw | block | default | best explicit plane | best explicit height | ratio |",
                "|---|---|---|---|---|---|"]
        for r in miss:
            bp = min((r[m][0], m) for m in EXPLICIT if r[m] is not None)
            bh = min((r[m][1], m) for m in EXPLICIT if r[m] is not None)
            out.append(f"| {r['draw']} | {r['describe']} | {r['adaptive'][0]:.2f} / "
                       f"{r['adaptive'][1]:.2f} | {bp[0]:.2f} ({bp[1]}) | {bh[0]:.2f} ({bh[1]}) | "
                       f"{r['ratio'][0]:.2f} / {r['ratio'][1]:.2f} |")
    failed = [r for r in rows if r["error"]]
    for r in failed:
        out.append(f"\nFailed: {r['draw']} ({r['describe']}): {r['error']}")
    return "\n".join(out) + "\n"


def run_family(split, n, start, markdown=None, explicit_auto=False):
    """Every method on draws ``start`` .. ``start + n - 1`` of the family;
    ``markdown`` (a path) also gets the summary as Markdown."""
    from rpcblock.core.simulate.family import DEM_CLASSES, GEOMETRIES, draw, scenario
    names = ("none", "planar", "planar+L1", "bundle", "adaptive")
    print(f"{'draw':<11}" + "".join(f"{n:>14}" for n in names) + f"{'ratio p/h':>13}  block")
    rows = []
    t0 = time.perf_counter()
    for k in range(start, start + n):
        d = draw(split, k)
        try:
            res = run_methods(None, d.n_gcp, None, scenario(d), explicit_auto)
            ratio = ratios(res)
            error = None
        except Exception as exc:  # a failed draw is reported, not hidden
            res, ratio, error = None, None, f"{type(exc).__name__}: {exc}"
        if res is None:
            cells = f"  failed: {error}"
        else:
            cells = "".join(f"{'refuses':>14}" if res[m] is None else
                            f"{res[m][0]:>7.2f}/{res[m][1]:<6.2f}" for m in names)
            cells += f"{ratio[0]:>6.2f}/{ratio[1]:<6.2f}"
        print(f"{d.name:<11}{cells}  {d.describe()}")
        sys.stdout.flush()
        rows.append({"draw": d.name, "geometry": d.geometry, "dem": d.dem_class,
                     "describe": d.describe(), "ratio": ratio, "error": error,
                     **({m: res[m] for m in names + ("sigma_dem", "sigma_px")} if res else {})})
    summary = [_summary("all", rows)]
    summary += [_summary(g, [r for r in rows if r["geometry"] == g]) for g in GEOMETRIES]
    summary += [_summary(c, [r for r in rows if r["dem"] == c]) for c in DEM_CLASSES]
    print(f"\n{'class':<12}{'draws':>6}{'within 5 %':>12}{'worst plane':>13}{'worst height':>14}")
    for s_ in summary:
        if s_["draws"]:
            print(f"{s_['class']:<12}{s_['draws']:>6}{100 * s_['within_5pct']:>11.0f}%"
                  f"{s_['worst_plane']:>13.2f}{s_['worst_height']:>14.2f}")
    failed = [r["draw"] for r in rows if r["error"]]
    if failed:
        print(f"failed draws: {', '.join(failed)}")
    if markdown:
        with open(markdown, "w", encoding="utf-8") as f:
            f.write(family_markdown(split, start, n, rows, summary, explicit_auto))
    print(json.dumps({"family": split, "rows": rows, "summary": summary,
                      "seconds": round(time.perf_counter() - t0, 1)}))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="SRTM-like DEM only")
    ap.add_argument("--seeds", type=int, default=1, help="seeds per block (mean RMS)")
    ap.add_argument("--views", nargs="+", default=list(VIEWS), choices=list(VIEWS))
    ap.add_argument("--presets", nargs="+", default=list(GCPS), choices=list(GCPS))
    ap.add_argument("--family", choices=("train", "test"),
                    help="run the simulated family's draws instead of the presets")
    ap.add_argument("--draws", type=int, default=40, help="draws of the family")
    ap.add_argument("--start", type=int, default=0, help="first draw of the family")
    ap.add_argument("--explicit-auto", action="store_true",
                    help="family: the explicit methods also with the bias model the default "
                         "chose, the better of the two kept")
    ap.add_argument("--markdown", help="also write the table (or the family's summary) to this "
                                       "Markdown file")
    args = ap.parse_args(argv)
    if args.family:
        return run_family(args.family, args.draws, args.start, args.markdown,
                          args.explicit_auto)
    from rpcblock.core.simulate.block import PRESETS, generate, stereo_beside_nadir, subset

    def views(full, name):
        return stereo_beside_nadir(full) if VIEWS[name] is None else \
            subset(full, cameras=VIEWS[name])

    rows = []
    names = ("none", "planar", "planar+L1", "bundle", "adaptive")
    print(f"{'block':<22}{'DEM':<12}" + "".join(f"{n:>16}" for n in names)
          + f"{'sigma_DEM est/true':>22}")
    t0 = time.perf_counter()
    for name in args.presets:
        spec = PRESETS[name]()
        spec = replace(spec, dems=tuple(d for d in spec.dems if d.name != "fine"))
        fulls = [generate(replace(spec, seed=spec.seed + k)) for k in range(args.seeds)]
        for view in args.views:
            for dem_name in (("srtm_like",) if args.quick else ("srtm_like", "aster_like")):
                runs = [run_methods(views(full, view), GCPS[spec.name], dem_name)
                        for full in fulls]
                res = _mean(runs)
                cells = "".join(f"{'refuses':>16}" if res[n] is None else
                                f"{res[n][0]:>8.2f}/{res[n][1]:<7.2f}" for n in names)
                print(f"{spec.name + ' ' + view:<22}{dem_name:<12}{cells}"
                      f"{res['sigma_dem'][0]:>12.2f}/{res['sigma_dem'][1]:<8.2f}")
                sys.stdout.flush()
                rows.append({"block": spec.name, "views": view, "dem": dem_name,
                             "seeds": args.seeds,
                             **{n: res[n] for n in names}, "sigma_dem": res["sigma_dem"],
                             "sigma_px": res["sigma_px"]})
    if args.markdown:
        with open(args.markdown, "w", encoding="utf-8") as f:
            f.write(presets_markdown(rows, args))
    print(json.dumps({"rows": rows, "seconds": round(time.perf_counter() - t0, 1)}))


def presets_markdown(rows, args):
    """The presets table as Markdown (for docs/results.md): check-point RMS
    plane / height (metres) per block and method, the default in bold."""
    names = ("none", "planar", "planar+L1", "bundle", "adaptive")
    cmd = "scripts/methods_table.py" + (f" --seeds {args.seeds}" if args.seeds > 1 else "")
    out = [f"`{cmd}`; check-point RMS plane / height (metres)"
           + (f", mean over {args.seeds} seeds" if args.seeds > 1 else ", preset seeds") + ":", "",
           "| block | DEM | none | 0 planar | 1 planar + L1 | 2 bundle | 3 adaptive (default) | "
           "sigma_DEM est. / true |", "|---|---|---|---|---|---|---|---|"]
    last = None
    for r in rows:
        block = f"{r['block']} {r['views']}"
        cells = ["refuses" if r[n] is None else f"{r[n][0]:.2f} / {r[n][1]:.2f}" for n in names]
        cells[-1] = f"**{cells[-1]}**"
        dem = {"srtm_like": "SRTM-like", "aster_like": "ASTER-like"}.get(r["dem"], r["dem"])
        out.append(f"| {block if block != last else ''} | {dem} | " + " | ".join(cells)
                   + f" | {r['sigma_dem'][0]:.2f} / {r['sigma_dem'][1]:.2f} |")
        last = block
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    main()
