"""Does a datagen sweep's "thickening" interval thicken? (eq. 31, physics.md A5; issue 11)

Eq. 31 blends η_s from η_max (γ̇ = 0) to κ(α2) η0 (γ̇ → ∞) in the interval α2 > α0, so it thickens
only where η_max < κ(α2) η0, κ(α2) = max(1 − α2, δ_κ)^(−n). κ grows with α2, so a parameter set
thickens over the whole interval iff η_max < κ(α0) η0, and otherwise thins for α2 ∈ (α0, α*) with
κ(α*) η0 = η_max.

For each family of a sweep file the script reads the ranges of ``eta0``, ``eta_max``, ``alpha0`` (and
``kappa_n`` if swept; otherwise n = 1.2) as datagen samples them — uniform, or log-uniform with
``log: true`` — draws ``--samples`` parameter sets (scrambled Sobol, seed 0), and reports

* the fraction of parameter sets whose thickening interval thins somewhere (η_max > κ(α0) η0);
* the fraction of the thickening interval that thins, averaged over sets with α2 uniform in (α0, 1]
  (the sweep draws α2 of each body uniformly in [0, 1]);
* the worst corner: max over the box of η_max − κ(α0) η0.

``--propose key=lo:hi[:log] ...`` evaluates a replacement box in the same way.

    python benchmarks/experiments/sweep_thickening_check.py configs/datagen/alpha_sweep_2d.yaml \
        [--propose eta0=4:8:log alpha0=0.5:0.7 eta_max=4:9] [--samples 65536] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import torch
import yaml

from torchsph.rheology import concentration_scaling

KEYS = ("eta0", "eta_max", "alpha0", "kappa_n")
DELTA_KAPPA = 0.05


def _range(spec, default):
    if spec is None:
        return (default, default, False)
    if isinstance(spec, dict) and "low" in spec:
        return (float(spec["low"]), float(spec["high"]), bool(spec.get("log", False)))
    if isinstance(spec, dict) and "value" in spec:
        v = float(spec["value"])
        return (v, v, False)
    if isinstance(spec, dict) and "values" in spec:
        vals = [float(x) for x in spec["values"]]
        return (min(vals), max(vals), False)
    return (float(spec), float(spec), False)


def evaluate(box: dict, samples: int = 65536, seed: int = 0) -> dict:
    """Thinning statistics of eq. 31 over a parameter box {key: (lo, hi, log)}."""
    eng = torch.quasirandom.SobolEngine(len(KEYS) + 1, scramble=True, seed=seed)
    u = eng.draw(samples, dtype=torch.float64)
    vals = {}
    for n, k in enumerate(KEYS):
        lo, hi, lg = box[k]
        if lg and lo > 0:
            vals[k] = torch.exp(math.log(lo) + u[:, n] * (math.log(hi) - math.log(lo)))
        else:
            vals[k] = lo + u[:, n] * (hi - lo)
    e0, em, a0, kn = vals["eta0"], vals["eta_max"], vals["alpha0"], vals["kappa_n"]
    k0 = concentration_scaling(a0, kn, DELTA_KAPPA)
    thins_somewhere = em > k0 * e0
    # α* with κ(α*) η0 = η_max (clamped to the interval); thinning part (α0, α*) of (α0, 1]
    a_star = torch.clamp(1.0 - (e0 / em).clamp_max(1.0) ** (1.0 / kn), max=1.0 - DELTA_KAPPA)
    frac = torch.where(thins_somewhere, (a_star - a0).clamp_min(0.0) / (1.0 - a0), torch.zeros_like(a0))
    # worst corner: η_max high, η0 low, α0 low (κ(α0) smallest), n low
    lo = {k: box[k][0] for k in KEYS}
    hi = {k: box[k][1] for k in KEYS}
    k_worst = float(concentration_scaling(torch.tensor(lo["alpha0"], dtype=torch.float64), lo["kappa_n"], DELTA_KAPPA))
    worst = hi["eta_max"] - k_worst * lo["eta0"]
    return {"box": {k: list(v) for k, v in box.items()},
            "fraction_of_sets_that_thin_somewhere": float(thins_somewhere.double().mean()),
            "mean_fraction_of_interval_thinning": float(frac.mean()),
            "worst_corner_eta_max_minus_kappa_alpha0_eta0": worst,
            "worst_corner": {"eta0": lo["eta0"], "eta_max": hi["eta_max"], "alpha0": lo["alpha0"],
                             "kappa_alpha0_eta0": k_worst * lo["eta0"]},
            "respects_thickening_everywhere": bool(worst < 0), "samples": samples}


def families(path: Path) -> list[tuple[str, dict]]:
    raw = yaml.safe_load(path.read_text())
    out = []
    for fam in raw.get("families", []):
        p = fam.get("params", {}) or {}
        box = {"eta0": _range(p.get("eta0"), 6.0), "eta_max": _range(p.get("eta_max"), 10.0),
               "alpha0": _range(p.get("alpha0"), 0.55), "kappa_n": _range(p.get("kappa_n"), 1.2)}
        out.append((fam.get("name", "?"), box))
    return out


def parse_propose(items: list[str], base: dict) -> dict:
    box = dict(base)
    for it in items:
        k, v = it.split("=", 1)
        parts = v.split(":")
        box[k] = (float(parts[0]), float(parts[1]), len(parts) > 2 and parts[2] == "log")
    return box


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sweep", help="datagen sweep YAML")
    ap.add_argument("--propose", nargs="*", default=[], metavar="KEY=LO:HI[:log]")
    ap.add_argument("--samples", type=int, default=65536)
    ap.add_argument("--json", metavar="PATH")
    args = ap.parse_args(argv)
    res = {"sweep": args.sweep, "families": {}, "command": " ".join(sys.argv)}
    fams = families(Path(args.sweep))

    def show(label, r):
        b = r["box"]
        rng = ", ".join(f"{k} [{v[0]:g}, {v[1]:g}]{' log' if v[2] else ''}" for k, v in b.items())
        print(f"{label}: {rng}")
        print(f"   parameter sets whose thickening interval thins somewhere: {100 * r['fraction_of_sets_that_thin_somewhere']:.1f} %")
        print(f"   mean fraction of the interval alpha2 in (alpha0, 1] that thins: {100 * r['mean_fraction_of_interval_thinning']:.1f} %")
        w = r["worst_corner"]
        print(f"   worst corner eta0 = {w['eta0']:g}, alpha0 = {w['alpha0']:g}: kappa(alpha0)*eta0 = {w['kappa_alpha0_eta0']:.3g} "
              f"vs eta_max = {w['eta_max']:g} -> {'thickens everywhere' if r['respects_thickening_everywhere'] else 'THINS near alpha0'}")

    for name, box in fams:
        r = evaluate(box, args.samples)
        res["families"][name] = r
        show(f"family {name}", r)
    if args.propose and fams:
        r = evaluate(parse_propose(args.propose, fams[0][1]), args.samples)
        res["proposed"] = r
        show("proposed", r)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
