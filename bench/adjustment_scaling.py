#!/usr/bin/env python3
"""Per-stage figures of rpcblock on simulated blocks of growing size, against
the alternatives a user would reach for on the same problems.

Stages: simulation, reading (RPC files and the measurements table written by
the simulator), ray tracing, planar adjustment, one L1 step and the L1
refinement (optional), bundle adjustment (all three views: a well-converging
block), writing refined RPCs. For each: wall time, iterations, peak memory
(resident set, MB). Baselines: ``scipy.optimize.least_squares`` (method trf,
sparse Jacobian) for the planar adjustment, and ``scipy.optimize.linprog``
(HiGHS) with the textbook split-variable formulation (x = x+ - x-, v = v+ - v-)
for one L1 step; the ratios are printed. ``--sizes`` runs several sizes in
fresh processes and fits the growth exponent of time against measurements.

Usage:
  .venv/bin/python bench/adjustment_scaling.py --images 300 --points 30000
  .venv/bin/python bench/adjustment_scaling.py --sizes 30:3000 100:10000 300:30000
Each run ends with one JSON line.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import replace

import numpy as np


def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class Stages:
    def __init__(self):
        self.rows = {}

    def run(self, name, fn, *args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        self.rows[name] = {"seconds": round(time.perf_counter() - t0, 3),
                           "peak_mb": round(peak_mb(), 1)}
        return out


#: The baseline's trust-region subproblems solved with LSMR to 1e-12 and
#: without SciPy's regularisation: with SciPy's defaults it had not come
#: closer than 2.9 m (median) to the planar solution after 3,000 evaluations
#: (30 images); with these it converges (9 images: 451 evaluations, within
#: 1.2 cm; 30 images: 3,567 evaluations, within 14 cm, 2.8 cm in the median).
BASELINE_OPTIONS = {"tr_options": {"regularize": False, "atol": 1e-12, "btol": 1e-12,
                                   "maxiter": 50_000}}


class _OutOfTime(Exception):
    pass


def planar_baseline(problem, dem, state0, reference=None, tolerance_m=0.05, max_nfev=100_000,
                    time_limit_s=600.0, **options):
    """The planar adjustment as scipy.optimize.least_squares sees it: the same
    residuals, priors and analytic sparse Jacobian, heights re-read from the DEM
    in every evaluation, the same Huber loss (threshold 3 sigma: scipy's
    Huber rho with f_scale 3 on residuals in sigmas, on the image residuals
    only, as in the planar adjustment).

    Stopped after ``time_limit_s`` (then not finished). With ``reference``
    (the planar result), also returns when (seconds, evaluations) every point
    first came within ``tolerance_m`` metres of it (None if never)."""
    import scipy.sparse as sp
    from rpcblock.core.data.block import Role, apply_point_step, linearise
    from rpcblock.core.geometry.geodesy import metres_per_degree
    from scipy.optimize import least_squares

    active = list(problem.bias_model.active)
    k, I, P = len(active), problem.n_images, problem.n_points
    free = problem.role != Role.CONTROL
    ctl = ~free
    sigma = problem.obs_sigma()
    sb = problem.sigmas.bias_vector()[active]

    def state_of(x):
        st = state0.copy()
        st.bias[:, active] = x[:I * k].reshape(I, k)
        d = x[I * k:].reshape(P, 2)
        apply_point_step(st, d[:, 0], d[:, 1])
        h = dem.sample(st.lon[free], st.lat[free])
        st.h[free] = np.where(np.isfinite(h), h, st.h[free])
        return st

    t_start = time.perf_counter()
    reached = {"seconds": None, "nfev": None}
    count = [0]

    last = {"x": None}

    def fun(x):
        if time.perf_counter() - t_start > time_limit_s:
            raise _OutOfTime()
        last["x"] = x
        st = state_of(x)
        count[0] += 1
        if reference is not None and reached["seconds"] is None:
            d = np.hypot((st.lon - reference.lon) * 85_000, (st.lat - reference.lat) * 111_000)
            if float(d.max()) <= tolerance_m:
                reached.update(seconds=time.perf_counter() - t_start, nfev=count[0])
        r = linearise(problem, st, jacobians=False).r / sigma[:, None]
        prior = -st.bias[:, active] / sb
        mx, my = metres_per_degree(st.lat[ctl])
        g = np.c_[(problem.survey[ctl, 0] - st.lon[ctl]) * mx,
                  (problem.survey[ctl, 1] - st.lat[ctl]) * my] / problem.sigmas.gcp_plane
        return np.r_[r.ravel(), prior.ravel(), g.ravel()]

    def jac(x):
        st = state_of(x)
        lin = linearise(problem, st)
        _, gx, gy = dem.sample_with_gradient(st.lon, st.lat)
        mx, my = metres_per_degree(st.lat)
        ge = np.where(free, np.nan_to_num(gx / mx), 0.0)
        gn = np.where(free, np.nan_to_num(gy / my), 0.0)
        p = problem.obs_point
        B = lin.B[:, :, :2] + lin.B[:, :, 2:3] * np.stack([ge[p], gn[p]], axis=1)[:, None, :]
        M = problem.n_obs
        rows, cols, vals = [], [], []
        for a in range(2):
            rr = 2 * np.arange(M) + a
            for c, ai in enumerate(active):
                rows.append(rr)
                cols.append(problem.obs_image * k + c)
                vals.append(-lin.A[:, a, ai] / sigma)
            for d in range(2):
                rows.append(rr)
                cols.append(I * k + p * 2 + d)
                vals.append(-B[:, a, d] / sigma)
        r0 = 2 * M
        rows.append(r0 + np.arange(I * k))
        cols.append(np.arange(I * k))
        vals.append(-np.tile(1 / sb, I))
        r0 += I * k
        ci = np.nonzero(ctl)[0]
        for d in range(2):
            rows.append(r0 + 2 * np.arange(ci.size) + d)
            cols.append(I * k + ci * 2 + d)
            vals.append(-np.ones(ci.size) / problem.sigmas.gcp_plane)
        n_rows = r0 + 2 * ci.size
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(n_rows, I * k + 2 * P))

    n_image_rows = 2 * problem.n_obs

    def huber_on_images(z):
        """SciPy's Huber rho(z) (z: squared residuals over f_scale^2) on the
        image residuals only: the priors and GCP coordinates stay quadratic,
        as in the planar adjustment."""
        rho = np.empty((3, z.size))
        rho[0], rho[1], rho[2] = z, 1.0, 0.0
        zi = z[:n_image_rows]
        big = zi > 1.0
        s = np.sqrt(zi[big])
        idx = np.nonzero(big)[0]
        rho[0, idx] = 2.0 * s - 1.0
        rho[1, idx] = 1.0 / s
        rho[2, idx] = -0.5 / (s * zi[big])
        return rho

    x0 = np.zeros(I * k + 2 * P)
    kwargs = dict(method="trf", x_scale="jac", max_nfev=max_nfev, xtol=1e-10, ftol=1e-10,
                  loss=huber_on_images, f_scale=3.0, **BASELINE_OPTIONS)
    kwargs.update(options)
    try:
        res = least_squares(fun, x0, jac=jac, **kwargs)
    except _OutOfTime:
        return state_of(last["x"]), count[0], False, reached
    return state_of(res.x), res.nfev, res.status > 0, reached


def l1_split_baseline(G, b, bound):
    """One L1 step as the textbook LP: x = x+ - x-, v = v+ - v-, linprog (HiGHS)."""
    import scipy.sparse as sp
    from scipy.optimize import linprog

    R, Z = G.shape
    eye = sp.identity(R, format="csc")
    A = sp.hstack([G, -G, eye, -eye], format="csc")
    c = np.r_[np.zeros(2 * Z), np.ones(2 * R)]
    bounds = [(0, bound)] * (2 * Z) + [(0, None)] * (2 * R)
    res = linprog(c, A_eq=A, b_eq=b, bounds=bounds, method="highs")
    return res.fun, res.status


def one_size(args):
    from rpcblock.core.adjust.bundle import IllConditionedError, bundle_adjustment
    from rpcblock.core.adjust.ipm import PointColumns
    from rpcblock.core.adjust.kernel import IterationSettings
    from rpcblock.core.adjust.l1 import L1_ITERATION, L1Settings, _Frame, _program, l1_refinement
    from rpcblock.core.adjust.lp import LpSolver, solve_l1
    from rpcblock.core.adjust.planar import PlanarSettings, planar_adjustment
    from rpcblock.core.adjust.start import initial_state
    from rpcblock.core.data.block import to_pixel_params
    from rpcblock.core.data.measurements import Measurements
    from rpcblock.core.geometry.rpcformats import read_rpc
    from rpcblock.core.products.accuracy import check_accuracy
    from rpcblock.core.products.export import export_refined
    from rpcblock.core.simulate.block import generate, large_block
    from rpcblock.core.simulate.output import write_block
    from rpcblock.core.simulate.scenario import make_scenario

    S = Stages()
    block = S.run("simulate", generate, large_block(args.images, args.points))
    folder = tempfile.mkdtemp(prefix="rpcblock-bench-")
    S.run("write_block", write_block, block, folder)

    def read_back():
        models = {}
        for name in sorted(os.listdir(os.path.join(folder, "images"))):
            m = read_rpc(os.path.join(folder, "images", name))
            models[m.image_id] = m
        data = np.genfromtxt(os.path.join(folder, "measurements.csv"), delimiter=",",
                             names=True, dtype=None, encoding="utf-8")
        return models, Measurements.from_rows(data["point_id"], data["image_id"], data["sample"],
                                              data["line"])
    models, meas = S.run("reading", read_back)
    sc = make_scenario(block, 8, "srtm_like")
    prob, dem = sc.problem, sc.dem
    M = prob.n_obs
    state0, _ = S.run("ray_tracing", initial_state, prob, dem)
    planar = S.run("planar", planar_adjustment, prob, dem,
                   PlanarSettings(IterationSettings(precision=False)), state0)
    S.rows["planar"]["iterations"] = planar.iterations
    S.rows["planar"]["per_iteration_s"] = round(planar.timings["per_iteration_s"], 3)
    # The floor set by the model: one vectorised evaluation of all residuals
    # and Jacobians.
    from rpcblock.core.data.block import linearise
    t0 = time.perf_counter()
    linearise(prob, planar.state)
    dem.sample_with_gradient(planar.state.lon, planar.state.lat)
    t_eval = time.perf_counter() - t0
    S.rows["planar"]["evaluation_s"] = round(t_eval, 3)
    S.rows["planar"]["iteration_over_evaluation"] = round(
        planar.timings["per_iteration_s"] / t_eval, 2)
    acc = check_accuracy(prob, planar.state)
    # One L1 step.
    active = list(prob.bias_model.active)
    frame = _Frame(planar.state.lon, planar.state.lat)
    G, b = _program(prob, dem, planar.state, frame, 1, prob.obs_sigma(), active)
    bound = 2.0
    points = PointColumns(prob.n_images * len(active), prob.n_points, 3, len(active))
    lo, hi = np.full(G.shape[1], -bound), np.full(G.shape[1], bound)
    lp = S.run("l1_one_step", solve_l1, G, b, lo, hi, points=points)
    S.rows["l1_one_step"].update({"rows": int(G.shape[0]), "columns": int(G.shape[1]),
                                  "objective": round(lp.objective, 3), "solver": lp.solver})
    if args.compare_lp:
        # The same program through each solver (HiGHS on its dual, the
        # structured interior point method).
        for solver in (LpSolver.HIGHSPY, LpSolver.STRUCTURED):
            name = solver.value
            other = S.run(f"l1_one_step_{name}", solve_l1, G, b, lo, hi, prefer=solver,
                          points=points)
            S.rows[f"l1_one_step_{name}"]["objective"] = round(other.objective, 3)
    result = {"images": len(block.images), "points": int(prob.n_points), "measurements": M,
              "stages": S.rows, "planar_rms_plane_m": acc.rms_plane}
    if args.l1:
        l1 = S.run("l1_refinement", l1_refinement, prob, dem, planar.state,
                   L1Settings(iteration=replace(L1_ITERATION, precision=False)))
        S.rows["l1_refinement"].update({
            "iterations": l1.iterations, "solver": l1.timings.get("solver"),
            "lp_s": round(l1.timings.get("lp_s", 0.0), 2),
            "polish_s": round(l1.timings.get("polish_s", 0.0), 2),
            "rms_plane_m": round(check_accuracy(prob, l1.state).rms_plane, 3)})
    if not args.no_adaptive:
        from rpcblock.core.adjust.adaptive import AdaptiveSettings, Robust, adaptive_adjustment
        for name, robust in (("adaptive", Robust.HUBER), ("adaptive_l1", Robust.L1)):
            if robust is Robust.L1 and not args.l1:
                continue
            ad = S.run(name, adaptive_adjustment, prob, dem,
                       AdaptiveSettings(IterationSettings(precision=False), robust=robust),
                       state0)
            S.rows[name].update({
                "iterations": ad.iterations, "sigma_px": round(ad.sigma_px, 4),
                "sigma_dem_m": round(ad.sigma_dem, 3),
                "robust_s": round(ad.timings.get("robust_s", 0.0), 2),
                "rms_plane_m": round(check_accuracy(prob, ad.state).rms_plane, 3),
                "rms_height_m": round(check_accuracy(prob, ad.state).rms_z, 3)})
    try:
        if not args.no_bundle:
            bundle = S.run("bundle", bundle_adjustment, prob, dem, state=state0)
            S.rows["bundle"]["iterations"] = bundle.iterations
    except IllConditionedError as exc:
        S.rows["bundle"] = {"refused": str(exc)[:80]}
    params = to_pixel_params(prob, planar.state.bias)
    sources = {i: os.path.join(folder, "images", i + ".vrt") for i in prob.image_ids}
    S.run("write_refined_rpcs", export_refined, dict(zip(prob.image_ids, prob.rpcs)),
          dict(zip(prob.image_ids, params)), tempfile.mkdtemp(prefix="rpcblock-rpc-"), sources)
    if args.baselines:
        t0 = time.perf_counter()
        base_state, nfev, base_converged, reached = planar_baseline(
            prob, dem, state0, reference=planar.state, tolerance_m=0.05)
        t_base = time.perf_counter() - t0
        d = np.hypot((base_state.lon - planar.state.lon) * 85_000,
                     (base_state.lat - planar.state.lat) * 111_000)
        # The ratio: the baseline's time to its own convergence (xtol, ftol
        # 1e-10) over the planar adjustment's; a lower bound when it did not
        # finish in 10 minutes. Also when every point first came within 5 cm
        # of the planar solution.
        t_same = reached["seconds"]
        result["baseline_least_squares"] = {
            "seconds": round(t_base, 2), "nfev": int(nfev), "finished": bool(base_converged),
            "max_point_difference_m": round(float(d.max()), 4),
            "median_point_difference_m": round(float(np.median(d)), 4),
            "within_5cm_s": None if t_same is None else round(t_same, 2),
            "within_5cm_nfev": reached["nfev"],
            "ratio": round(t_base / S.rows["planar"]["seconds"], 1),
            "ratio_is_lower_bound": not base_converged}
    if args.baselines and not args.skip_linprog:
        t0 = time.perf_counter()
        obj, status = l1_split_baseline(G, b, bound)
        t_lp = time.perf_counter() - t0
        result["baseline_linprog_split"] = {
            "seconds": round(t_lp, 2), "status": int(status),
            "objective": round(float(obj), 3) if obj is not None else None,
            "ratio": round(t_lp / S.rows["l1_one_step"]["seconds"], 1)}
    return result


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=100)
    ap.add_argument("--points", type=int, default=10_000)
    ap.add_argument("--l1", action="store_true", help="also run the whole L1 refinement")
    ap.add_argument("--baselines", action="store_true", help="also run the scipy baselines")
    ap.add_argument("--skip-linprog", action="store_true",
                    help="with --baselines, only the least_squares one")
    ap.add_argument("--compare-lp", action="store_true",
                    help="also solve the one L1 step with each solver (HiGHS, structured)")
    ap.add_argument("--no-bundle", action="store_true", help="skip the bundle adjustment")
    ap.add_argument("--no-adaptive", action="store_true",
                    help="skip the adaptive adjustment (with --l1 also its L1 variant)")
    ap.add_argument("--sizes", nargs="+", help="IMAGES:POINTS pairs, each in a fresh process")
    args = ap.parse_args(argv)
    if args.sizes:
        rows = []
        for pair in args.sizes:
            n, p = pair.split(":")
            cmd = [sys.executable, __file__, "--images", n, "--points", p]
            cmd += ["--baselines"] if args.baselines else []
            cmd += ["--skip-linprog"] if args.skip_linprog else []
            cmd += ["--l1"] if args.l1 else []
            cmd += ["--compare-lp"] if args.compare_lp else []
            cmd += ["--no-bundle"] if args.no_bundle else []
            cmd += ["--no-adaptive"] if args.no_adaptive else []
            run = subprocess.run(cmd, capture_output=True, text=True)
            if run.returncode != 0:
                print(f"{n} images, {p} points: failed: {run.stderr.strip().splitlines()[-1]}")
                continue
            rows.append(json.loads(run.stdout.strip().splitlines()[-1]))
        if not rows:
            print(json.dumps({"benchmark": "adjustment_scaling", "runs": []}))
            return
        m = np.array([r["measurements"] for r in rows], float)
        fits = {}
        for stage in ("ray_tracing", "planar", "l1_one_step", "l1_one_step_highspy",
                      "l1_refinement"):
            if not all(stage in r["stages"] for r in rows):
                continue
            t = np.array([r["stages"][stage]["seconds"] for r in rows])
            if len(rows) > 1:
                fits[stage] = round(float(np.polyfit(np.log(m), np.log(t), 1)[0]), 2)
        for r in rows:
            s = r["stages"]
            print(f"{r['images']:>5} images {r['points']:>7} points {r['measurements']:>8} meas: "
                  f"ray tracing {s['ray_tracing']['seconds']:.2f} s, planar "
                  f"{s['planar']['seconds']:.2f} s ({s['planar']['iterations']} it, "
                  f"{s['planar']['iteration_over_evaluation']}x evaluation), L1 step "
                  f"{s['l1_one_step']['seconds']:.2f} s ({s['l1_one_step']['solver']})"
                  + (f", L1 refinement {s['l1_refinement']['seconds']:.1f} s "
                     f"({s['l1_refinement']['iterations']} programs)" if "l1_refinement" in s else "")
                  + (f", one step HiGHS {s['l1_one_step_highspy']['seconds']:.2f} s / structured "
                     f"{s['l1_one_step_structured']['seconds']:.2f} s"
                     if "l1_one_step_highspy" in s else "")
                  + f", peak {s['write_refined_rpcs']['peak_mb']:.0f} MB")
            for key, label in (("baseline_least_squares", "scipy least_squares (planar)"),
                               ("baseline_linprog_split", "split-variable linprog (one L1 step)")):
                if key in r:
                    print(f"      {label}: {r[key]['seconds']:.2f} s, ratio {r[key]['ratio']}x, "
                          + ", ".join(f"{k} {v}" for k, v in r[key].items()
                                      if k not in ("seconds", "ratio")))
        print("growth exponents (time ~ measurements^k):", fits)
        print(json.dumps({"benchmark": "adjustment_scaling", "runs": rows, "exponents": fits}))
        return
    result = one_size(args)
    print(json.dumps({"benchmark": "adjustment_scaling", **result}))


if __name__ == "__main__":
    main()
