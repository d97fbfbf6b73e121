"""A self-contained HTML report of an adjustment (plots embedded as PNG).

Sections: block summary, intersection angles (the seed paper's Table 1),
check-point accuracy (Tables 2 and 4), residual vectors of the check points
over the block (Figures 3-6), box plots of the check-point errors (Figure 7),
image parameters and residuals, convergence history, flagged blunders and
warnings. Rendered with matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import base64
import datetime
import html
import io
import os
from typing import List, Optional

import numpy as np

from ..adjust.kernel import FLAG_K
from ..data.block import PARAM_NAMES, Problem, Role, to_pixel_params
from ..geometry.angles import AngleTable
from ..geometry.geodesy import metres_per_degree
from .accuracy import NOT_LOCATED, accuracy_by_part, check_accuracy, per_image_rms

CSS = """
body{font-family:'DejaVu Sans',Arial,sans-serif;margin:2em auto;max-width:1100px;color:#222;
line-height:1.4}
h1{font-size:1.6em;border-bottom:3px solid #2b6cb0;padding-bottom:.2em}
h2{font-size:1.2em;color:#2b6cb0;margin-top:1.8em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:.6em 0;font-size:.88em}
th,td{border:1px solid #ccc;padding:.25em .55em;text-align:right}
th{background:#edf2f7} td.l,th.l{text-align:left}
.warn{background:#fff5e6;border-left:4px solid #dd8800;padding:.4em .8em;margin:.3em 0}
.ok{background:#e9f7ef;border-left:4px solid #2f855a;padding:.4em .8em;margin:.3em 0}
.kv td{text-align:left} .small{color:#666;font-size:.85em}
img{max-width:100%;border:1px solid #eee;margin:.4em 0}
.grid{display:flex;flex-wrap:wrap;gap:1em} .grid>div{flex:1 1 480px}
"""


class _Figures:
    """Figures drawn by matplotlib's Agg canvas without pyplot: no global
    figure registry and no backend switch inside a QGIS process (pyplot
    picks a Qt backend there, and its figures outlived the run)."""

    @staticmethod
    def subplots(*args, figsize=None, **kwargs):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        fig = Figure(figsize=figsize)
        FigureCanvasAgg(fig)
        return fig, fig.subplots(*args, **kwargs)


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return "<img alt='plot' src='data:image/png;base64," + \
        base64.b64encode(buf.getvalue()).decode("ascii") + "'>"


def _fmt(v, digits=2):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{v:.{digits}f}"


def _table(header, rows, left=1):
    h = "".join(f"<th class='{'l' if i < left else ''}'>{html.escape(str(c))}</th>"
                for i, c in enumerate(header))
    body = "".join("<tr>" + "".join(f"<td class='{'l' if i < left else ''}'>{c}</td>"
                                    for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _estimates(result):
    """Report rows of the variance components and the DEM correction."""
    rows = ()
    if result.sigma_px is not None:
        rows += (("Tie-point measurement sigma, estimated (px)", _fmt(result.sigma_px, 3)),)
    if result.sigma_dem is not None:
        rows += (("DEM height sigma, estimated (m)", _fmt(result.sigma_dem, 2)),)
    if result.sigmas is not None:
        rows += (("Linear bias terms sigma, estimated (px at the image edge)",
                  _fmt(result.sigmas.bias_linear, 3)),)
    c = result.dem_correction
    if c is not None:
        names = ("offset (m)", "tilt east (m/km)", "tilt north (m/km)")
        for k, name in enumerate(names):
            if np.isfinite(c.estimate[k]):
                rows += ((f"DEM correction {name}: estimate ± sigma, applied",
                          f"{c.estimate[k]:.2f} ± {c.sigma[k]:.2f}, {c.applied[k]:.2f}"),)
        rows += (("GCP height minus corrected DEM, RMS (m)", f"{c.residual_rms:.2f} "
                  f"({c.n_gcp} GCPs)"),)
        rows += tuple(("DEM correction, not estimated", note) for note in c.notes)
    return rows


def write_report(path: str, problem: Problem, result, angles: Optional[AngleTable] = None,
                 title: str = "Block adjustment report", dem_name: str = "",
                 exaggeration: Optional[float] = None, notes: Optional[List[str]] = None,
                 data=(), accuracy=None) -> str:
    """Write the HTML report to ``path`` (atomically) and return the path.

    ``data`` holds the intake's :class:`intake.Anomaly` records, listed in
    the report's "Data" section; ``accuracy`` the check-point accuracy to
    report (a :class:`accuracy.CheckAccuracy`, its not located points
    listed; by default every check point of ``problem`` is scored)."""
    plt = _Figures()

    state = result.state
    acc = accuracy if accuracy is not None else check_accuracy(problem, state)
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
             f"</title><style>{CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    n_ctl = int((problem.role == Role.CONTROL).sum())
    n_ref = int(problem.is_reference().sum())
    n_chk = int((problem.role == Role.CHECK).sum())
    n_tie = int((problem.role == Role.TIE).sum())
    parts.append("<table class='kv'>" + "".join(
        f"<tr><th class='l'>{k}</th><td>{html.escape(str(v))}</td></tr>" for k, v in (
            ("Method", result.method),
            ("Bias model", result.bias_choice.reason if result.bias_choice is not None
             else problem.bias_model.name.lower().replace("_", " + ")),
            ("Images", problem.n_images), ("Measurements", problem.n_obs),
            ("GCPs / check points / tie points", f"{n_ctl} / {n_chk} / {n_tie}"
             + (f" ({n_ref} of the GCPs reference: from a reference image and the DEM)"
                if n_ref else "")),
            ("DEM", dem_name or "–"), ("Converged", "yes" if result.converged else "NO"),
            ("Stopped because", result.reason),
            ("Iterations", f"{result.iterations} (every stage; the convergence plot shows "
                           f"{len(result.history)} steps)"),
            ("Sigma naught", _fmt(result.sigma0, 3)),
            ("DEM offset applied (m)", _fmt(float(state.dem_bias[0]), 2)))
            + _estimates(result) + (
            ("Written", datetime.datetime.now().strftime("%Y-%m-%d %H:%M")),)) + "</table>")
    # Warnings first: they are what a user must not miss.
    warnings = list(result.warnings) + list(notes or [])
    if not result.converged:
        warnings.insert(0, "The adjustment did not converge: " + result.reason)
    unresolved, named = result.unresolved(), result.named()
    if named.any():
        warnings.append(f"{int(named.sum())} measurement(s) flagged as possible "
                        "blunders (see below).")
    if unresolved.any():
        warnings.append(f"{int(unresolved.sum())} measurement(s) left out unresolved: their tie "
                        "points had no redundancy left to tell which one is wrong (see below).")
    if angles is not None and angles.pairs():
        small = [p for p in angles.pairs() if p[2] < 5.0]
        if small and len(small) == len(angles.pairs()):
            warnings.append("Weak convergence geometry: every image pair intersects under less "
                            "than 5 degrees; heights come from the DEM.")
    parts.append("<h2>Warnings</h2>" + ("".join(f"<div class='warn'>{html.escape(w)}</div>"
                                                for w in warnings) or
                                        "<div class='ok'>None.</div>"))
    parts.append("<h2>Data</h2>" + (_table(
        ["case", "action", "count", "first ids"],
        [[html.escape(a.case), html.escape(a.action), str(a.count),
          html.escape(", ".join(a.first))] for a in data], left=4) if data else
        "<div class='ok'>No anomaly: every row, point and image was used as given.</div>"))
    # Accuracy.
    parts.append("<h2>Check-point accuracy (UTM metres)</h2>")
    if acc.n:
        parts.append(_table(["", "X", "Y", "plane", "height"], [
            ["RMS", _fmt(acc.rms_x), _fmt(acc.rms_y), _fmt(acc.rms_plane), _fmt(acc.rms_z)],
            ["max", _fmt(acc.max_x), _fmt(acc.max_y), _fmt(acc.max_plane), _fmt(acc.max_z)]]))
        parts.append(f"<p class='small'>{acc.n} check points, EPSG:{acc.epsg}; differences are "
                     "adjusted minus surveyed coordinates.</p>")
        parts.append("<div class='grid'><div>" + _vectors(plt, problem, state, acc, exaggeration)
                     + "</div><div>" + _boxes(plt, acc) + "</div></div>")
        parts.append("<h3>Per check point</h3>" + _table(
            ["point", "dX (m)", "dY (m)", "plane (m)", "dheight (m)"],
            [[html.escape(str(p)), _fmt(float(x)), _fmt(float(y)), _fmt(float(np.hypot(x, y))),
              _fmt(float(z))] for p, x, y, z in zip(acc.point_ids.tolist(), acc.dx, acc.dy,
                                                     acc.dh)]
            + [[html.escape(str(p)), NOT_LOCATED, "–", "–", "–"] for p in acc.not_located]))
    elif acc.not_located:
        parts.append(f"<p>No check point could be located ({len(acc.not_located)} not "
                     "located): nothing to score.</p>")
    else:
        parts.append("<p>No check points were given.</p>")
    by_part = accuracy_by_part(problem, state, np.isin(problem.point_ids, acc.not_located))
    if by_part:
        parts.append("<h3>Per connected part of the block</h3>" + _table(
            ["part", "GCPs", "check points", "RMS X", "RMS Y", "RMS plane", "RMS height"],
            [[html.escape(p.label()), str(p.n_control), str(a.n), _fmt(a.rms_x), _fmt(a.rms_y),
              _fmt(a.rms_plane), _fmt(a.rms_z)] for p, a in by_part]))
        parts.append("<p class='small'>The parts share no point: each is adjusted on its own, "
                     "and a part without GCPs is held by the bias priors only.</p>")
    if acc.n and acc.not_located:
        parts.append(f"<p class='small'>{len(acc.not_located)} check point(s) not located "
                     "(no DEM height and no ray intersection) are listed, not scored.</p>")
    # Angles.
    if angles is not None and angles.image_ids:
        parts.append("<h2>Intersection angles (degrees)</h2>")
        ids = angles.image_ids
        rows = []
        for i, a in enumerate(ids):
            cells = [html.escape(a)]
            for j in range(len(ids)):
                if j <= i:
                    cells.append("")
                elif angles.counts[i, j]:
                    v = angles.angles[i, j]
                    cells.append(f"{v:.3f}" if v >= 0.1 else f"{v:.4f}")
                else:
                    cells.append("–")
            rows.append(cells)
        parts.append(_table(["image"] + [html.escape(i) for i in ids], rows))
    # Images.
    parts.append("<h2>Image parameters and residuals</h2>")
    params = to_pixel_params(problem, state.bias)
    rms, n = per_image_rms(problem, result.residuals, ~result.flagged)
    rows = []
    for j, iid in enumerate(problem.image_ids):
        rows.append([html.escape(iid)] + [f"{params[j, k]:.4g}" for k in range(6)]
                    + [_fmt(float(rms[j]), 3), str(int(n[j]))])
    parts.append(_table(["image"] + list(PARAM_NAMES) + ["RMS (px)", "measurements"], rows))
    parts.append("<p class='small'>RMS over the measurements not flagged as blunders.</p>")
    parts.append("<p class='small'>Sample correction e0 + e1·sample + e2·line, line correction "
                 "f0 + f1·sample + f2·line (pixels, centre of the first pixel = 0).</p>")
    # Convergence.
    parts.append("<h2>Convergence</h2>" + _history(plt, result.history))
    # Blunders.
    parts.append("<h2>Flagged measurements</h2>")
    idx = np.nonzero(result.flagged)[0]
    if idx.size:
        rows = []
        for i in idx[np.argsort(-result.std_residual[idx])][:200]:
            p = problem.obs_point[i]
            rows.append([html.escape(str(problem.point_ids[p])),
                         html.escape(problem.image_ids[problem.obs_image[i]]),
                         str(int(problem.obs_row[i])), _fmt(float(result.residuals[i, 0])),
                         _fmt(float(result.residuals[i, 1])),
                         _fmt(float(result.std_residual[i]), 1),
                         "unresolved" if unresolved[i] else "possible blunder"])
        parts.append(_table(["point", "image", "row", "v sample (px)", "v line (px)",
                             "standardised", "status"], rows, left=2))
    else:
        parts.append("<div class='ok'>No measurement has a standardised residual above "
                     f"{FLAG_K:g}.</div>")
    parts.append("</body></html>")
    tmp = path + ".part"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write("".join(parts))
    os.replace(tmp, path)
    return path


def arrow_exaggeration(span_m: float, max_error_m: float) -> float:
    """The factor that draws the longest check-point error (metres) about
    8 % as long as the block's span (metres), on a 1-2-5 scale, at least 1:
    the same in the report and in the style QGIS applies."""
    raw = max(1.0, 0.08 * span_m / max(float(max_error_m), 1e-6))
    k = 10 ** np.floor(np.log10(raw))
    return float(max(m * k for m in (1, 2, 5) if m * k <= raw))


def block_arrow_exaggeration(lon, lat, dx, dy) -> float:
    """:func:`arrow_exaggeration` of a block: its span from the points
    (degrees, on a local plane at their mean latitude) and its largest
    check-point plane error (dx, dy in metres)."""
    mx, my = metres_per_degree(float(np.mean(lat)))
    span = max(float(np.ptp(lon)) * mx, float(np.ptp(lat)) * my, 1.0)
    plane = np.hypot(dx, dy)
    return arrow_exaggeration(span, float(plane.max()) if plane.size else 0.0)


def _vectors(plt, problem, state, acc, exaggeration):
    # The scored check points, in the order of acc's differences.
    index = {p: k for k, p in enumerate(problem.point_ids.tolist())}
    chk = np.array([index[p] for p in acc.point_ids.tolist()], dtype=int)
    ref = problem.is_reference()
    ctl = np.nonzero((problem.role == Role.CONTROL) & ~ref)[0]
    lon0, lat0 = float(np.mean(state.lon)), float(np.mean(state.lat))
    mx, my = metres_per_degree(lat0)
    x = (state.lon - lon0) * mx / 1000.0
    y = (state.lat - lat0) * my / 1000.0
    if not exaggeration:
        exaggeration = block_arrow_exaggeration(state.lon, state.lat, acc.dx, acc.dy)
    fig, ax = plt.subplots(figsize=(6.2, 5.2))
    ax.scatter(x[problem.role == Role.TIE], y[problem.role == Role.TIE], s=6, c="#999",
               label="tie points")
    ax.scatter(x[ctl], y[ctl], marker="^", s=60, c="#c53030", label="GCPs")
    if ref.any():
        ax.scatter(x[ref], y[ref], marker="v", s=30, c="#dd6b20", label="reference GCPs")
    ax.quiver(x[chk], y[chk], acc.dx, acc.dy, angles="xy", scale_units="xy",
              scale=1000.0 / exaggeration, color="#2b6cb0", width=0.004, label="plane error")
    ax.scatter(x[chk], y[chk], s=14, c="#2b6cb0")
    ax.set_xlabel("east (km)")
    ax.set_ylabel("north (km)")
    ax.set_aspect("equal")
    ax.set_title(f"Check-point plane errors (vectors x{exaggeration:g}: "
                 f"{1000.0 / exaggeration:g} m per km)")
    # The legend under the plot: inside it would cover points.
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=8)
    ax.grid(alpha=0.3)
    return _png(fig)


def _boxes(plt, acc):
    fig, ax = plt.subplots(figsize=(4.8, 5.2))
    ax.boxplot([acc.dx, acc.dy, acc.dh])
    # Names set on the axis: boxplot's own keyword was renamed in matplotlib
    # 3.9 (labels -> tick_labels), and the old one is deprecated there.
    ax.set_xticks([1, 2, 3], ["X", "Y", "height"])
    ax.axhline(0, color="#888", lw=0.8)
    ax.set_ylabel("adjusted minus surveyed (m)")
    ax.set_title("Check-point errors")
    ax.grid(alpha=0.3, axis="y")
    return _png(fig)


def _history(plt, history):
    if not history:
        return "<p>No iteration.</p>"
    fig, ax = plt.subplots(figsize=(7, 3.2))
    it = np.arange(1, len(history) + 1)
    for key, label in (("max_point_step_m", "largest point step (m)"),
                       ("max_dh_m", "largest height change (m)"),
                       ("max_bias_step_px", "largest bias step (px)"),
                       ("rms_px", "residual RMS (px)")):
        vals = [h.get(key) for h in history]
        if any(v is not None for v in vals):
            ax.semilogy(it, [max(v, 1e-9) if v is not None else np.nan for v in vals],
                        marker="o", ms=3, label=label)
    stages = [h.get("stage", "") for h in history]
    if "polish" in stages:
        k = stages.index("polish")
        ax.axvline(k + 0.5, color="#888", ls="--", lw=0.8)
        ax.text(k + 0.6, ax.get_ylim()[1], "planar polish", va="top", fontsize=8, color="#555")
    ax.set_xlabel("iteration")
    from matplotlib.ticker import MaxNLocator
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    # The legend beside the plot: inside it hid a curve.
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    ax.set_title("Convergence")
    return _png(fig)
