"""Datagen's case: 64 small dam breaks of 900 fluid particles in one torchsph batch, against SPlisHSPlasH run as
2 processes on both cores (issue 23, item 5).

The scene (both sides): a 0.3 m x 0.3 m water column (30 x 30 = 900 fluid particles, r = 0.005 m) in an open
0.8 m x 0.5 m tank with Akinci boundary particles, ``dfsph_ev`` / DFSPH, fixed dt = 0.5 ms, density solve to a
mean error of 0.05 %, divergence 0.1 %, min 2 / max 100 iterations, ν = 1e-5 m²/s, warm start: the small version
of ``benchmarks/speed/dam_break_vs_splishsplash.py``'s dam break.

* torchsph: the 64 scenes in one batch (``--scenes``), the default fused path (``solver.pair_backend: fused``) and,
  with ``--paths``, the eager reference; at 1 thread and at ``--threads`` (default 2: both cores).
* SPlisHSPlasH: what a user with 2 cores would do — 2 processes at once, each at 1 thread, each stepping one of
  the (identical) scenes; the throughput of the pair is the sum of the two processes' particle-steps per second
  of stepping (scene loading and boundary sampling excluded, as on the torchsph side), which is what 2 processes
  working through the 64 scenes sustain.

Each run repeats ``--repeats`` times interleaved (SPlisHSPlasH pair, then the torchsph runs); figures are the
median and range [min, max]; wall time is what a user waits for, CPU time (torchsph: the process; SPlisHSPlasH: the
two workers) the steadier measure on a shared machine. SPlisHSPlasH's settings are read back from the simulation.

    python benchmarks/speed/batch_vs_splishsplash.py [--scenes 64] [--steps 60] [--warmup 20] [--repeats 5]
        [--threads 2] [--paths fused,eager] [--torchsph-boundary akinci|lattice] [--sph-venv DIR] [--no-splishsplash] [--json out.json]
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import sys
import time
from pathlib import Path

from benchmarks.lib import splishsplash as S
from benchmarks.speed.dam_break_vs_splishsplash import _stats

R = 0.005
DT = 0.0005
TANK = (0.8, 0.5)
COLUMN = (0.3, 0.3)
NU = 1e-5


def torchsph_scene(name: str, path: str, boundary: str = "akinci") -> dict:
    walls = {"shape": "box", "min": [0.0, 0.0], "max": list(TANK), "open_top": True}
    if boundary == "akinci":
        walls["volume"] = "akinci"
    return {"name": name, "dim": 2, "method": "dfsph_ev", "particle_radius": R, "dt": DT, "t_end": 1.0,
            "frame_dt": 0.01, "domain": {"min": [-0.1, -0.1], "max": [TANK[0] + 0.1, TANK[1] + 0.5]},
            "solver": {"max_volume_error": 5e-4, "max_divergence_error": 1e-3, "min_iterations": 2,
                       "max_iterations": 100, "warm_start": True, "compile": "off",
                       "pair_backend": "fused" if path == "fused" else "reference"},
            "phases": [{"name": "water", "density": 1000.0, "viscosity": NU * 1000.0}], "viscosity": NU * 1000.0,
            "boundaries": [walls],
            "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": list(COLUMN)}]}


def run_torchsph(args, path: str, threads: int) -> dict:
    import torch
    from torchsph.api import Simulator, load_config

    torch.set_num_threads(threads)
    configs = load_config({"scenes": [torchsph_scene(f"{k:05d}", path, args.torchsph_boundary)
                                      for k in range(args.scenes)]})
    sim = Simulator(configs, dtype=torch.float32)
    for _ in range(args.warmup):
        sim.step(DT)
    its = 0.0
    t, c = time.perf_counter(), time.process_time()
    for _ in range(args.steps):
        its += float(sim.step(DT).inc.iterations.double().mean())
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    nf = int(sum(sim.layout.fluid_counts))
    return {"path": path, "threads": threads, "fluid_particles": nf,
            "boundary_particles": int(sum(sim.layout.boundary_counts)), "s_per_step": wall / args.steps,
            "cpu_s_per_step": cpu / args.steps, "psps": nf * args.steps / wall, "cpu_psps": nf * args.steps / cpu,
            "pressure_iterations": its / args.steps, "status": sorted(set(sim.status()))}


def splishsplash_scene() -> dict:
    return S.scene_json(obj_path="tank.obj", r=R, dt=DT, fluid_blocks=[((0.0, 0.0), COLUMN)], rho0=1000.0, nu=NU,
                        viscosity_method="standard", max_error_pct=0.05, max_error_v_pct=0.1, min_iterations=2,
                        max_iterations=100, max_iterations_v=100)


def _one_sph(args, k: int) -> dict:
    res = S.run_worker(splishsplash_scene(), stop_at=(args.warmup + args.steps - 0.5) * DT, venv=args.sph_venv,
                       threads=1, timeout=args.sph_timeout, tag=f"sph_batch{k}",
                       files={"tank.obj": S.box_obj((0.0, 0.0, -0.5), (TANK[0], TANK[1], 0.5))})
    stamps, cpu = res["stamps"], res.get("cpu_stamps")
    w = args.warmup
    timed = len(stamps) - w
    wall = float(stamps[-1] - stamps[w - 1])
    cpu_s = float(cpu[-1] - cpu[w - 1]) if cpu is not None and len(cpu) == len(stamps) else None
    n = int(res["fluid_particles"])
    return {"fluid_particles": n, "boundary_particles": int(res["boundary_particles"]), "steps": timed,
            "psps": n * timed / wall, "cpu_psps": n * timed / cpu_s if cpu_s else None,
            "s_per_step": wall / timed, "pressure_iterations": float(sum(res["its"][w:]) / timed),
            "settings": S.effective_settings(res), "version": res.get("version")}


def run_splishsplash_pair(args) -> dict:
    """Two SPlisHSPlasH processes at once (1 thread each): their summed particle-steps/s of stepping."""
    with cf.ThreadPoolExecutor(max_workers=2) as ex:
        pair = list(ex.map(lambda k: _one_sph(args, k), range(2)))
    return {"processes": pair, "psps": sum(p["psps"] for p in pair),
            "cpu_psps": sum(p["cpu_psps"] for p in pair) if all(p["cpu_psps"] for p in pair) else None,
            "fluid_particles": pair[0]["fluid_particles"], "settings": pair[0]["settings"],
            "version": pair[0]["version"], "pressure_iterations": pair[0]["pressure_iterations"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=64)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2, help="the torchsph run on both cores (a 1-thread run is added)")
    ap.add_argument("--torchsph-boundary", choices=("akinci", "lattice"), default="akinci",
                    help="torchsph wall volumes (SPlisHSPlasH: Akinci); at r = 5 mm torchsph's Akinci walls leave a "
                         "density-error floor near the 0.05 %% tolerance (96 pressure iterations per step)")
    ap.add_argument("--paths", default="fused", help="torchsph paths: fused and/or eager (the reference)")
    ap.add_argument("--sph-venv", default=S.DEFAULT_VENV)
    ap.add_argument("--sph-timeout", type=float, default=600.0)
    ap.add_argument("--no-splishsplash", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if min(args.scenes, args.steps, args.warmup, args.repeats, args.threads) < 1:
        ap.error("--scenes, --steps, --warmup, --repeats and --threads must be >= 1")
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    paths = [p for p in args.paths.split(",") if p]
    runs = [(p, t) for p in paths for t in sorted({1, args.threads})]
    tor = {r: [] for r in runs}
    sph, sph_error, loads = [], None, []
    for rep in range(args.repeats):
        if not args.no_splishsplash and sph_error is None:
            try:
                sph.append(run_splishsplash_pair(args))
            except Exception as exc:  # noqa: BLE001 - reported in one line
                sph_error = str(exc)
                print(f"SPlisHSPlasH not measured: {exc}", flush=True)
        for p, t in runs:
            tor[(p, t)].append(run_torchsph(args, p, t))
        loads.append(os.getloadavg()[0])
        print(f"repeat {rep + 1}/{args.repeats} done (load {loads[-1]:.2f})", flush=True)
    sph_ok = sph if len(sph) == args.repeats else None
    out = {"scenes": args.scenes, "torchsph_boundary": args.torchsph_boundary, "steps": args.steps, "warmup": args.warmup, "repeats": args.repeats,
           "dt": DT, "particle_radius": R, "loadavg_per_repeat": loads, "splishsplash_error": sph_error, "torchsph": {}}
    print(f"{args.scenes} scenes x 900 fluid particles, {args.warmup} + {args.steps} steps of {DT * 1e3:g} ms; "
          f"median [min, max] of {args.repeats} interleaved repeats; M fluid particle-steps/s")
    if sph_ok:
        out["splishsplash"] = {"psps": _stats([s["psps"] for s in sph_ok]),
                               "cpu_psps": _stats([s["cpu_psps"] for s in sph_ok]), "runs": sph_ok}
        st = sph_ok[0]["settings"]
        print(f"SPlisHSPlasH {sph_ok[0]['version']} x 2 processes, {sph_ok[0]['pressure_iterations']:.1f} pressure "
              f"iterations per step: wall {_fmt_m(out['splishsplash']['psps'])}, "
              f"CPU {_fmt_m(out['splishsplash']['cpu_psps'])}; maxError {st['maxError_pct']:.3g} %, maxErrorV "
              f"{st['maxErrorV_pct']:.3g} %, viscosityMethod {st['viscosityMethod']}, nu {st['viscosity_nu']:.3g}")
    for (p, t), rs in tor.items():
        row = {"psps": _stats([r["psps"] for r in rs]), "cpu_psps": _stats([r["cpu_psps"] for r in rs]), "runs": rs}
        if sph_ok:
            row["ratio"] = _stats([r["psps"] / s["psps"] for r, s in zip(rs, sph_ok)])
            row["cpu_ratio"] = _stats([r["cpu_psps"] / s["cpu_psps"] for r, s in zip(rs, sph_ok) if s["cpu_psps"]])
        out["torchsph"][f"{p}/{t}"] = row
        extra = f"; vs SPlisHSPlasH x2: wall {_fmt_r(row['ratio'])}, CPU {_fmt_r(row['cpu_ratio'])}" if sph_ok else ""
        print(f"torchsph {p} ({args.torchsph_boundary} walls) {rs[0]['fluid_particles']} + "
              f"{rs[0]['boundary_particles']} particles, {t} thread(s), {rs[0]['pressure_iterations']:.1f} pressure "
              f"iterations per step: wall {_fmt_m(row['psps'])}, CPU {_fmt_m(row['cpu_psps'])}{extra}")
    if sph_error:
        print(f"SPlisHSPlasH: {sph_error}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1, default=float))
    return 0


def _fmt_m(st) -> str:
    return "-" if st is None else f"{st['median'] / 1e6:.3f} [{st['min'] / 1e6:.3f}, {st['max'] / 1e6:.3f}]"


def _fmt_r(st) -> str:
    return "-" if st is None else f"{st['median']:.2f} [{st['min']:.2f}, {st['max']:.2f}]"


if __name__ == "__main__":
    sys.exit(main())
