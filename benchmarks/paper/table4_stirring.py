"""Table 4 of the paper: cost of stirring a high-viscosity-ratio mixture, ours vs IMM.

Scene (physics.md V3, 2D analogue of Fig. 11): an open-top tank 0.6 m × 0.5 m filled to 0.3 m, water
column (η = 0.01 Pa s, left half) | polymer column (10 Pa s, right half), ρ = 1000 for both, a
two-blade fan (one 0.26 m × 0.04 m polygon bar, Akinci volumes) rotating at 10 rad/s (tip speed
1.3 m/s) about the centre of the fluid, s = 0.01 m (≈ 1600 fluid particles; ``--size paper``:
s = 0.004 m, ≈ 10k). ``ours``: polymer viscosity through the conformation tensor (α0 = 0, so
η_s = η0 = η_max = 10, β0 = 0, λ = 6 ms), solvent η_f = 0.01, bonding network on, C_d0 = 0.6;
``imm``: phase viscosities μ = (0.01, 10) Pa s, constant C_d = 0.6. Both C_f = 0.015 (so that
α can mix at all). T = 0.3 s per run.

Each method's dt is its largest stable rung of a short ladder (0.1, 0.2, 0.5, 1, 1.5, 2, 3 ms;
stop at the first unstable rung; stability = the library's physics.md §B criteria for the whole run
(``torchsph.stability``, thresholds in the scene's ``solver.stability`` block, ``benchmarks.lib.scenes.stability``):
speed bound 2 × tip speed + 1.5 sqrt(2 g fill) + 1, max φ − 1 ≤ 0.05, the run averages of physics.md §B, C and α;
the energy criterion counts the work the fan does on the fluid) unless ``--dt-ours`` / ``--dt-imm``
fix it (then only that dt is run). The paper: IMM 0.1 ms, ours 1 ms.

Figures at each method's dt (from that run, after ``--warmup`` untimed steps):
* seconds per step (synchronised wall time of ``Simulator.step``, the library's ``PhaseTimers`` hook);
* viscosity-solver seconds per step — the phases the methods mark ``viscosity`` (IMM's phase
  viscosity; ours' solvent viscosity) and ``viscoelastic`` (ours' velocity gradient, rheology,
  conformation update, stress divergence), timed by the same hook;
* seconds per simulated second = s/step ÷ dt; speedup = IMM ÷ ours of that;
* mixing index M(T) = 1 − S(T), S = Var_V(α2)/(ᾱ2(1 − ᾱ2)), and phase-volume drift.

    python benchmarks/paper/table4_stirring.py [--json out.json] [--threads 1] [--device cpu]
        [--dtype float32] [--size small|paper] [--dt-ours 0.001] [--dt-imm 0.0001] [--t-end 0.5]
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

from benchmarks.lib import scenes as S
from torchsph.simulate import PhaseTimers

#: the "viscous solver" of Table 4: the viscosity phase (IMM's phase viscosity; ours' solvent viscosity and
#: gravity) and the viscoelastic phase (ours: velocity gradient, rheology, conformation, stress), as the
#: methods mark them (torchsph.simulate.PhaseTimers)
VISCOUS_PHASES = ("viscosity", "viscoelastic")

LADDER_MS = (0.1, 0.2, 0.5, 1.0, 1.5, 2.0, 3.0)
PAPER = {"imm": {"visc_s_per_step": 2.71e-5, "s_per_step": 0.009, "s_per_sim_s": 183.351, "dt_ms": 0.1},
         "ours": {"visc_s_per_step": 5.94e-5, "s_per_step": 0.106, "s_per_sim_s": 93.042, "dt_ms": 1.0},
         "speedup": 1.97, "particles": 318000}
def run_one(method, dt, args, device, dtype, geo, speed_bound):
    raw = S.stir_scene(method, dt=dt, t_end=args.t_end, max_speed=10 * speed_bound, speed_bound=speed_bound, **geo)
    sim = S.make_sim([raw], device, dtype)
    vol0 = S.phase_volumes(sim)[0]
    seg0 = S.segregation_index(sim)[0]
    n_steps = int(round(args.t_end / dt))
    warm = min(args.warmup, n_steps // 4)
    step_s = 0.0
    timed_steps = 0
    seg_trace = [(0.0, seg0)]
    trace_every = max(1, int(round(0.05 / dt)))
    timers = PhaseTimers(device, warmup=warm)

    def on_step(sim_, info):
        if sim_.steps % trace_every == 0:
            seg_trace.append((round(sim_.state.t, 6), S.segregation_index(sim_)[0]))

    last = [time.perf_counter()]

    def progress(k, total):
        if time.perf_counter() - last[0] > 15:
            last[0] = time.perf_counter()
            print(f"    {method} dt={dt * 1e3:g} ms: step {k}/{total}", flush=True)

    verd, info = S.run_batch(sim, dt, args.t_end, progress=progress, on_step=on_step, budget_s=args.budget_s,
                             hooks=[timers])
    per_step = timers.per_step()
    step_s, timed_steps = timers.seconds.get("step", 0.0), timers.timed_steps
    visc = {k: per_step.get(k, 0.0) for k in VISCOUS_PHASES}
    v = verd[0]
    seg = S.segregation_index(sim)[0]
    vol = S.phase_volumes(sim)[0]
    n = max(timed_steps, 1)
    return {"method": method, "dt_ms": dt * 1e3, "stable": v["stable"] and not info["timed_out"],
            "timed_out": info["timed_out"], "failed": v["failed"], "status": v["status"],
            "steps": info["steps"], "wall_s": info["seconds"], "fluid_particles": sim.layout.fluid_counts[0],
            "boundary_particles": sim.layout.boundary_counts[0],
            "s_per_step": step_s / n, "visc_s_per_step": sum(visc.values()),
            "visc_breakdown_s_per_step": visc,
            "s_per_sim_s": step_s / n / dt, "mixing_index_end": 1.0 - seg, "segregation_end": seg,
            "t_end_reached": sim.state.t, "mixing_trace": [(t, 1.0 - s_) for t, s_ in seg_trace],
            "phase_volume_rel_drift": [abs(a - b) / max(abs(b), 1e-30) for a, b in zip(vol, vol0)],
            "max_speed": v["max_speed"], "mean_volume_error": v["mean_volume_error"],
            "max_volume_error": v["max_volume_error"], "capped_steps": v["capped_steps"],
            "capped_fraction": v["capped_fraction"], "energy_ratio": v["energy_ratio"],
            "max_trace_C": v["max_trace_C"], "alpha_range": v["alpha_range"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    S.add_common_args(ap)
    ap.add_argument("--dt-ours", type=float, default=None, help="fix ours' dt (s) instead of the ladder")
    ap.add_argument("--dt-imm", type=float, default=None, help="fix IMM's dt (s) instead of the ladder")
    ap.add_argument("--t-end", type=float, default=0.3, help="simulated seconds per run")
    ap.add_argument("--warmup", type=int, default=20, help="untimed steps at the start of each run")
    ap.add_argument("--omega", type=float, default=10.0, help="fan speed, rad/s")
    ap.add_argument("--budget-s", type=float, default=240.0, help="wall-clock budget per run")
    args = ap.parse_args(argv)
    device, dtype = S.setup(args)
    paper = args.size == "paper"
    s = 0.004 if paper else 0.01
    geo = dict(s=s, omega=args.omega, C_f=0.015)
    blade, fill = 0.26, 0.3  # benchmarks.lib.scenes.stir_scene's default bar
    tip = args.omega * 0.5 * blade
    speed_bound = 2 * tip + 1.5 * math.sqrt(2 * S.G * fill) + 1.0
    print(f"Table 4 (stirring cost) — 2D analogue of Fig. 11 ({args.size}): s = {s} m, tank 0.6 x 0.5 m filled "
          f"to {fill} m, water 0.01 | polymer 10 Pa s, fan {blade} m at {args.omega:g} rad/s (tip {tip:.2f} m/s), "
          f"T = {args.t_end} s; {args.dtype} on {device}, {torch.get_num_threads()} thread(s); "
          f"speed bound {speed_bound:.2f} m/s")
    runs = {"ours": [], "imm": []}
    chosen = {}
    t_all = time.perf_counter()
    for m, fixed in (("ours", args.dt_ours), ("imm", args.dt_imm)):
        ladder = [fixed] if fixed else [x * 1e-3 for x in LADDER_MS]
        best = None
        for dt in ladder:
            r = run_one(m, dt, args, device, dtype, geo, speed_bound)
            runs[m].append(r)
            print(f"  {m:4s} dt={dt * 1e3:5g} ms  {'stable' if r['stable'] else 'UNSTABLE ' + ','.join(r['failed']) + (' timeout' if r['timed_out'] else '')}"
                  f"  {r['steps']} steps {r['wall_s']:.1f} s  {r['s_per_step'] * 1e3:.2f} ms/step  "
                  f"visc {r['visc_s_per_step'] * 1e3:.2f} ms/step  M(T)={r['mixing_index_end']:.3f}  "
                  f"max|v|={r['max_speed']:.2f}", flush=True)
            if r["stable"]:
                best = r
            else:
                break
        chosen[m] = best if best is not None else runs[m][-1]
        chosen[m]["is_stable_choice"] = best is not None
    total = time.perf_counter() - t_all
    o, i = chosen["ours"], chosen["imm"]
    speedup = i["s_per_sim_s"] / o["s_per_sim_s"] if o["s_per_sim_s"] > 0 else float("nan")

    print()
    print(f"Table 4: timings (measured; paper in brackets, {PAPER['particles'] // 1000}k particles, RTX 3070Ti) — "
          f"{o['fluid_particles']} fluid particles here")
    hdr = f"{'solver':8s}{'dt [ms]':>14s}{'visco solver / step [s]':>32s}{'one step [s]':>24s}{'1 s animation [s]':>26s}{'M(T)':>8s}"
    print(hdr)
    for lab, m, r in (("IMM", "imm", i), ("Ours", "ours", o)):
        p = PAPER[m]
        flag = "" if r["is_stable_choice"] else " (no stable rung)"
        print(f"{lab:8s}{r['dt_ms']:>8g} ({p['dt_ms']:g}){r['visc_s_per_step']:>20.3e} ({p['visc_s_per_step']:.2e})"
              f"{r['s_per_step']:>14.4f} ({p['s_per_step']:g}){r['s_per_sim_s']:>16.2f} ({p['s_per_sim_s']:g})"
              f"{r['mixing_index_end']:>8.3f}{flag}")
    print(f"speedup (IMM / ours, per simulated second): {speedup:.2f} (paper ×{PAPER['speedup']})")
    print(f"M(T) = 1 − S at T = {args.t_end} s; phase-volume drift ours {max(o['phase_volume_rel_drift']):.1e}, "
          f"IMM {max(i['phase_volume_rel_drift']):.1e}; total {total:.0f} s")
    if args.json:
        out = {"ours_s_per_sim_s": o["s_per_sim_s"], "imm_s_per_sim_s": i["s_per_sim_s"], "speedup": speedup,
               "ours_dt_ms": o["dt_ms"], "imm_dt_ms": i["dt_ms"],
               "ours_s_per_step": o["s_per_step"], "imm_s_per_step": i["s_per_step"],
               "ours_visc_s_per_step": o["visc_s_per_step"], "imm_visc_s_per_step": i["visc_s_per_step"],
               "ours_mixing_index": o["mixing_index_end"], "imm_mixing_index": i["mixing_index_end"],
               "paper": PAPER, "runs": runs,
               "setup": {"size": args.size, "s": s, "omega": args.omega, "t_end": args.t_end, "dtype": args.dtype,
                         "device": str(device), "threads": torch.get_num_threads(), "seconds": total,
                         "ladder_ms": LADDER_MS, "speed_bound": speed_bound}}
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
