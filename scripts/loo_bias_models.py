"""Leave-one-out of the GCPs of family draws: the default's bias model
choice (Auto) against each fixed bias model on the same GCPs.

For each draw, each GCP in turn is made a check point; the adaptive method
runs with Auto (the bias model chosen from the remaining GCPs, as
``core/adjust/bias_choice.py`` does) and with each fixed model (shift,
shift + drift, affine), and the left-out GCP's error to its surveyed
coordinates is kept. Prints per draw and model the RMS of those errors in
plane and in height (metres, east/north/up), and ends with one JSON line.
This is issue 32's check "a single image with 4 GCPs: leave-one-out error
no worse than the best fixed bias model on the same GCPs".

    .venv/bin/python scripts/loo_bias_models.py train-047 train-075 test-198 ...
    .venv/bin/python scripts/loo_bias_models.py --one-image-gcps 4 --split test --draws 160-399
"""

import argparse
import json
from dataclasses import replace

import numpy as np

from rpcblock.core.adjust.adaptive import AdaptiveSettings, adaptive_adjustment
from rpcblock.core.adjust.start import initial_state
from rpcblock.core.data.block import BiasModel, Role
from rpcblock.core.geometry.geodesy import metres_per_degree
from rpcblock.core.simulate.family import draw, scenario


def loo(name):
    """{model label: (RMS plane, RMS height)} of the left-out GCPs of draw
    ``name`` ("train-047"), metres."""
    split, k = name.split("-")
    sc = scenario(draw(split, int(k)))
    prob = sc.problem
    errs = {}
    for i in np.nonzero(prob.role == Role.CONTROL)[0]:
        role = prob.role.copy()
        role[i] = Role.CHECK
        p = replace(prob, role=role)
        start, _ = initial_state(p, sc.dem)
        runs = {"auto": (p, AdaptiveSettings())}
        for m in BiasModel:
            runs[m.name.lower()] = (replace(p, bias_model=m),
                                    AdaptiveSettings(choose_bias_model=False))
        mx, my = metres_per_degree(sc.truth[i, 1])
        for label, (pp, settings) in runs.items():
            s = adaptive_adjustment(pp, sc.dem, settings, state=start).state
            errs.setdefault(label, []).append(((s.lon[i] - sc.truth[i, 0]) * mx,
                                               (s.lat[i] - sc.truth[i, 1]) * my,
                                               s.h[i] - sc.truth[i, 2]))
    out = {}
    for label, e in errs.items():
        e = np.array(e)
        out[label] = (float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1)))),
                      float(np.sqrt(np.mean(e[:, 2] ** 2))))
    return out


def one_image_draws(split, first, last, n_gcp):
    """Names of the one-image draws of ``split`` in [first, last] with
    ``n_gcp`` GCPs."""
    return [d.name for d in (draw(split, k) for k in range(first, last + 1))
            if d.geometry == "one image" and d.n_gcp == n_gcp]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("draws", nargs="*", help='draw names, e.g. "train-047"')
    ap.add_argument("--one-image-gcps", type=int,
                    help="take the one-image draws with this many GCPs from --split/--draws")
    ap.add_argument("--split", default="test")
    ap.add_argument("--draws", dest="span", default="160-399", help="FIRST-LAST indices")
    args = ap.parse_args(argv)
    names = list(args.draws)
    if args.one_image_gcps is not None:
        first, last = (int(v) for v in args.span.split("-"))
        names += one_image_draws(args.split, first, last, args.one_image_gcps)
    if not names:
        ap.error("no draw given")
    rows = []
    for name in names:
        res = loo(name)
        best = min(v[0] for k, v in res.items() if k != "auto")
        print(name, "  ".join(f"{k} {v[0]:.3f}/{v[1]:.3f}" for k, v in res.items()),
              f" auto / best fixed (plane) {res['auto'][0] / best:.2f}", flush=True)
        rows.append({"draw": name, **{k: list(v) for k, v in res.items()}})
    print(json.dumps({"loo_bias_models": rows}))


if __name__ == "__main__":
    main()
