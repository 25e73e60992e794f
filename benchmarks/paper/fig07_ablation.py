"""physics.md V1 (Fig. 7) with its mandatory ablation: does the shear dependence move the fronts?

Scene: ``configs/scenes/fig07_incline_2d.yaml`` (three 0.5 m blocks, α2 = 0.65 / 0.30 / 0.90, dropped
0.3 m onto a 30° no-slip plate; C_d0 = 1, η0 = 2, η_max = 5, α0 = 0.65, β0 = 0.1, λ = 6 ms,
η_f = 0.01), coarsened to ``--radius`` (default r = 7.5 mm, s = 1.5 cm, 1089 particles per block).

For every combination of ``beta_scaling`` ∈ {rate, giesekus} and ``stress_time_scale`` ∈ {lambda,
``--tau`` seconds (default 0.001, VT-code's ×1000)} it runs, per block and per seed (jitter
``--jitter`` × s, seeds ``--seeds``):

* ``full l,N`` — the model with Cross parameters (l, N), one per ``--cross L,N`` (default 10,5 and
  the proposed 0.5,1);
* ``ablation`` — shear dependence off: β0 = 0 and l = 0, so 1/(1 + (lγ̇)^N) ≡ 1 and
  η_s = η_s0 + (η_max − η_s0) r, the viscosity the block has at rest (physics.md V1). With β0 = 0 the
  β term vanishes in both scalings, so one ablation per stress_time_scale serves both.

All scenes of one (beta_scaling, stress_time_scale) pair run as one batch (27 or 18 scenes).

Figures, at ``--times`` (default 0.5 1.0 1.5 2.0 2.5 s):
* x_f = 95th percentile of the along-slope coordinate ξ = x cos 30° − y sin 30° of the block [m];
* Δx_f = x_f(full) − x_f(ablation) per seed (same seed, same jitter), its mean and the seed spread;
* mean down-slope speed of the block and the median c·η_s (the polymer viscosity the block carries).

Verdict per variant and time (physics.md V1): the mechanism is *shown* iff mean Δx_f,thin > 0 and mean
Δx_f,thick < 0, each beyond the seed spread, defined as the largest range (max − min over seeds) of
x_f among that block's full and ablation runs. A weaker, paired reading is printed beside it: every
seed's Δx_f (same jitter in full and ablation) has the expected sign and |mean Δx_f| > 2 sd(Δx_f). The Newtonian block (α2 = α0: β = 0, r = 0) is a
control: full and ablation are the same model there, so its Δx_f must be 0 (bit-identical runs).

    python benchmarks/paper/fig07_ablation.py [--json out.json] [--t-end 2.5] [--radius 0.0075]
        [--cross 10,5 --cross 0.5,1] [--seeds 0 1 2] [--tau 0.001] [--threads 1] [--check-tau-lambda]

``--giesekus-control`` runs only a same-batch control of the giesekus thinning result (see
:func:`giesekus_thinning_control`; in float32 a scene's trajectory depends on its batch at round-off
level, which the impact amplifies, so the main runs' cross-batch giesekus comparisons carry that noise,
measured by their Newtonian control).

``--check-tau-lambda`` additionally runs stress_time_scale = 0.006 s (= λ) against "lambda" for 0.5 s
and reports the largest position difference (expected 0: τ_σ = λ either way).
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.lib import ROOT
from torchsph.api import Simulator, load_config
from torchsph.config import ConfigError, read_yaml

SCENE = ROOT / "configs" / "scenes" / "fig07_incline_2d.yaml"
ANGLE = math.radians(30.0)
BLOCKS = ("newtonian", "thinning", "thickening")


def base_scenes(radius: float, t_end: float) -> dict:
    """The three blocks of the scene file, as raw dicts (deep copies), keyed by name."""
    raw = read_yaml(SCENE, lambda m: ConfigError(m))
    out = {}
    for sc in raw["scenes"]:
        sc = copy.deepcopy(sc)
        sc.update(particle_radius=radius, t_end=t_end, frame_dt=t_end)
        out[sc["name"]] = sc
    return out


def variant_scenes(base: dict, label: str, *, cross=None, ablation=False, seeds=(0, 1, 2), jitter=0.05,
                   beta_scaling="rate", tau="lambda", blocks=BLOCKS, relaxation_time=None,
                   beta0=None) -> list[dict]:
    """The scenes of one variant: ``blocks`` × ``seeds``; ``relaxation_time`` and ``beta0`` replace the file's
    (in the ablation too, where β0 = 0 and l = 0 then switch the shear dependence off)."""
    scenes = []
    for blk in blocks:
        for seed in seeds:
            sc = copy.deepcopy(base[blk])
            sc["name"] = f"{label}|{blk}|{seed}"
            sc["seed"] = int(seed)
            sc["jitter"] = float(jitter)
            m = sc["material"]
            m["beta_scaling"] = beta_scaling
            m["stress_time_scale"] = tau
            if relaxation_time is not None:
                m["relaxation_time"] = float(relaxation_time)
            if beta0 is not None:
                m["beta0"] = float(beta0)
            if ablation:
                m["beta0"] = 0.0
                m["cross_l"] = 0.0
            else:
                m["cross_l"], m["cross_N"] = float(cross[0]), float(cross[1])
            scenes.append(sc)
    return scenes


def along(x: torch.Tensor) -> torch.Tensor:
    return x[:, 0] * math.cos(ANGLE) - x[:, 1] * math.sin(ANGLE)


def weissenberg(sim, lam: torch.Tensor) -> torch.Tensor:
    """(N,) λγ̇ per fluid particle at the current state: the shear rate of eq. 28 from the velocity gradient the
    step uses (physics.md Step 4.1), times the scene's relaxation time (float64)."""
    from torchsph import rheology, viscoelastic
    st = sim.state
    pairs = sim.geometry()
    has_walls = sim.setup.walls.num > 0
    L = viscoelastic.velocity_gradient(pairs.ff, pairs.fb, st.fluid.v, st.boundary.v if has_walls else None,
                                       sim.layout.V0, sim.setup.walls.volume if has_walls else None,
                                       sim.setup.solver.wall_bc)
    return rheology.shear_rate(L).double() * lam.to(L.device)[st.fluid.scene]


def run_batch(raws: list[dict], times, device, dtype, dt: float) -> dict:
    """Step the batch at fixed dt; at each time record x_f, mean down-slope speed, median c·η_s per scene."""
    cfgs = load_config({"scenes": raws})
    sim = Simulator(cfgs, device=device, dtype=dtype)
    b = sim.batch
    S = sim.num_scenes
    sc = b.fluid.scene
    rec = {c["name"]: {"x_f": [], "speed": [], "c_eta": [], "wi_flowing": []} for c in cfgs}
    lam = torch.as_tensor([c.material.relaxation_time for c in cfgs], dtype=torch.float64)
    xi0 = along(b.fluid.x)
    x_f0 = [float(torch.quantile(xi0[sc == s].double(), 0.95)) for s in range(S)]
    t0 = time.perf_counter()
    n_done = 0
    for T in times:
        n_target = int(round(T / dt))
        while n_done < n_target:
            sim.step(dt)
            n_done += 1
        fl = sim.state.fluid  # the current state (sim.batch is a snapshot)
        xi = along(fl.x).double()
        v = fl.v.double()
        vs = v[:, 0] * math.cos(ANGLE) - v[:, 1] * math.sin(ANGLE)
        visc = sim.fields[0] if sim.fields is not None else None
        ceta = (fl.alpha[:, 1] * visc).double() if visc is not None else None
        wi = weissenberg(sim, lam)
        speed = v.norm(dim=1)
        for s, c in enumerate(cfgs):
            m = sc == s
            r = rec[c["name"]]
            r["x_f"].append(float(torch.quantile(xi[m], 0.95)) - x_f0[s])
            r["speed"].append(float(vs[m].mean()))
            r["c_eta"].append(float(ceta[m].median()) if ceta is not None else float("nan"))
            # λγ̇ over the flowing particles (speed ≥ 10 % of the block's 95th percentile): 5/50/95th percentiles
            flow = m & (speed >= 0.1 * torch.quantile(speed[m], 0.95))
            q = torch.quantile(wi[flow], torch.tensor([0.05, 0.5, 0.95], dtype=torch.float64)) if flow.any() \
                else torch.full((3,), float("nan"))
            r["wi_flowing"].append(q.tolist())
        print(f"    t = {T:g} s ({time.perf_counter() - t0:.0f} s wall)", file=sys.stderr, flush=True)
    status = dict(zip([c["name"] for c in cfgs], sim.status()))
    for name, st in status.items():
        rec[name]["status"] = st
    return {"records": rec, "seconds": time.perf_counter() - t0, "particles": int(b.fluid.x.shape[0]),
            "steps": n_done}


def summarise(records: dict, times, variants: list[str], ablation_of: dict, seeds, blocks=BLOCKS) -> list[dict]:
    rows = []
    for var in variants:
        abl = ablation_of[var]
        for blk in blocks:
            for k, T in enumerate(times):
                xf = np.array([records[f"{var}|{blk}|{s}"]["x_f"][k] for s in seeds])
                xa = np.array([records[f"{abl}|{blk}|{s}"]["x_f"][k] for s in seeds])
                d = xf - xa
                spread = float(max(np.ptp(xf), np.ptp(xa)))
                rows.append({"variant": var, "ablation": abl, "block": blk, "t": T,
                             "x_f_full": xf.tolist(), "x_f_ablation": xa.tolist(),
                             "x_f_full_mean": float(xf.mean()), "x_f_ablation_mean": float(xa.mean()),
                             "dx_f": d.tolist(), "dx_f_mean": float(d.mean()),
                             "dx_f_sd": float(d.std(ddof=1)) if len(d) > 1 else float("nan"),
                             "seed_spread": spread,
                             "beyond_spread": bool(abs(d.mean()) > spread),
                             "paired_consistent": bool((np.all(d > 0) or np.all(d < 0))
                                                       and abs(d.mean()) > 2 * (d.std(ddof=1) if len(d) > 1 else 0.0)),
                             "speed_full": float(np.mean([records[f"{var}|{blk}|{s}"]["speed"][k] for s in seeds])),
                             "speed_ablation": float(np.mean([records[f"{abl}|{blk}|{s}"]["speed"][k] for s in seeds])),
                             "c_eta_full": float(np.mean([records[f"{var}|{blk}|{s}"]["c_eta"][k] for s in seeds])),
                             "c_eta_ablation": float(np.mean([records[f"{abl}|{blk}|{s}"]["c_eta"][k] for s in seeds])),
                             # λγ̇ of the flowing particles of the full runs: p5, p50, p95 (means over seeds)
                             "wi_flowing_full": np.mean([records[f"{var}|{blk}|{s}"]["wi_flowing"][k] for s in seeds],
                                                        axis=0).tolist()})
    return rows


def verdicts(rows: list[dict], variants, times, blocks=BLOCKS) -> list[dict]:
    """Per variant and time; with a subset of ``blocks`` the missing blocks' entries are False (None for the
    Newtonian control: not run is not passed)."""
    out = []
    nan = {"dx_f_mean": float("nan"), "beyond_spread": False, "paired_consistent": False, "dx_f": None}
    for var in variants:
        for T in times:
            r = {blk: next((x for x in rows if x["variant"] == var and x["block"] == blk and x["t"] == T), nan)
                 for blk in BLOCKS}
            thin, thick = r["thinning"], r["thickening"]
            ok_thin = thin["dx_f_mean"] > 0 and thin["beyond_spread"]
            ok_thick = thick["dx_f_mean"] < 0 and thick["beyond_spread"]
            p_thin = thin["dx_f_mean"] > 0 and thin["paired_consistent"]
            p_thick = thick["dx_f_mean"] < 0 and thick["paired_consistent"]
            out.append({"variant": var, "t": T, "thin_ok": ok_thin, "thick_ok": ok_thick,
                        "shown": bool(ok_thin and ok_thick),
                        "thin_ok_paired": bool(p_thin), "thick_ok_paired": bool(p_thick),
                        "shown_paired": bool(p_thin and p_thick),
                        "newtonian_dx_f_max_abs": None if r["newtonian"]["dx_f"] is None
                        else float(np.max(np.abs(r["newtonian"]["dx_f"])))})
    return out


def giesekus_thinning_control(base, times, seeds, jitter, taus, device, dtype, dt) -> dict:
    """The thinning block under beta_scaling = giesekus, with its references in the *same* batch.

    Why: in float32 a scene's trajectory depends on the batch it runs in at round-off level (float64 is
    bit-identical), and the impact amplifies that; the main runs compare giesekus scenes with the
    ablation of the rate batch, and their Newtonian control (β = 0, so full = ablation in exact
    arithmetic) shows the size of that cross-batch noise. Here, per stress_time_scale, one batch holds:
    thinning full (giesekus), thinning ablation (β0 = 0), thinning "matched" (β0 = 0 and η0 divided by
    1 + β, the zero-shear viscosity of the linearised giesekus form −(β/λ)(C − I)C), and the Newtonian
    block full and ablation. The thinning block has α2 < α0, so no Cross term: l, N do not matter.
    Δx_f(full − matched) separates real shear thinning from the lowered zero-shear viscosity.
    """
    out = {}
    thin = base["thinning"]
    m = thin["material"]
    beta = m["beta0"] * max(0.0, m["alpha0"] - 0.3) / (m["alpha0"] + 1e-6)
    for tau in taus:
        raws = []
        for label, blk, kind in (("full", "thinning", "full"), ("ablation", "thinning", "abl"),
                                 ("matched", "thinning", "matched"), ("newt-full", "newtonian", "full"),
                                 ("newt-ablation", "newtonian", "abl")):
            sub = {"newtonian": base["newtonian"], "thinning": base["thinning"], "thickening": base["thickening"]}
            vs = variant_scenes(sub, label, cross=(10.0, 5.0), ablation=kind != "full", seeds=seeds,
                                jitter=jitter, beta_scaling="giesekus", tau=tau)
            vs = [v for v in vs if f"|{blk}|" in v["name"]]
            if kind == "matched":
                for v in vs:
                    v["material"]["eta0"] = v["material"]["eta0"] / (1.0 + beta)
            raws += vs
        print(f"batch giesekus control, stress_time_scale={tau}: {len(raws)} scenes", file=sys.stderr, flush=True)
        r = run_batch(raws, times, device, dtype, dt)
        rec = r["records"]
        rows = []
        for k, T in enumerate(times):
            def xf(label, blk):
                return np.array([rec[f"{label}|{blk}|{sd}"]["x_f"][k] for sd in seeds])
            full, abl, mat = xf("full", "thinning"), xf("ablation", "thinning"), xf("matched", "thinning")
            nf, na = xf("newt-full", "newtonian"), xf("newt-ablation", "newtonian")
            rows.append({"t": T, "dx_f_full_minus_ablation": (full - abl).tolist(),
                         "dx_f_full_minus_matched": (full - mat).tolist(),
                         "dx_f_newtonian_control": (nf - na).tolist(),
                         "spread": float(max(np.ptp(full), np.ptp(abl), np.ptp(mat)))})
        out[str(tau)] = {"beta": beta, "rows": rows, "seconds": r["seconds"],
                         "not_ok": {k: v["status"] for k, v in rec.items() if v["status"] != "ok"}}
    return out


def batch_dependence(base, device, dt, jitter, T=0.5) -> dict:
    """Max |Δx| of the Newtonian block (seed 0, ablation material) run alone and batched with the
    thinning block, after T, in float32 and float64 (physics identical: scenes never interact)."""
    out = {}
    for dtype in (torch.float32, torch.float64):
        xs = []
        for blocks in (("newtonian",), ("newtonian", "thinning")):
            raws = [r for r in variant_scenes(base, "bd", ablation=True, seeds=(0,), jitter=jitter)
                    if r["name"].split("|")[1] in blocks]
            for r in raws:
                r["t_end"] = r["frame_dt"] = T
            sim = Simulator(load_config({"scenes": raws}), device=device, dtype=dtype)
            for _ in range(int(round(T / dt))):
                sim.step(dt)
            f = sim.batch.fluid
            xs.append(f.x[f.scene == 0].detach().clone())
        out[str(dtype).replace("torch.", "")] = float((xs[0] - xs[1]).abs().max())
    return {"t": T, "max_abs_position_difference_m": out}


def check_tau_lambda(base, device, dtype, dt, jitter) -> dict:
    """stress_time_scale = 0.006 s against 'lambda' (λ = 6 ms): expected identical."""
    res = {}
    for tau in ("lambda", 0.006):
        raws = variant_scenes(base, f"tau{tau}", cross=(10.0, 5.0), seeds=(0,), jitter=jitter, tau=tau)
        for r in raws:
            r["t_end"] = r["frame_dt"] = 0.5
        cfgs = load_config({"scenes": raws})
        sim = Simulator(cfgs, device=device, dtype=dtype)
        for _ in range(int(round(0.5 / dt))):
            sim.step(dt)
        res[str(tau)] = sim.batch.fluid.x.detach().clone()
    diff = float((res["lambda"] - res["0.006"]).abs().max())
    return {"t": 0.5, "max_abs_position_difference_m": diff}


def print_tables(rows, verd, times, meta) -> None:
    print(f"Fig. 7 ablation (physics.md V1), 2D, s = {2 * meta['radius']} m, dt = {meta['dt']} s, seeds {meta['seeds']}, "
          f"jitter {meta['jitter']} m; x_f = p95 of the along-slope coordinate minus its initial value [m] (mean ± sd over\n"
          "seeds); Δx_f = x_f(full) − x_f(ablation) per seed [mm]; spread = largest range of x_f over seeds [mm]")
    cur = None
    for r in rows:
        key = r["variant"]
        if key != cur:
            cur = key
            print(f"\n== {key}   (reference: {r['ablation']})")
            print(f"{'block':<11} {'t':>4} {'x_f full':>16} {'x_f ablation':>16} {'Δx_f [mm]':>10} {'Δx_f per seed [mm]':>26} "
                  f"{'spread':>7} {'beyond':>6} {'paired':>6} {'cη_s full/abl':>14}")
        per = " ".join(f"{1e3 * v:+.1f}" for v in r["dx_f"])
        print(f"{r['block']:<11} {r['t']:>4g} {r['x_f_full_mean']:>8.3f} ±{np.std(r['x_f_full'], ddof=1):<6.3f} "
              f"{r['x_f_ablation_mean']:>8.3f} ±{np.std(r['x_f_ablation'], ddof=1):<6.3f} {1e3 * r['dx_f_mean']:>+10.1f} "
              f"{per:>26} {1e3 * r['seed_spread']:>7.1f} {'yes' if r['beyond_spread'] else 'no':>6} "
              f"{'yes' if r['paired_consistent'] else 'no':>6} "
              f"{r['c_eta_full']:>6.2f}/{r['c_eta_ablation']:<6.2f}"
              + ("" if not r.get("wi_flowing_full") else
                 "  λγ̇ p5/p50/p95 " + "/".join(f"{w:.3g}" for w in r["wi_flowing_full"])))
    print("\nverdict (shown iff Δx_f,thin > 0 and Δx_f,thick < 0, both beyond the seed spread):")
    print(f"{'variant':<40} " + " ".join(f"{'t=' + format(T, 'g'):>17}" for T in times))
    for var in dict.fromkeys(v["variant"] for v in verd):
        cells = []
        for T in times:
            v = next(x for x in verd if x["variant"] == var and x["t"] == T)
            cells.append(("SHOWN" if v["shown"] else "no") + f" ({'+' if v['thin_ok'] else '-'}{'+' if v['thick_ok'] else '-'})"
                         + f" p({'+' if v['thin_ok_paired'] else '-'}{'+' if v['thick_ok_paired'] else '-'})")
        print(f"{var:<40} " + " ".join(f"{c:>17}" for c in cells))
    print("  (thin, thick): + = that block's Δx_f has the expected sign and |mean| exceeds the seed spread of x_f\n"
          "  p(thin, thick): + = expected sign in every seed's paired Δx_f and |mean| > 2 sd of the paired Δx_f")
    ctl = [v["newtonian_dx_f_max_abs"] for v in verd if v["newtonian_dx_f_max_abs"] is not None]
    print(f"Newtonian control: max |Δx_f| over all variants and times = {max(ctl):.3g} m (expected 0)" if ctl
          else "Newtonian control: not run (--blocks)")


def markdown_summary(data: dict) -> str:
    """Condensed markdown table of a main-run JSON: per variant and time, mean Δx_f [mm] (seed spread)
    of the thinning and thickening blocks, the Newtonian control, and the verdict."""
    rows, verd = data["rows"], data["verdicts"]
    times = data["meta"]["times"]
    lines = ["| variant | t [s] | Δx_f thin [mm] (spread) | Δx_f thick [mm] (spread) | Δx_f Newtonian [mm] | "
             "cη_s thick full / abl [Pa s] | shown (strict / paired) |", "|---|---|---|---|---|---|---|"]
    for var in dict.fromkeys(r["variant"] for r in rows):
        for T in times:
            g = {r["block"]: r for r in rows if r["variant"] == var and r["t"] == T}
            v = next(x for x in verd if x["variant"] == var and x["t"] == T)
            def dx(b, spread=True):  # a block not run (--blocks) reads —
                r = g.get(b)
                if r is None:
                    return "—"
                return f"{1e3 * r['dx_f_mean']:+.0f}" + (f" ({1e3 * r['seed_spread']:.0f})" if spread else "")
            tk = g.get("thickening")
            lines.append(f"| {var} | {T:g} | {dx('thinning')} | {dx('thickening')} | {dx('newtonian', False)} | "
                         + (f"{tk['c_eta_full']:.1f} / {tk['c_eta_ablation']:.1f}" if tk else "—")
                         + f" | {'yes' if v['shown'] else 'no'} / {'yes' if v['shown_paired'] else 'no'} |")
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", metavar="PATH")
    ap.add_argument("--t-end", type=float, default=2.5)
    ap.add_argument("--times", type=float, nargs="+", default=None)
    ap.add_argument("--radius", type=float, default=0.0075)
    ap.add_argument("--dt", type=float, default=0.001)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--jitter", type=float, default=0.05, help="fraction of the spacing")
    ap.add_argument("--cross", action="append", default=None, metavar="L,N")
    ap.add_argument("--tau", type=float, default=0.001, help="the fixed stress_time_scale in seconds")
    ap.add_argument("--beta-scalings", nargs="+", default=["rate", "giesekus"])
    ap.add_argument("--taus", nargs="+", default=None, metavar="TAU",
                    help="stress_time_scale values: 'lambda' and/or seconds (default: lambda and --tau)")
    ap.add_argument("--blocks", nargs="+", choices=BLOCKS, default=list(BLOCKS))
    ap.add_argument("--lambda", dest="relaxation_time", type=float, default=None, metavar="S",
                    help="relaxation time λ for every scene, full and ablation (default: the scene file's)")
    ap.add_argument("--beta0", type=float, default=None, help="β0 of the full runs (default: the scene file's)")
    ap.add_argument("--check-tau-lambda", action="store_true")
    ap.add_argument("--batch-dependence", action="store_true",
                    help="only compare the Newtonian block run alone and batched with the thinning block (float32, float64)")
    ap.add_argument("--summarise", metavar="JSON", help="print the condensed markdown table of a main-run JSON and exit")
    ap.add_argument("--giesekus-control", action="store_true",
                    help="only run the same-batch giesekus thinning control (see giesekus_thinning_control)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    return ap


def main(argv=None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    if args.summarise:
        print(markdown_summary(json.loads(Path(args.summarise).read_text())))
        return 0
    torch.set_num_threads(max(1, args.threads))
    dtype = getattr(torch, args.dtype)
    times = args.times or [round(0.5 * k, 6) for k in range(1, int(round(args.t_end / 0.5)) + 1)]
    crosses = [tuple(float(x) for x in c.split(",")) for c in (args.cross or ["10,5", "0.5,1"])]
    base = base_scenes(args.radius, max(times))
    if args.batch_dependence:
        r = batch_dependence(base, args.device, args.dt, args.jitter)
        for k, v in r["max_abs_position_difference_m"].items():
            print(f"Newtonian block alone vs batched with the thinning block, t = {r['t']} s, {k}: max |dx| = {v:.3g} m")
        if args.json:
            Path(args.json).write_text(json.dumps(dict(r, command=" ".join(sys.argv)), indent=1))
        return 0
    if args.giesekus_control:
        res = giesekus_thinning_control(base, times, args.seeds, args.jitter, ("lambda", args.tau), args.device,
                                        dtype, args.dt)
        print("giesekus thinning control (same batch), thinning block, Δx_f per seed [mm]:")
        for tau, r in res.items():
            print(f"\n== stress_time_scale = {tau}, beta = {r['beta']:.4f} 1/s (eta0 of 'matched' divided by {1 + r['beta']:.4f})")
            print(f"{'t':>4} {'full - ablation':>26} {'full - matched':>26} {'Newtonian control':>26} {'spread':>7}")
            for row in r["rows"]:
                f = lambda v: " ".join(f"{1e3 * x:+.1f}" for x in v)  # noqa: E731
                print(f"{row['t']:>4g} {f(row['dx_f_full_minus_ablation']):>26} {f(row['dx_f_full_minus_matched']):>26} "
                      f"{f(row['dx_f_newtonian_control']):>26} {1e3 * row['spread']:>7.1f}")
            if r["not_ok"]:
                print("WARNING, scenes not ok:", r["not_ok"])
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps({"giesekus_control": res, "command": " ".join(sys.argv),
                                                   "radius": args.radius, "seeds": args.seeds, "times": times},
                                                  indent=1))
            print(f"wrote {args.json}")
        return 0
    records, runs, variants, ablation_of = {}, [], [], {}
    t_all = time.perf_counter()
    taus = ["lambda", args.tau] if args.taus is None else [x if x == "lambda" else float(x) for x in args.taus]
    over = dict(blocks=tuple(args.blocks), relaxation_time=args.relaxation_time, beta0=args.beta0)
    for tau in taus:
        tau_lab = "tau=lambda" if tau == "lambda" else f"tau={tau:g}s"
        abl_label = f"ablation {tau_lab}"
        for n, bs in enumerate(args.beta_scalings):
            raws = []
            if n == 0:
                raws += variant_scenes(base, abl_label, ablation=True, seeds=args.seeds, jitter=args.jitter,
                                       beta_scaling=bs, tau=tau, **over)
            for (l, N) in crosses:
                lab = f"full l={l:g},N={N:g} {bs} {tau_lab}"
                raws += variant_scenes(base, lab, cross=(l, N), seeds=args.seeds, jitter=args.jitter,
                                       beta_scaling=bs, tau=tau, **over)
                variants.append(lab)
                ablation_of[lab] = abl_label
            print(f"batch beta_scaling={bs} stress_time_scale={tau}: {len(raws)} scenes", file=sys.stderr, flush=True)
            out = run_batch(raws, times, args.device, dtype, args.dt)
            records.update(out["records"])
            runs.append({"beta_scaling": bs, "stress_time_scale": tau, "scenes": len(raws),
                         "particles": out["particles"], "steps": out["steps"], "seconds": out["seconds"]})
    bad = {k: v["status"] for k, v in records.items() if v["status"] != "ok"}
    rows = summarise(records, times, variants, ablation_of, args.seeds, tuple(args.blocks))
    verd = verdicts(rows, variants, times, tuple(args.blocks))
    meta = {"radius": args.radius, "dt": args.dt, "seeds": args.seeds, "jitter": args.jitter * 2 * args.radius,
            "crosses": crosses, "tau_seconds": args.tau, "taus": [str(x) for x in taus], "times": times,
            "blocks": list(args.blocks), "relaxation_time": args.relaxation_time, "beta0": args.beta0}
    print_tables(rows, verd, times, meta)
    if bad:
        print("\nWARNING, scenes not ok:", bad)
    extra = {}
    if args.check_tau_lambda:
        extra["tau_lambda_check"] = check_tau_lambda(base, args.device, dtype, args.dt, args.jitter)
        print(f"\nstress_time_scale = 0.006 s vs 'lambda' (λ = 6 ms), 0.5 s: max |Δx| = "
              f"{extra['tau_lambda_check']['max_abs_position_difference_m']:.3g} m")
    print(f"\ntotal wall time {time.perf_counter() - t_all:.0f} s")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"meta": meta, "runs": runs, "rows": rows, "verdicts": verd,
                                               "records": records, "not_ok": bad, **extra,
                                               "command": " ".join(sys.argv)}, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
