"""Simple per-scene figures of a trajectory, to compare a run with a paper figure in numbers (issue 11).

For every scene of a ``torchsph run`` HDF5 file (or ``--scene``) and each time of ``--times`` (the
nearest frame), over the fluid particles:

* ``width``    extent in x, p98 − p2 [m] (spread of a collapsing body; physics.md V4 "spread", V6 footprint);
* ``height``   p98 of y minus the floor (min y of the boundary particles, or 0) [m];
* ``y_c``      centroid height [m] (rebound of the Fig. 6 ball: max y_c after the first impact);
* ``x_f``      p95 of the along-slope coordinate x cos a − y sin a for ``--slope-deg a`` (Fig. 7), else p95 of x;
* ``S``        segregation index Var(α2)/(ᾱ2(1 − ᾱ2)) (0 mixed; physics.md V2/V3/V6);
* ``dy``       ȳ_water − ȳ_polymer, α-weighted (> 0: light phase on top; physics.md V2);
* ``speed``    mean |v| [m/s];  ``visc`` median viscosity field (η_s) [Pa s] where stored.

With ``--by-body`` the fluid particles are grouped by their initial α2 (one group per body of a scene
when the bodies' α differ, e.g. the glyphs of Fig. 1) and width/height/visc are reported per group.

    python benchmarks/lib/scene_metrics.py RUN.h5 [--times 0.5 1 2] [--scene NAME] [--slope-deg 30]
        [--by-body] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import h5py
import numpy as np


def _frame_times(g, f) -> np.ndarray:
    d = g.get("diagnostics")
    if d is not None and "time" in d:
        return np.asarray(d["time"][:], dtype=float)
    n = g["position"].shape[0]
    fdt = float(f.attrs.get("frame_dt", 1.0))
    return np.arange(n) * fdt


def metrics(x, v, a2, visc, y_floor, slope):
    out = {}
    if len(x) == 0:
        return out
    out["width"] = float(np.percentile(x[:, 0], 98) - np.percentile(x[:, 0], 2))
    out["height"] = float(np.percentile(x[:, 1], 98) - y_floor)
    out["y_c"] = float(x[:, 1].mean() - y_floor)
    if slope is not None:
        c, s = math.cos(math.radians(slope)), math.sin(math.radians(slope))
        out["x_f"] = float(np.percentile(x[:, 0] * c - x[:, 1] * s, 95))
    else:
        out["x_f"] = float(np.percentile(x[:, 0], 95))
    m = a2.mean()
    out["S"] = float(a2.var() / max(m * (1 - m), 1e-12)) if 0 < m < 1 else 0.0
    w1, w0 = a2.sum(), (1 - a2).sum()
    out["dy"] = float((x[:, 1] * (1 - a2)).sum() / max(w0, 1e-12) - (x[:, 1] * a2).sum() / max(w1, 1e-12)) \
        if w0 > 0 and w1 > 0 else float("nan")
    out["speed"] = float(np.linalg.norm(v, axis=1).mean())
    out["visc"] = float(np.median(visc)) if visc is not None else float("nan")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("trajectory")
    ap.add_argument("--times", type=float, nargs="+", default=None)
    ap.add_argument("--scene", default=None)
    ap.add_argument("--slope-deg", type=float, default=None)
    ap.add_argument("--by-body", action="store_true")
    ap.add_argument("--json", metavar="PATH")
    args = ap.parse_args(argv)
    res = {"trajectory": args.trajectory, "scenes": {}, "command": " ".join(sys.argv)}
    with h5py.File(args.trajectory, "r") as f:
        names = [args.scene] if args.scene else [k for k in f.keys() if isinstance(f[k], h5py.Group)
                                                 and "position" in f[k]]
        for name in names:
            g = f[name]
            pt = g["particle_type"][:]
            fl = pt == 0
            tt = _frame_times(g, f)
            times = args.times or [float(tt[-1])]
            xb = g["position"][0][~fl]
            y_floor = float(xb[:, 1].min()) + 0.0 if len(xb) else 0.0
            a2_0 = g["alpha"][0][fl][:, 1]
            groups = {"all": np.ones(fl.sum(), bool)}
            if args.by_body:
                for val in np.unique(np.round(a2_0, 6)):
                    groups[f"alpha2={val:g}"] = np.abs(a2_0 - val) < 1e-5
            st = g["status"][()]
            st = st.decode() if isinstance(st, bytes) else str(st)
            rows = []
            for T in times:
                k = int(np.argmin(np.abs(tt - T)))
                x = g["position"][k][fl]
                v = g["velocity"][k][fl]
                a2 = g["alpha"][k][fl][:, 1]
                visc = g["viscosity"][k][fl] if "viscosity" in g else None
                for gname, sel in groups.items():
                    m = metrics(x[sel], v[sel], a2[sel], None if visc is None else visc[sel], y_floor, args.slope_deg)
                    rows.append({"t": float(tt[k]), "group": gname, **m})
            res["scenes"][name] = {"status": st, "fluid_particles": int(fl.sum()), "rows": rows}
            print(f"== {name}  ({int(fl.sum())} fluid particles; status: {st})")
            print(f"{'t':>6} {'group':<14} {'width':>7} {'height':>7} {'y_c':>7} {'x_f':>7} {'S':>6} {'dy':>7} "
                  f"{'speed':>6} {'visc':>7}")
            for r in rows:
                print(f"{r['t']:>6.2f} {r['group']:<14} {r['width']:>7.3f} {r['height']:>7.3f} {r['y_c']:>7.3f} "
                      f"{r['x_f']:>7.3f} {r['S']:>6.3f} {r['dy']:>+7.3f} {r['speed']:>6.2f} {r['visc']:>7.2f}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
