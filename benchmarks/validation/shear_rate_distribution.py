"""Shear-rate distribution γ̇ of the flowing particles of a scene (issue 11; physics.md §6 "choose l").

The Cross blend of eq. 31, 1/(1 + (l γ̇)^N), only changes the viscosity where l γ̇ ≈ 1. To choose l
one needs the shear rates the fluid actually sees. γ̇ is not written to trajectories, so this script
runs the scene itself and records, at every step, the shear rate

    γ̇ = sqrt(½ tr((L + Lᵀ)²)),   L_i = Σ_j V0 (v̄_j − v̄_i) ⊗ ∇W_ij + Σ_b V_b (v_b − v̄_i) ⊗ ∇W_ib,

computed by the solver's own functions (:func:`torchsph.viscoelastic.velocity_gradient`,
:func:`torchsph.rheology.shear_rate`). Two sources (``--source``):

* ``hook`` (default): the γ̇ that eq. 31 receives inside Step 4 of ``ours`` (post-Step-3 velocities),
  captured by wrapping ``torchsph.rheology.shear_rate`` inside this script while the simulator runs
  (restored afterwards; the package is not modified). No extra cost.
* ``between``: recomputed between steps from the post-step v̄ on the pairs of
  ``Simulator.geometry()`` (one extra pair build per sample; ``--stride`` steps apart).

A particle counts as *flowing* at a sample when |v̄| > ``--v-min`` (default 0.01 m/s) and the time is
≥ ``--t-start`` (e.g. the impact time, to drop the rigid free fall before contact). Samples are weighted
by the time step they stand for, so the percentiles are time-weighted. They are read off log-spaced
histograms (400 bins over 1e-4…1e4 1/s, i.e. ≈ 2 % resolution) accumulated per group. A group is one
fluid body of one scene (bodies of the same scene with the same initial α are merged); its label is
``scene/body-name`` (body ``name`` keys, e.g. the glyphs of Fig. 1).

With ``--cross l,N`` (repeatable) it also prints, per group, η_s of eq. 31 at the measured
percentiles for each (l, N) (:func:`torchsph.rheology.effective_viscosity`, the scene's material), next
to the zero-shear and high-shear limits η_s(0) and κη0, and the fraction of the thickening range
reached, (η_s − η_s(0))/(κη0 − η_s(0)) = (lγ̇)^N/(1 + (lγ̇)^N).

Usage:
    python benchmarks/validation/shear_rate_distribution.py configs/scenes/fig07_incline_2d.yaml --t-start 0.25 \
        [--t-end 3.5] [--set particle_radius=0.0075] [--cross 10,5 --cross 0.1,1] [--window 0.5] \
        [--json out.json] [--threads 1] [--device cpu] [--dtype float32] [--source hook|between]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from torchsph import rheology
from torchsph.api import Simulator, load_config
from torchsph.viscoelastic import velocity_gradient

PCTS = (10, 25, 50, 75, 90)
LOG_LO, LOG_HI, NBINS = -4.0, 4.0, 400


class ShearCapture:
    """Wraps ``torchsph.rheology.shear_rate`` to keep the last γ̇ it returned (``last``)."""

    def __init__(self):
        self.last = None
        self._orig = None

    def __enter__(self):
        self._orig = rheology.shear_rate
        orig = self._orig

        def wrapped(L):
            g = orig(L)
            self.last = g
            return g

        rheology.shear_rate = wrapped
        return self

    def __exit__(self, *exc):
        rheology.shear_rate = self._orig
        return False


def _groups(sim: Simulator):
    """(N,) group id per fluid particle and the group descriptions, from the initial α of each body."""
    b = sim.batch
    f = b.fluid
    a2 = f.alpha[:, 1].detach().double().cpu().numpy()
    sc = f.scene.cpu().numpy()
    gid = np.full(len(a2), -1, dtype=np.int64)
    groups = []
    for s, cfg in enumerate(b.configs):
        by_alpha = {}
        for n, body in enumerate(cfg["fluids"]):
            key = round(float(body["alpha"][1]), 9)
            by_alpha.setdefault(key, []).append(body.get("name") or f"body{n}")
        for key, names in by_alpha.items():
            sel = (sc == s) & (np.abs(a2 - key) < 1e-6)
            if not sel.any():
                continue
            gid[sel] = len(groups)
            groups.append({"scene": cfg["name"], "bodies": names, "label": f"{cfg['name']}/{'+'.join(names)}",
                           "alpha2": key, "particles": int(sel.sum()), "scene_index": s,
                           "material": {k: cfg["material"][k] for k in
                                        ("eta0", "eta_max", "alpha0", "beta0", "kappa_n", "kappa_delta", "epsilon",
                                         "relaxation_time", "cross_l", "cross_N")}})
    if (gid < 0).any():
        raise RuntimeError("some fluid particles match no body's alpha (overlapping bodies with jitter?)")
    return torch.from_numpy(gid), groups


def _bin(g: torch.Tensor) -> torch.Tensor:
    lg = torch.log10(g.double().clamp_min(10.0 ** LOG_LO))
    return ((lg - LOG_LO) / (LOG_HI - LOG_LO) * NBINS).long().clamp(0, NBINS - 1)


def percentiles_from_hist(hist: np.ndarray, pcts=PCTS) -> list[float]:
    """Weighted percentiles from a log-bin histogram (log-linear interpolation inside a bin)."""
    tot = hist.sum()
    if tot <= 0:
        return [float("nan")] * len(pcts)
    cdf = np.cumsum(hist) / tot
    edges = np.linspace(LOG_LO, LOG_HI, NBINS + 1)
    out = []
    for p in pcts:
        q = p / 100.0
        k = int(np.searchsorted(cdf, q))
        k = min(k, NBINS - 1)
        c0 = cdf[k - 1] if k > 0 else 0.0
        frac = (q - c0) / max(cdf[k] - c0, 1e-300)
        out.append(float(10.0 ** (edges[k] + frac * (edges[k + 1] - edges[k]))))
    return out


def measure(configs: list[dict], *, device="cpu", dtype=torch.float32, t_end=None, t_start=0.0, v_min=0.01,
            source="hook", stride=1, window=0.5, progress=True) -> dict:
    """Run the batch and return the time-weighted γ̇ histograms and percentiles per group."""
    sim = Simulator(configs, device=device, dtype=dtype)
    c0 = configs[0]
    t_end = c0["t_end"] if t_end is None else t_end
    gid, groups = _groups(sim)
    gid = gid.to(sim.device)
    G = len(groups)
    n_win = max(1, int(math.ceil(t_end / window - 1e-9)))
    hist = torch.zeros(G * NBINS, dtype=torch.float64, device=sim.device)
    hist_all = torch.zeros(G * NBINS, dtype=torch.float64, device=sim.device)  # incl. non-flowing
    hist_win = torch.zeros(n_win * G * NBINS, dtype=torch.float64, device=sim.device)
    flow_time = torch.zeros(G, dtype=torch.float64, device=sim.device)
    all_time = torch.zeros(G, dtype=torch.float64, device=sim.device)
    b = sim.batch
    t0 = time.perf_counter()
    last_print = t0
    k = 0
    wall_bc = c0["solver"]["wall_bc"]
    with ShearCapture() as cap:
        while b.t < t_end - 1e-9:
            dt = min(sim.stable_dt(), t_end - b.t)
            t_before = b.t
            sim.step(dt)
            k += 1
            if source == "hook":
                gam = cap.last
                w = dt
                t_s = t_before
            else:
                if k % stride:
                    continue
                g = sim.geometry()
                bd = b.boundary
                L = velocity_gradient(g.ff, g.fb, b.fluid.v, bd.v if bd.num else None, b.V0,
                                      bd.volume if bd.num else None, wall_bc,
                                      grad_correction=c0["solver"]["grad_correction"])
                gam = rheology.shear_rate(L)
                w = dt * stride
                t_s = b.t
            if gam is None or t_s < t_start - 1e-12:
                continue
            alive = sim.alive[b.fluid.scene]
            speed = torch.linalg.vector_norm(b.fluid.v, dim=1)
            flowing = (speed > v_min) & alive
            bins = _bin(gam)
            idx = gid * NBINS + bins
            wt = torch.full_like(speed, w, dtype=torch.float64)
            hist_all.index_add_(0, idx[alive], wt[alive])
            all_time.index_add_(0, gid[alive], wt[alive])
            hist.index_add_(0, idx[flowing], wt[flowing])
            flow_time.index_add_(0, gid[flowing], wt[flowing])
            wi = min(int(t_s / window), n_win - 1)
            hist_win.index_add_(0, wi * G * NBINS + idx[flowing], wt[flowing])
            if progress and time.perf_counter() - last_print > 30:
                last_print = time.perf_counter()
                print(f"  t = {b.t:.3f} s of {t_end:g} ({last_print - t0:.0f} s wall)", file=sys.stderr, flush=True)
    hist = hist.view(G, NBINS).cpu().numpy()
    hist_all = hist_all.view(G, NBINS).cpu().numpy()
    hist_win = hist_win.view(n_win, G, NBINS).cpu().numpy()
    ft, at = flow_time.cpu().numpy(), all_time.cpu().numpy()
    for n, gr in enumerate(groups):
        gr["percentiles"] = dict(zip([f"p{p}" for p in PCTS], percentiles_from_hist(hist[n])))
        gr["percentiles_all_particles"] = dict(zip([f"p{p}" for p in PCTS], percentiles_from_hist(hist_all[n])))
        gr["flowing_fraction"] = float(ft[n] / at[n]) if at[n] > 0 else float("nan")
        gr["windows"] = [{"t0": wi * window, "t1": min((wi + 1) * window, t_end),
                          **dict(zip([f"p{p}" for p in PCTS], percentiles_from_hist(hist_win[wi, n])))}
                         for wi in range(n_win)]
    status = sim.status()
    return {"groups": groups, "status": {c["name"]: s for c, s in zip(configs, status)}, "t_end": t_end,
            "t_start": t_start, "v_min": v_min, "source": source, "steps": sim.steps,
            "seconds": time.perf_counter() - t0, "particle_radius": c0["particle_radius"],
            "histogram": {"log10_edges": np.linspace(LOG_LO, LOG_HI, NBINS + 1).tolist(),
                          "flowing": {gr["label"]: hist[n].tolist() for n, gr in enumerate(groups)}}}


def eta_table(groups: list[dict], crosses: list[tuple[float, float]], variant: str = "paper") -> list[dict]:
    """η_s of eq. 31 at each group's measured percentiles, for each (l, N)."""
    rows = []
    for gr in groups:
        m = gr["material"]
        a2 = torch.tensor([gr["alpha2"]], dtype=torch.float64)

        def eta(gamma, l, N):
            return float(rheology.effective_viscosity(
                a2, torch.tensor([gamma], dtype=torch.float64), m["eta0"], m["eta_max"], m["alpha0"], l, N,
                m["kappa_n"], m["epsilon"], delta_kappa=m["kappa_delta"], variant=variant)[0])

        e0 = eta(0.0, 1.0, 1.0)
        einf = eta(1e12, 1.0, 1.0)
        for (l, N) in crosses:
            vals = {k: eta(v, l, N) for k, v in gr["percentiles"].items()}
            span = einf - e0
            frac = {k: ((v - e0) / span if abs(span) > 1e-12 else float("nan")) for k, v in vals.items()}
            rows.append({"label": gr["label"], "alpha2": gr["alpha2"], "l": l, "N": N, "eta_s_0": e0,
                         "eta_s_inf": einf, "eta_s": vals, "fraction_of_range": frac,
                         "thickens": bool(span > 1e-12), "thins": bool(span < -1e-12)})
    return rows


def print_report(res: dict, rows: list[dict]) -> None:
    print(f"shear rate γ̇ = sqrt(½ tr((L+Lᵀ)²)) [1/s], flowing particles (|v̄| > {res['v_min']} m/s), "
          f"t ∈ [{res['t_start']}, {res['t_end']}] s, time-weighted; source = {res['source']}; "
          f"r = {res['particle_radius']} m; {res['steps']} steps in {res['seconds']:.0f} s")
    hdr = f"{'group':<28} {'α2':>5} {'flow%':>6} " + " ".join(f"{'p' + str(p):>8}" for p in PCTS)
    print(hdr)
    print("-" * len(hdr))
    for gr in res["groups"]:
        p = gr["percentiles"]
        print(f"{gr['label']:<28} {gr['alpha2']:>5.2f} {100 * gr['flowing_fraction']:>6.1f} "
              + " ".join(f"{p['p' + str(q)]:>8.3g}" for q in PCTS))
    print("\nmedian γ̇ per time window [1/s]:")
    wins = res["groups"][0]["windows"]
    print(f"{'group':<28} " + " ".join(f"{w['t0']:>4.1f}-{w['t1']:<4.1f}" for w in wins))
    for gr in res["groups"]:
        print(f"{gr['label']:<28} " + " ".join(f"{w['p50']:>9.3g}" for w in gr["windows"]))
    if rows:
        print("\nη_s of eq. 31 at the measured percentiles [Pa s]; in brackets the fraction of the thickening "
              "range (η_s(0) → κη0) reached, (lγ̇)^N/(1+(lγ̇)^N):")
        print(f"{'group':<28} {'l':>6} {'N':>4} {'η_s(0)':>7} {'κη0':>7} " + " ".join(f"{'p' + str(p):>13}" for p in PCTS))
        for r in rows:
            kind = "" if r["thickens"] else ("  (thins)" if r["thins"] else "  (no Cross term)")
            print(f"{r['label']:<28} {r['l']:>6g} {r['N']:>4g} {r['eta_s_0']:>7.2f} {r['eta_s_inf']:>7.2f} "
                  + " ".join(f"{r['eta_s']['p' + str(p)]:>6.2f} [{r['fraction_of_range']['p' + str(p)]:.2f}]"
                             if r["thickens"] or r["thins"] else f"{r['eta_s']['p' + str(p)]:>6.2f}  [ - ]"
                             for p in PCTS) + kind)
    bad = {k: v for k, v in res["status"].items() if v != "ok"}
    if bad:
        print("\nWARNING, scenes not ok:", bad)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("config", help="scene YAML (one scene or scenes: [...])")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--t-end", type=float, default=None, help="simulated time (default: the config's t_end)")
    ap.add_argument("--t-start", type=float, default=0.0, help="ignore samples before this time (s)")
    ap.add_argument("--v-min", type=float, default=0.01, help="flowing: |v̄| above this (m/s)")
    ap.add_argument("--source", default="hook", choices=("hook", "between"))
    ap.add_argument("--stride", type=int, default=1, help="with --source between: sample every k steps")
    ap.add_argument("--window", type=float, default=0.5, help="time window of the per-window medians (s)")
    ap.add_argument("--cross", action="append", default=[], metavar="L,N",
                    help="print η_s at the percentiles for this Cross l [s], N (repeatable)")
    ap.add_argument("--json", metavar="PATH")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    args = ap.parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    configs = load_config(args.config, args.overrides)
    if configs[0]["method"] != "ours":
        print("shear_rate_distribution: method must be 'ours'", file=sys.stderr)
        return 2
    crosses = []
    for c in args.cross:
        try:
            l, N = (float(x) for x in c.split(","))
        except ValueError:
            print(f"shear_rate_distribution: --cross {c!r}: expected L,N", file=sys.stderr)
            return 2
        crosses.append((l, N))
    res = measure(configs, device=args.device, dtype=getattr(torch, args.dtype), t_end=args.t_end,
                  t_start=args.t_start, v_min=args.v_min, source=args.source, stride=args.stride,
                  window=args.window)
    rows = eta_table(res["groups"], crosses, configs[0]["material"]["rheology_variant"])
    print_report(res, rows)
    if args.json:
        out = dict(res, eta_table=rows, config=args.config, overrides=args.overrides, command=" ".join(sys.argv))
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
