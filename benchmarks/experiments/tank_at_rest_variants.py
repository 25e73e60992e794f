"""Issue 9 investigation: what makes the 2D tank at rest lively? One change at a time, both solvers.

Every variant is the tank of :mod:`benchmarks.validation.tank_at_rest`
(``configs/scenes/tank_rest_2d.yaml``, lattice start, 3 s) with one thing changed: a torchsph config
key (``--set`` syntax), the precision, a settle block, or one SPlisHSPlasH setting (viscosity value /
method / wall coefficient, XSPH, maxError, boundary method, the pre-2.19 key placement). Prints:
variant | mean/max fluid speed at 1 s and 3 s | change of the centre-of-mass height (mm) | seconds.

    python benchmarks/experiments/tank_at_rest_variants.py [--only torchsph|splishsplash] [--select SUBSTR ...]
        [--t-end 3] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from benchmarks.validation import tank_at_rest as TR

NU = TR.ETA_WATER / TR.RHO0

#: (label, kwargs of tank_at_rest.run_torchsph)
TORCHSPH = [
    ("baseline (a): eta 0.001, lattice walls V0, 2 layers", {}),
    ("walls volume: akinci", {"overrides": ["boundaries.0.volume=akinci"]}),
    ("walls volume: akinci, stability checks off", {"overrides": ["boundaries.0.volume=akinci",
                                                                  "solver.stability.enabled=false"]}),
    ("walls volume: akinci, 1 layer (as SPlisHSPlasH), stability off",
     {"overrides": ["boundaries.0.volume=akinci", "boundaries.0.layers=1", "solver.stability.enabled=false"]}),
    ("walls layers: 1", {"overrides": ["boundaries.0.layers=1"]}),
    ("walls layers: 3", {"overrides": ["boundaries.0.layers=3"]}),
    ("solver.warm_start: true", {"overrides": ["solver.warm_start=true"]}),
    ("solver.min_iterations: 10", {"overrides": ["solver.min_iterations=10"]}),
    ("solver.div_pass: imm_code", {"overrides": ["solver.div_pass=imm_code"]}),
    ("solver.divergence_solve: false", {"overrides": ["solver.divergence_solve=false"]}),
    ("solver.max_divergence_error: 1e-4", {"overrides": ["solver.max_divergence_error=1e-4"]}),
    ("solver.max_volume_error: 1e-4", {"overrides": ["solver.max_volume_error=1e-4"]}),
    ("solver.max_volume_error: 1e-5", {"overrides": ["solver.max_volume_error=1e-5"]}),
    ("solver.max_volume_error: 1e-5, stability checks off (capped at 100 iterations)",
     {"overrides": ["solver.max_volume_error=1e-5", "solver.stability.enabled=false"]}),
    ("viscosity: 0.01 Pa s", {"overrides": ["viscosity=0.01"]}),
    ("viscosity: 0.1 Pa s", {"overrides": ["viscosity=0.1"]}),
    ("viscosity: 1 Pa s", {"overrides": ["viscosity=1.0"]}),
    ("viscosity: 10 Pa s (nu 0.01 = SPlisHSPlasH default)", {"overrides": ["viscosity=10.0"]}),
    ("solver.visc_operator: morris", {"overrides": ["solver.visc_operator=morris"]}),
    ("solver.wall_bc: slip", {"overrides": ["solver.wall_bc=slip"]}),
    ("dt: 0.5 ms", {"overrides": ["dt=0.0005"]}),
    ("dt: 2 ms", {"overrides": ["dt=0.002"]}),
    ("neighbors.skin: 0", {"overrides": ["neighbors.skin=0"]}),
    ("calibrate_V0: false", {"overrides": ["calibrate_V0=false"]}),
    ("float64", {"dtype": "float64"}),
    ("settle 1000 (b)", {"settle_steps": 1000}),
    ("settle 1000 + max_volume_error 1e-5, stability off", {"settle_steps": 1000, "overrides": [
        "solver.max_volume_error=1e-5", "solver.stability.enabled=false"]}),
    ("settle 3000", {"settle_steps": 3000}),
    ("settle 1000, damping 0.9", {"settle_steps": 1000, "overrides": ["settle.damping=0.9"]}),
    ("settle 3000, damping 0.9", {"settle_steps": 3000, "overrides": ["settle.damping=0.9"]}),
    ("settle 1000 + float64", {"settle_steps": 1000, "dtype": "float64"}),
    ("settle 1000 + viscosity 10 Pa s", {"settle_steps": 1000, "overrides": ["viscosity=10.0"]}),
]

#: (label, kwargs of tank_at_rest.run_splishsplash / lib.splishsplash.scene_json)
SPLISHSPLASH = [
    ("SPlisHSPlasH baseline (c): nu 1e-6, Akinci, maxError 0.05 %", {}),
    ("SPlisHSPlasH nu 1e-5", {"nu": 1e-5}),
    ("SPlisHSPlasH nu 1e-4", {"nu": 1e-4}),
    ("SPlisHSPlasH nu 1e-3", {"nu": 1e-3}),
    ("SPlisHSPlasH nu 0.01 (its default)", {"nu": 1e-2}),
    ("SPlisHSPlasH pre-2.19 keys (nu, maxError ignored: 0.01, 0.01 %)", {"legacy_only": True}),
    ("SPlisHSPlasH maxError 0.01 %", {"max_error_pct": 0.01}),
    ("SPlisHSPlasH viscosityBoundary = nu (no-slip walls)", {"viscosity_boundary": NU}),
    ("SPlisHSPlasH XSPH 0.1", {"xsph": 0.1}),
    ("SPlisHSPlasH viscosity Weiler 2018, nu 1e-6", {"viscosity_method": "weiler2018"}),
    ("SPlisHSPlasH no viscosity", {"viscosity_method": "none"}),
    ("SPlisHSPlasH no divergence solve", {"divergence_solver": False}),
    ("SPlisHSPlasH volume maps (Bender 2019)", {"boundary": "bender2019"}),
    ("SPlisHSPlasH density maps (Koschier 2017)", {"boundary": "koschier2017"}),
    ("SPlisHSPlasH walls 0.25 spacing further out", {"wall_offset": 0.25 * 2 * TR.R}),
]


def run_sph_variant(label, kw, t_end, threads):
    kw = dict(kw)
    legacy = kw.pop("legacy_only", False)
    wall_offset = kw.pop("wall_offset", 0.0)
    nu = kw.pop("nu", NU)
    sc = TR.splishsplash_scene(nu, **kw)
    if legacy:  # the keys only where SPlisHSPlasH < 2.19 read them
        sc["Configuration"].pop("DFSPH")
        for k in ("Standard viscosity", "XSPH", "Weiler et al. 2018"):
            sc["Materials"][0].pop(k, None)
    return TR.run_splishsplash(label, t_end=t_end, threads=threads, scene=sc, wall_offset=wall_offset)


def fmt(rows) -> str:
    hdr = ["variant", "1 s mean / max", "3 s mean / max", "ΔCoM mm", "s", "status"]
    out = [hdr]
    for r in rows:
        c = [r["label"]]
        for t in ("1", "3"):
            s = r["speeds"].get(t)
            c.append("-" if s is None else f"{s['mean']:.4f} / {s['max']:.3f}")
        c.append(f"{r['com_change_mm']:+.2f}")
        c.append(f"{r['run_s'] + r.get('settle_s', 0.0):.1f}")
        c.append(r["status"][:70])
        out.append(c)
    w = [max(len(row[k]) for row in out) for k in range(len(hdr))]
    lines = ["  ".join(x.ljust(w[k]) if k == 0 else x.rjust(w[k]) for k, x in enumerate(row)) for row in out]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("torchsph", "splishsplash"), default=None)
    ap.add_argument("--select", nargs="*", default=None, help="run only the variants whose label contains one of these")
    ap.add_argument("--t-end", type=float, default=3.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import warnings

    import torch

    warnings.filterwarnings("ignore", message="Sparse (CSR tensor support|invariant checks)")
    torch.set_num_threads(args.threads)

    def chosen(label):
        return args.select is None or any(s in label for s in args.select)

    rows = []
    if args.only != "splishsplash":
        for label, kw in TORCHSPH:
            if chosen(label):
                t0 = time.perf_counter()
                rows.append(TR.run_torchsph(label="torchsph " + label, t_end=args.t_end, **kw))
                print(f"  {rows[-1]['label']}: {time.perf_counter() - t0:.1f} s", flush=True)
    if args.only != "torchsph":
        for label, kw in SPLISHSPLASH:
            if chosen(label):
                try:
                    rows.append(run_sph_variant(label, kw, args.t_end, args.threads))
                    print(f"  {label}: settings {rows[-1]['settings']}", flush=True)
                except Exception as exc:  # noqa: BLE001
                    print(f"  {label}: not measured: {exc}", flush=True)
    print(fmt(rows))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"t_end": args.t_end, "runs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
