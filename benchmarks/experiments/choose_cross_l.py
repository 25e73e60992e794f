"""Choose the Cross parameters l, N of eq. 31 from measured shear-rate distributions (issue 11).

Input: JSON files written by ``benchmarks/validation/shear_rate_distribution.py --json`` (time-weighted γ̇
histograms of the flowing particles per group). Only groups in the thickening interval (α2 > α0 of
their scene) are used: elsewhere eq. 31 has no Cross term.

Pooling: every input file (one figure, e.g. Fig. 7 and Fig. 1) gets weight 1, split equally among its
scenes and, within a scene, equally among its thickening groups; each group's histogram is normalised
first. So a figure with many particles does not outvote the other, and a glyph with few does not vanish.

Rule (docs/physics_decisions.md): 1/l = the pooled median γ̇_50, l rounded to the nearest value of the
1-2-5 series in log scale, N = 1. The script prints, for each (l, N) of ``--grid`` and each group, the percentile rank of 1/l
in the group's distribution and the thickening fraction f = (lγ̇)^N/(1 + (lγ̇)^N) = (η_s − η_s(0))/(κη0 −
η_s(0)) at the group's p10, p50, p90, and the spread f(p90) − f(p10) (how much of the thickening range
the flow's own shear rates sweep; 0 when eq. 31 acts as a constant viscosity).

    python benchmarks/experiments/choose_cross_l.py runs/srd/fig07.json runs/srd/fig01.json \
        [--grid 10,5 1,1 0.5,1 0.3,1 0.15,2 0.1,1] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from benchmarks.validation.shear_rate_distribution import PCTS, percentiles_from_hist


def thickening_groups(res: dict) -> list[dict]:
    out = []
    hist = res["histogram"]["flowing"]
    for g in res["groups"]:
        if g["alpha2"] > g["material"]["alpha0"] and g["material"]["alpha0"] > 0:
            h = np.asarray(hist[g["label"]], dtype=float)
            if h.sum() > 0:
                out.append(dict(g, hist=h))
    return out


def rank_of(h: np.ndarray, edges: np.ndarray, x: float) -> float:
    """Percentile rank (0-100) of x in a log-bin histogram (log-linear inside the bin)."""
    lx = math.log10(x)
    c = np.concatenate([[0.0], np.cumsum(h)]) / h.sum()
    if lx <= edges[0]:
        return 0.0
    if lx >= edges[-1]:
        return 100.0
    k = int(np.searchsorted(edges, lx)) - 1
    frac = (lx - edges[k]) / (edges[k + 1] - edges[k])
    return 100.0 * (c[k] + frac * (c[k + 1] - c[k]))


def round_125(x: float) -> float:
    """The value of the 1-2-5 series (…, 0.1, 0.2, 0.5, 1, 2, 5, …) nearest to x in log scale."""
    e = math.floor(math.log10(x))
    cands = [m * 10.0 ** k for k in (e - 1, e, e + 1) for m in (1, 2, 5)]
    return float(f"{min(cands, key=lambda c: abs(math.log(c / x))):.3g}")


def blend(g, l, N):
    x = (l * g) ** N
    return x / (1.0 + x)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("inputs", nargs="+", help="shear_rate_distribution.py JSON files (one per figure)")
    ap.add_argument("--grid", nargs="+", default=["10,5", "1,1", "0.5,1", "0.3,1", "0.15,2", "0.1,1"])
    ap.add_argument("--json", metavar="PATH")
    args = ap.parse_args(argv)
    grid = [tuple(float(v) for v in s.split(",")) for s in args.grid]
    pooled = None
    edges = None
    groups = []
    per_file = []
    for path in args.inputs:
        res = json.loads(Path(path).read_text())
        edges = np.asarray(res["histogram"]["log10_edges"])
        tg = thickening_groups(res)
        scenes = sorted({g["scene"] for g in tg})
        acc = np.zeros(len(edges) - 1)
        for g in tg:
            n_in_scene = sum(1 for x in tg if x["scene"] == g["scene"])
            w = 1.0 / (len(scenes) * n_in_scene)
            acc += w * g["hist"] / g["hist"].sum()
            groups.append(dict(g, file=path))
        per_file.append({"file": path, "groups": [g["label"] for g in tg],
                         "percentiles": dict(zip([f"p{p}" for p in PCTS], percentiles_from_hist(acc)))})
        pooled = acc if pooled is None else pooled + acc
    pooled_p = dict(zip([f"p{p}" for p in PCTS], percentiles_from_hist(pooled)))
    g50 = pooled_p["p50"]
    l_rule = round_125(1.0 / g50)
    print("thickening-interval groups (alpha2 > alpha0), time-weighted gamma-dot of flowing particles [1/s]:")
    print(f"{'group':<34} " + " ".join(f"{'p' + str(p):>8}" for p in PCTS))
    for g in groups:
        p = g["percentiles"]
        print(f"{g['label']:<34} " + " ".join(f"{p['p' + str(q)]:>8.3g}" for q in PCTS))
    for pf in per_file:
        p = pf["percentiles"]
        print(f"{'pooled ' + Path(pf['file']).stem:<34} " + " ".join(f"{p['p' + str(q)]:>8.3g}" for q in PCTS))
    print(f"{'pooled, each figure weight 1':<34} " + " ".join(f"{pooled_p['p' + str(q)]:>8.3g}" for q in PCTS))
    print(f"\nrule 1/l = pooled median {g50:.3g} 1/s  ->  l = {1 / g50:.3g} s, rounded (1-2-5) l = {l_rule:g} s, N = 1")
    rows = []
    print(f"\n{'group':<34} {'l':>5} {'N':>3} {'rank(1/l)':>9} {'f(p10)':>7} {'f(p50)':>7} {'f(p90)':>7} {'spread':>7}")
    for (l, N) in grid:
        for g in groups + [{"label": "POOLED", "hist": pooled, "percentiles": pooled_p}]:
            p = g["percentiles"]
            r = rank_of(g["hist"], edges, 1.0 / l) if l > 0 else float("nan")
            f10, f50, f90 = (blend(p[k], l, N) for k in ("p10", "p50", "p90"))
            rows.append({"label": g["label"], "l": l, "N": N, "rank_of_inverse_l": r, "f_p10": f10, "f_p50": f50,
                         "f_p90": f90, "spread": f90 - f10})
            print(f"{g['label']:<34} {l:>5g} {N:>3g} {r:>9.1f} {f10:>7.2f} {f50:>7.2f} {f90:>7.2f} {f90 - f10:>7.2f}")
        print()
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"inputs": args.inputs, "per_file": per_file, "pooled": pooled_p,
                                               "l_rule": l_rule, "rows": rows, "command": " ".join(sys.argv)},
                                              indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
