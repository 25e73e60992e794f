"""Table 3 of the paper: the largest stable fixed time step per method and viscosity range.

Protocol: physics.md §B "Reproducible maximum stable dt", scaled down (``--size small``, the
default, finishes in about 10 minutes on 2 CPU cores):

* scene: a 2D block of 20 × 20 particles, spacing s = 0.005 m (h = 2s; ``--s``; at the protocol's
  s = 0.02 m every explicit viscous bound of physics.md §B exceeds the CFL step, so the table could not tell
  the methods apart), bottom 0.1 m above the floor of an open-top box 2.5 block widths wide with
  2-layer lattice walls, T = 0.3 s (the impact is at 0.14 s),
  2 seeds of uniform ±0.05 s jitter. The jittered block is first relaxed (20 gravity-free DFSPH
  steps at 1 ms, velocities zeroed) so that no rung starts with the one-step correction of the
  jitter's overlaps (max φ ≈ 1.056 in 2D → ≈ 1 mm/dt of injected velocity, 9 m/s at 0.1 ms).
  ``--size paper``: the protocol's 3D 20³ block, T = 2.1 s (a whole number of steps of every rung),
  3 seeds, η grid {0.001, 0.1, 1, 5, 10, 15, 20}, ladder from 0.05 ms (for a GPU).
* cases: ``ours`` pure polymer α = (0, 1), α0 = 0 (η_s = η0 = η_max = η), β0 = 0, C_d0 = 1,
  λ = 6 ms, η_f = 0.01 Pa s; ``imm`` two phases μ_water = 0.01, μ_polymer = η, α = (0, 1),
  C_d = 1 constant; ``dfsph_ev`` Monaghan explicit viscosity η; ``dfsph_iv`` Weiler-2018 implicit
  viscosity, CG to relative residual 1e-4 (max 100 iterations). ρ = 1000 kg/m³ everywhere.
* η per range (small): ≤ 0.001 → 0.001; [0.001, 1] → 0.5; [1, 10] → 5; [10, 20] → 15 Pa s.
  A range's value is the minimum over its η values (one value per range in ``small``).
* dt ladder (ms): 0.1, 0.2, 0.5, 1, 1.5, 2, 3, 5, 10 (``--ladder-ms``).
* stable iff the library's stability monitor (``torchsph.stability``, every run's physics.md §B criteria) ends
  the run ``ok``, with the protocol's thresholds in the scenes' ``solver.stability`` block
  (``benchmarks.lib.scenes.stability``): finite; max |v_k| ≤ 3 sqrt(2 g H) + 1
  (H = initial height of the block top above the floor; physics.md §B says 1.5, but the flat-impact splash of
  a low-viscosity block already reaches ≈ 2.8 sqrt(2gH) at 0.1 ms; ``--speed-factor``); run-mean of mean (φ − 1)+ ≤ 1e-3 and
  max φ ≤ 1.05 after step 10; a pressure pass at its 100-iteration cap in ≤ 1 % of steps; no
  particle leaves the domain; no energy creation beyond 0.05 E_pot(0) (E_pot(0) from the floor, as
  physics.md §B: ``benchmarks.lib.scenes.drop_energy_tolerance``); C with no SPD-safeguard clamp and tr C < 1e4; α ∈ [0, 1].
  A scene is frozen at its first breach; a cell's ``failed`` names that criterion (per seed).
* dt_max = the largest rung such that it and every smaller rung are stable for all seeds
  (monotone). Climbing stops for a cell at its first unstable rung. A batch (one per method and
  rung, all remaining cells × seeds in one tensor pass) that exceeds ``--budget-s`` marks its
  cells "timeout" at that rung (the cell keeps the last stable rung, flagged).
* "—" means even the smallest rung failed (as the paper's "-").

``--reading paper`` reads every viscosity number (the η grid and η_f) as ν in m²/s (physics.md A6:
``material.viscosity_units: kinematic`` in every scene, ours with ``ct_integrator: semi_implicit`` as the
paper-reading figures) at s = 8.5 cm by default, the block dropped 5 s (the protocol's 0.1 m at s = 2 cm,
in spacings); the table's columns are then the paper's ν ranges.

Every cell also reports s, h, λ, ρ, η, ν and the predicted bound of physics.md §B (2: Monaghan explicit
0.153 s²/ν in 2D, 0.140 in 3D; 3: Oldroyd-B with the Algorithm-1 ordering, and dt ≤ λ for the
Euler conformation update; 1: CFL 0.4 s/v with v = sqrt(2 g drop), the impact speed).

    python benchmarks/paper/table3_max_dt.py [--json out.json] [--threads 1] [--device cpu]
        [--dtype float32] [--size small|paper] [--methods ours,imm,dfsph_ev,dfsph_iv]
        [--ladder-ms 0.1,0.2,...] [--seeds 2] [--t-end 0.3] [--budget-s 150] [--lam 0.006] [--s 0.005]
        [--reading pas|paper] [--drop 0.1] [--descend] [--closed-box]
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

from benchmarks.lib import scenes as S

RANGES = ("eta<=0.001", "0.001-1", "1-10", "10-20")
RANGE_LABEL = {"eta<=0.001": "η ≤ 0.001", "0.001-1": "η ∈ [0.001, 1]", "1-10": "η ∈ [1, 10]",
               "10-20": "η ∈ [10, 20]"}
METHODS = ("ours", "imm", "dfsph_ev", "dfsph_iv")
LABEL = {"ours": "Ours", "imm": "IMM", "dfsph_ev": "DFSPH_ev", "dfsph_iv": "DFSPH_iv"}
PAPER = {"ours": {"eta<=0.001": 3, "0.001-1": 3, "1-10": 1.5, "10-20": 0.1},
         "imm": {"eta<=0.001": 3, "0.001-1": 0.5, "1-10": None, "10-20": None},
         "dfsph_ev": {"eta<=0.001": 10, "0.001-1": 1, "1-10": None, "10-20": None},
         "dfsph_iv": {"eta<=0.001": 10, "0.001-1": 10, "1-10": 5, "10-20": 1}}
SMALL_ETAS = {"eta<=0.001": [0.001], "0.001-1": [0.5], "1-10": [5.0], "10-20": [15.0]}
PAPER_ETAS = {"eta<=0.001": [0.001], "0.001-1": [0.1, 1.0], "1-10": [5.0, 10.0], "10-20": [15.0, 20.0]}
KAPPA_S = {2: 2.16, 3: 2.39}
MONAGHAN = {2: 0.153, 3: 0.140}


def predicted_bound(method: str, eta: float, s: float, lam: float, rho: float, dim: int, eta_f: float,
                    v_ref: float, semi_implicit: bool = False) -> dict:
    """physics.md §B bounds (seconds) for one cell (η, η_f dynamic, Pa s); ``semi_implicit``: ours' conformation
    update has no Oldroyd-B or Euler λ bound (physics.md Step 4.3)."""
    cfl = 0.4 * s / v_ref
    out = {"cfl": cfl}
    if method in ("dfsph_ev", "imm"):
        nu = (max(eta, eta_f) if method == "imm" else eta) / rho  # the IMM steps both phases' viscosities
        out["viscous_monaghan"] = MONAGHAN[dim] * s * s / nu if nu > 0 else math.inf
    elif method == "ours":
        nu_p = eta / rho  # G λ/ρ with G = c η_s/λ, c = 1
        k2 = KAPPA_S[dim] / s ** 2
        X = lam * nu_p * k2
        ob = (math.sqrt(1 + 4 * X) - 1) / (nu_p * k2) if X > 1e-12 else 2 * lam
        if not semi_implicit:
            out["oldroyd_b_alg1"] = min(2 * lam, ob)
            out["euler_ct_lambda"] = lam
        out["solvent_monaghan"] = MONAGHAN[dim] * s * s / (eta_f / rho)
    out["predicted"] = min(out.values())
    return out


#: the readings of the viscosity numbers (``--reading``), and the spacing the paper's statements imply (physics.md A6)
READINGS = ("pas", "paper")
PAPER_READING_S = 0.085


def at_reading(raw: dict, reading: str) -> dict:
    """A drop-block scene at ``reading``: unchanged (``pas``), or its viscosity numbers read as ν in m²/s
    (``paper``: ``material.viscosity_units: kinematic``; ours with ``ct_integrator: semi_implicit``)."""
    if reading == "paper":
        mat = raw.setdefault("material", {})
        mat["viscosity_units"] = "kinematic"
        if raw["method"] == "ours":
            mat["ct_integrator"] = "semi_implicit"
    return raw


def fmt_ms(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    return f"{v:g}"


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    S.add_common_args(ap)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--ladder-ms", default=None, help="comma-separated dt ladder in ms")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--etas", default=None,
                    help="comma-separated η values (Pa s; with --reading paper ν in m²/s) instead of the size's grid, "
                         "each put in its range "
                         "(≤ 0.001, ≤ 1, ≤ 10, else 10–20); e.g. 0.001,1,5,15 (issue 11's subset)")
    ap.add_argument("--t-end", type=float, default=None, help="simulated time per run, s")
    ap.add_argument("--n", type=int, default=20, help="block edge in particles")
    ap.add_argument("--lam", type=float, default=0.006, help="λ of 'ours', s")
    ap.add_argument("--s", type=float, default=None,
                    help="particle spacing, m (default 0.005 small / 0.02 paper; the tank is 2.5 block widths)")
    ap.add_argument("--drop", type=float, default=None,
                    help="drop height of the block bottom, m (default 0.1; --reading paper: 5 s, the protocol's 0.1 m "
                         "at s = 2 cm in spacings)")
    ap.add_argument("--reading", default="pas", choices=READINGS,
                    help="pas: the η numbers in Pa s; paper: every viscosity number (η, η_f) as ν in m²/s "
                         "(material.viscosity_units: kinematic in every scene; ours with ct_integrator: "
                         "semi_implicit, as the paper-reading figures), default s = 8.5 cm (physics.md A6)")
    ap.add_argument("--descend", action="store_true",
                    help="search each cell's ladder from the top rung down (seed 0), then run the other seeds at "
                         "its first stable rung: the monotone ladder's value if stability is monotone in dt, "
                         "at a fraction of the cost where the large rungs are stable (the smaller rungs are "
                         "not run, which the output says per cell)")
    ap.add_argument("--closed-box", action="store_true",
                    help="put a lid on the tank (its walls end one block width above the block): at the paper size a "
                         "low-viscosity block's slosh overflows the open tank, which the domain criterion counts as "
                         "a failure")
    ap.add_argument("--budget-s", type=float, default=None, help="wall-clock budget per (method, dt) batch")
    ap.add_argument("--speed-factor", type=float, default=3.0,
                    help="criterion 2: max |v̄| ≤ F·sqrt(2 g H) + 1 m/s (physics.md §B says F = 1.5; the flat-impact "
                         "splash of a low-viscosity block reaches ≈ 2.8 sqrt(2gH) at small dt, so default 3)")
    return ap


class Protocol:
    """The resolved protocol of one invocation (sizes, ladder, seeds, η grid, scene geometry, bounds), from the
    command line; ``ap.error`` for an invalid combination."""

    def __init__(self, args, ap):
        self.args = args
        self.device, self.dtype = S.setup(args)
        paper = args.size == "paper"
        self.dim = 3 if paper else 2
        self.ladder_ms = [float(x) for x in (args.ladder_ms or ("0.05,0.1,0.2,0.5,1,1.5,2,3,5,10" if paper else
                                                                 "0.1,0.2,0.5,1,1.5,2,3,5,10")).split(",")]
        self.seeds = list(range(args.seeds if args.seeds is not None else (3 if paper else 2)))
        self.t_end = t_end = args.t_end if args.t_end is not None else (2.1 if paper else 0.3)
        for dt_ms in self.ladder_ms:  # each run's one frame is at t_end: a whole number of steps of every rung
            q = t_end / (dt_ms * 1e-3)
            if abs(q - round(q)) > 1e-6 * q:
                ap.error(f"--t-end {t_end:g} s is not a whole number of {dt_ms:g} ms steps ({q:.4g}); "
                         f"use a t_end that every rung divides (e.g. 0.3 small, 2.1 paper)")
        self.budget = args.budget_s if args.budget_s is not None else (600.0 if paper else 150.0)
        self.etas = PAPER_ETAS if paper else SMALL_ETAS
        if args.etas:
            self.etas = {r: [] for r in RANGES}
            for e in (float(x) for x in args.etas.split(",")):
                self.etas["eta<=0.001" if e <= 0.001 else "0.001-1" if e <= 1 else "1-10" if e <= 10
                          else "10-20"].append(e)
        self.methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        for m in self.methods:
            if m not in METHODS:
                ap.error(f"unknown method {m!r}; allowed: {', '.join(METHODS)}")
        self.kin = args.reading == "paper"
        self.s = s = args.s if args.s is not None else (PAPER_READING_S if self.kin else 0.02 if paper else 0.005)
        self.drop = args.drop if args.drop is not None else (5 * s if self.kin else 0.1)
        self.n, self.rho, self.eta_f = args.n, 1000.0, S.WATER
        self.to_dyn = self.rho if self.kin else 1.0  # the bounds' dynamic viscosity per viscosity number (ρ = 1000)
        self.geo = dict(n=self.n, s=s, drop=self.drop, tank_w=2.5 * self.n * s, dim=self.dim, t_end=t_end,
                        closed=args.closed_box)
        H = self.drop + self.n * s
        self.speed_bound = args.speed_factor * math.sqrt(2 * S.G * H) + 1.0
        self.v_ref = math.sqrt(2 * S.G * self.drop)
        self.relaxed = {}

    def header(self) -> None:
        a, n, dim = self.args, self.n, self.dim
        print(f"Table 3 (max stable dt) — physics.md §B protocol ({a.size}, reading {a.reading}): {dim}D block {n}^{dim}, "
              f"s = {self.s} m, h = {2 * self.s} m, drop {self.drop} m, T = {self.t_end} s, seeds {self.seeds}, "
              f"jitter ±0.05 s (relaxed), ρ = {self.rho:g}, λ = {a.lam * 1e3:g} ms, η_f = {self.eta_f}; {a.dtype} on "
              f"{self.device}, {torch.get_num_threads()} thread(s)")
        print(f"ladder (ms): {self.ladder_ms}; η per range: {self.etas}; speed bound {self.speed_bound:.2f} m/s; "
              f"budget {self.budget:g} s per batch")

    def relax(self) -> None:
        """Relaxed initial positions per seed (identical for every method, η and rung)."""
        for sd in self.seeds:
            x, e = S.relax_positions(S.drop_block("dfsph_ev", 0.01, dt=1e-3, seed=sd, **self.geo),
                                     self.device, self.dtype, steps=20)
            self.relaxed[sd] = x
            print(f"  seed {sd}: relaxed block, max φ − 1 = {e:.2e}")


def run_rung(P: Protocol, m, active, dt_ms, seed_list):
    """One batch: every (cell, seed) of ``active`` × ``seed_list`` at ``dt_ms`` in one tensor pass.
    Returns per cell (ok, rung record), and whether the batch ran out of budget."""
    dt = dt_ms * 1e-3
    raws = [at_reading(S.drop_block(m, eta, dt=dt, seed=sd, lam=P.args.lam, max_speed=10 * P.speed_bound,
                                    speed_bound=P.speed_bound, **P.geo), P.args.reading)
            for (_, eta) in active for sd in seed_list]
    sim = S.make_sim(raws, P.device, P.dtype)
    sim.set_fluid(x=torch.cat([P.relaxed[sd] for _ in active for sd in seed_list]).clone())
    n_steps = int(round(P.t_end / dt))
    last = [0.0]

    def progress(k, total):
        now = time.perf_counter()
        if now - last[0] > 10:
            last[0] = now
            print(f"    {m} dt={dt_ms:g} ms seeds {seed_list}: step {k}/{total}", flush=True)

    verd, info = S.run_batch(sim, dt, P.t_end, budget_s=P.budget, progress=progress)
    out, line = [], []
    for ci, c in enumerate(active):
        vs = verd[ci * len(seed_list):(ci + 1) * len(seed_list)]
        ok = all(v["stable"] for v in vs)
        failed = sorted({f for v in vs for f in v["failed"]})
        rung = {"dt_ms": dt_ms, "stable": ok, "failed": failed, "seconds": info["seconds"],
                "steps": info["steps"], "steps_planned": n_steps, "seed_ids": list(seed_list),
                "seeds": [{k: v[k] for k in ("stable", "failed", "status", "max_speed", "mean_volume_error",
                                             "max_volume_error", "capped_steps", "capped_fraction",
                                             "energy_ratio", "max_trace_C")} for v in vs]}
        if info["timed_out"] and ok:
            rung["stable"] = None
        out.append((ok, rung))
        line.append(f"η={c[1]:g}:{'ok' if ok and not info['timed_out'] else ('timeout' if ok else 'FAIL ' + ','.join(failed))}")
    print(f"  {m:8s} dt={dt_ms:5g} ms seeds {seed_list}  {info['steps']}/{n_steps} steps "
          f"{info['seconds']:6.1f} s  " + "  ".join(line), flush=True)
    return out, info["timed_out"]


def climb(P: Protocol, m, cells) -> dict:
    """The monotone ladder from the bottom rung, every seed at each rung; a cell stops at its first unstable rung."""
    state = {c: {"max_dt_ms": None, "status": "climbing", "rungs": []} for c in cells}
    for dt_ms in P.ladder_ms:
        active = [c for c in cells if state[c]["status"] == "climbing"]
        if not active:
            break
        res, timed_out = run_rung(P, m, active, dt_ms, P.seeds)
        for c, (ok, rung) in zip(active, res):
            if timed_out and ok:
                state[c]["status"] = f"timeout at {dt_ms:g} ms"
            elif ok:
                state[c]["max_dt_ms"] = dt_ms
            else:
                state[c]["status"] = f"unstable at {dt_ms:g} ms ({', '.join(rung['failed'])})"
            state[c]["rungs"].append(rung)
    for c in cells:
        if state[c]["status"] == "climbing":
            state[c]["status"] = "stable at the top rung"
    return state


def descend(P: Protocol, m, cells) -> dict:
    """The descending search: the top rung first (the cheapest run), seed 0 only; a cell's first stable rung is then
    run with the other seeds, and it is the cell's dt_max if they pass too."""
    seeds = P.seeds
    state = {c: {"max_dt_ms": None, "status": "descending", "rungs": []} for c in cells}
    for dt_ms in sorted(P.ladder_ms, reverse=True):
        active = [c for c in cells if state[c]["status"] == "descending"]
        if not active:
            break
        res, timed_out = run_rung(P, m, active, dt_ms, seeds[:1])
        for c, (ok, rung) in zip(active, res):
            state[c]["rungs"].append(rung)
            if timed_out and ok:
                state[c]["status"] = f"timeout at {dt_ms:g} ms (seed {seeds[0]})"
            elif not ok:
                state[c]["last_failed"] = f"unstable at {dt_ms:g} ms ({', '.join(rung['failed'])})"
        passed = [c for c, (ok, _) in zip(active, res) if ok and not timed_out]
        if passed and len(seeds) > 1:
            res2, timed_out2 = run_rung(P, m, passed, dt_ms, seeds[1:])
            for c, (ok, rung) in zip(passed, res2):
                state[c]["rungs"].append(rung)
                if timed_out2 and ok:
                    state[c]["status"] = f"timeout at {dt_ms:g} ms (seeds {seeds[1:]})"
                elif ok:
                    state[c]["max_dt_ms"] = dt_ms
                else:
                    state[c]["last_failed"] = (f"unstable at {dt_ms:g} ms, seeds {seeds[1:]} "
                                               f"({', '.join(rung['failed'])})")
        else:
            for c in passed:
                state[c]["max_dt_ms"] = dt_ms
        for c in active:
            if state[c]["max_dt_ms"] is not None:
                above = state[c].get("last_failed", "none above it was run")
                state[c]["status"] = (f"stable at {dt_ms:g} ms for seeds {seeds} (descending search; "
                                      f"smaller rungs not run); rung above: {above}")
    for c in cells:
        if state[c]["status"] == "descending":
            state[c]["status"] = state[c].get("last_failed", "not run")
    return state


def summarise(P: Protocol, m, cells, state) -> tuple[dict, dict]:
    """Per range the value (the minimum over its η values; None: a cell has none; "not run") and its details."""
    a, result, details = P.args, {}, {}
    for r in RANGES:
        cs = [c for c in cells if c[0] == r]
        vals = [state[c]["max_dt_ms"] for c in cs]
        val = "not run" if not vals else None if any(v is None for v in vals) else min(vals)
        timeout = any(state[c]["status"].startswith("timeout") for c in cs)
        result[r] = val
        details[r] = {
            "max_dt_ms": val, "timeout": timeout, "paper_ms": PAPER[m][r],
            "cells": [{"eta_Pa_s": c[1] * P.to_dyn, "nu_m2_s": c[1] * P.to_dyn / P.rho,
                       "max_dt_ms": state[c]["max_dt_ms"], "status": state[c]["status"],
                       "predicted_bound_ms": {k: v * 1e3 for k, v in predicted_bound(
                           m, c[1] * P.to_dyn, P.s, a.lam, P.rho, P.dim, P.eta_f * P.to_dyn, P.v_ref, P.kin).items()},
                       "rungs": state[c]["rungs"]} for c in cs],
            "s_m": P.s, "h_m": 2 * P.s, "lambda_s": a.lam if m == "ours" else None, "rho": P.rho,
            "eta_f": P.eta_f if m in ("ours", "imm") else None, "seeds": P.seeds}
    return result, details


def print_table(P: Protocol, result, details, total: float) -> None:
    w, kin = 22, P.kin
    print()
    print(f"Table 3: maximum stable dt (ms), measured (paper) — {P.dim}D, s = {P.s} m; "
          + ("the viscosity numbers as ν in m²/s (material.viscosity_units: kinematic), as the paper's caption reads"
             if kin else "η in Pa s (the paper's caption says m²/s; here ρ = 1000 so ν = η/1000)"))
    label = {r: RANGE_LABEL[r].replace("η", "ν") if kin else RANGE_LABEL[r] for r in RANGES}
    print(f"{'solver':10s}" + "".join(f"{label[r]:>{w}s}" for r in RANGES))
    for m in P.methods:
        row = f"{LABEL[m]:10s}"
        for r in RANGES:
            cell = fmt_ms(result[m][r]) + ("*" if details[m][r]["timeout"] else "")
            row += f"{cell + ' (' + fmt_ms(PAPER[m][r]) + ')':>{w}s}"
        print(row)
    if P.args.descend:
        print("  descending search: a value is the largest rung found stable for every seed (smaller rungs not run); "
              "— = no rung stable; * = a rung timed out (budget) before any was found stable")
    else:
        print("  * = a later rung timed out (budget), value is the last stable rung; — = smallest rung unstable")
    print(f"  η used per range: {P.etas}; ladder top {P.ladder_ms[-1]:g} ms (a value equal to it means 'at least')")
    print("\nPredicted physics.md §B bound (ms) per cell, and why each cell stopped:")
    for m in P.methods:
        for r in RANGES:
            for c in details[m][r]["cells"]:
                pb = c["predicted_bound_ms"]
                terms = ", ".join(f"{k}={v:.3g}" for k, v in pb.items() if k != "predicted")
                print(f"  {LABEL[m]:9s} {'ν' if kin else 'η'}={c['nu_m2_s' if kin else 'eta_Pa_s']:<6g} measured "
                      f"{fmt_ms(c['max_dt_ms']):>5s}  predicted {pb['predicted']:.3g} ({terms})  [{c['status']}]")
    print(f"\ntotal {total:.0f} s")


def write_json(P: Protocol, result, details, total: float) -> None:
    a = P.args
    out = {m: {r: result[m][r] for r in RANGES} for m in P.methods}
    out["paper"] = {m: PAPER[m] for m in P.methods}
    out["details"] = details
    out["protocol"] = {"size": a.size, "reading": a.reading, "dim": P.dim, "block": P.n, "s": P.s, "h": 2 * P.s,
                       "drop": P.drop, "t_end": P.t_end, "seeds": P.seeds, "jitter": 0.05, "relaxed_start": True,
                       "ladder_ms": P.ladder_ms, "search": "descend" if a.descend else "climb",
                       "closed_box": a.closed_box, "etas": P.etas, "speed_bound": P.speed_bound, "lambda": a.lam,
                       "eta_f": P.eta_f, "rho": P.rho, "dtype": a.dtype, "device": str(P.device),
                       "threads": torch.get_num_threads(), "budget_s": P.budget, "seconds": total}
    Path(a.json).write_text(json.dumps(out, indent=1, default=float))
    print(f"wrote {a.json}")


def main(argv=None):
    ap = _parser()
    args = ap.parse_args(argv)
    P = Protocol(args, ap)
    P.header()
    P.relax()
    cells = {m: [(r, eta) for r in RANGES for eta in P.etas[r]] for m in P.methods}
    result, details = {}, {}
    t_all = time.perf_counter()
    for m in P.methods:
        tm = time.perf_counter()
        state = (descend if args.descend else climb)(P, m, cells[m])
        result[m], details[m] = summarise(P, m, cells[m], state)
        print(f"  {m}: {time.perf_counter() - tm:.0f} s", flush=True)
    total = time.perf_counter() - t_all
    print_table(P, result, details, total)
    if args.json:
        write_json(P, result, details, total)

if __name__ == "__main__":
    main()
