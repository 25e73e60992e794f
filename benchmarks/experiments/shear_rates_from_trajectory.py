"""Shear-rate histograms of the thickening fluid, recovered from a finished trajectory (no re-run).

``benchmarks/validation/shear_rate_distribution.py`` re-runs a scene and records the γ̇ that eq. 31
receives at every step. For a trajectory that already exists (e.g. the paper-figure runs), this script
recovers γ̇ from the per-frame ``viscosity`` dataset instead: in the thickening interval (α2 > α0) eq. 31
is η_s = B + (A − B)/(1 + (lγ̇)^N), with A = η_s(γ̇ = 0) and B = η_s(γ̇ → ∞) of the particle's α2, so

    γ̇ = ((A − B)/(η_s − B) − 1)^(1/N) / l,

which is exact wherever A ≠ B and η_s lies strictly between them (particles at either end, within 1e-4 of
A − B, are binned at the histogram's lowest or highest edge). Samples: the fluid particles of each body
(grouped by the initial α2, as ``paper_figures.scene_series`` does) with |v̄| > ``--v-min``, at frames
t ≥ ``--t-start``; frames are equally spaced, so the per-frame count is the time weighting. The JSON has
the layout of ``shear_rate_distribution.py --json``, so ``benchmarks/experiments/choose_cross_l.py`` pools
it unchanged.

    python benchmarks/experiments/shear_rates_from_trajectory.py RUN.h5 CONFIG.yaml [--t-start 0.25]
        [--v-min 0.01] --json OUT.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import h5py
import numpy as np

from benchmarks.paper.figure_scales import solution_viscosity
from benchmarks.validation.shear_rate_distribution import LOG_HI, LOG_LO, NBINS, PCTS, percentiles_from_hist
from torchsph.config import load_config


def invert_cross(eta: np.ndarray, A: np.ndarray, B: np.ndarray, l: float, N: float) -> np.ndarray:
    """γ̇ from η_s = B + (A − B)/(1 + (lγ̇)^N), clipped to the histogram's range at the two ends."""
    span = A - B
    f = np.clip((eta - B) / np.where(np.abs(span) > 0, span, np.nan), 1e-12, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = (1.0 / f - 1.0) ** (1.0 / N) / l
    return np.clip(np.nan_to_num(g, nan=10.0 ** LOG_LO), 10.0 ** LOG_LO, 10.0 ** LOG_HI)


def measure(traj: Path, config: Path, t_start: float, v_min: float) -> dict:
    cfgs = {c.name: c for c in load_config(config)}
    edges = np.linspace(LOG_LO, LOG_HI, NBINS + 1)
    groups, hists = [], {}
    with h5py.File(traj, "r") as f:
        fdt = float(f.attrs["frame_dt"])
        for name in [k for k in f.keys() if isinstance(f[k], h5py.Group) and "viscosity" in f[k]]:
            g, cfg = f[name], cfgs[name]
            m = cfg.material
            fl = g["particle_type"][:] == 0
            a2_0 = g["alpha"][0][fl][:, 1]
            for val in np.unique(np.round(a2_0, 6)):
                if not (val > m.alpha0 > 0):
                    continue
                sel = np.abs(a2_0 - val) < 1e-5
                h = np.zeros(NBINS)
                for k in range(g["position"].shape[0]):
                    if k * fdt < t_start - 1e-9:
                        continue
                    v = g["velocity"][k][fl][sel]
                    a2 = g["alpha"][k][fl][sel][:, 1]
                    eta = g["viscosity"][k][fl][sel]
                    flowing = (np.linalg.norm(v, axis=1) > v_min) & (a2 > m.alpha0)
                    if not flowing.any():
                        continue
                    A, B = solution_viscosity(m, a2[flowing], 0.0), solution_viscosity(m, a2[flowing], 1e12)
                    gam = invert_cross(eta[flowing], A, B, m.cross_l, m.cross_N)
                    b = ((np.log10(gam) - LOG_LO) / (LOG_HI - LOG_LO) * NBINS).astype(int).clip(0, NBINS - 1)
                    h += np.bincount(b, minlength=NBINS)
                label = f"{name}/a2={val:g}"
                groups.append({"scene": name, "label": label, "alpha2": float(val),
                               "material": {"alpha0": m.alpha0, "eta0": m.eta0, "eta_max": m.eta_max,
                                            "cross_l": m.cross_l, "cross_N": m.cross_N},
                               "percentiles": dict(zip([f"p{p}" for p in PCTS], percentiles_from_hist(h)))
                               if h.sum() > 0 else None})
                hists[label] = h.tolist()
    return {"trajectory": str(traj), "config": str(config), "t_start": t_start, "v_min": v_min,
            "source": "trajectory", "groups": [g for g in groups if g["percentiles"] is not None],
            "histogram": {"log10_edges": edges.tolist(), "flowing": hists}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("trajectory")
    ap.add_argument("config")
    ap.add_argument("--t-start", type=float, default=0.0)
    ap.add_argument("--v-min", type=float, default=0.01)
    ap.add_argument("--json", required=True)
    args = ap.parse_args(argv)
    res = measure(Path(args.trajectory), Path(args.config), args.t_start, args.v_min)
    for g in res["groups"]:
        p = g["percentiles"]
        print(f"{g['label']:<28} " + " ".join(f"p{q} {p['p' + str(q)]:.3g}" for q in PCTS))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
