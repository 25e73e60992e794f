"""Solver throughput and memory: particle-steps/s, bytes per particle, calls and time per phase (issue 12).

Cases are dam breaks (a water column collapsing in a tank, the scene of
``benchmarks/speed/dam_break_vs_splishsplash.py``) at several sizes, 2D and 3D, for ``dfsph_ev`` and ``ours``
(α = 0.5/0.5 of two phases), one scene and batched (8 copies of a scene; 64 small 900-particle scenes).
Each case runs in a subprocess of its own, once per path:

* ``fused`` — ``solver.pair_backend: fused`` (the default of ``torchsph run``: the C++ pair passes of
  ``torchsph._ext``, a cell list per step, the Jacobi solves in one op each);
* ``eager`` — ``pair_backend: reference``, ``solver.compile: off`` (the pure-PyTorch reference path; pair layout
  ``edges``, CSR pressure sums);
* ``compiled`` — ``solver.compile: on`` (torch.compile of the step's phases; pair layout ``dense``).

All paths of a case are built in the same process and stepped in alternation (``--rounds`` rounds of
``--steps`` steps after ``--warmup`` steps, default 5 rounds), so their ratios are measured under the same
load; each figure is the median over the rounds with its range [min, max], in wall time and in process CPU
time (the steadier figure on a shared machine). Reported per case and path: fluid and wall particles,
ms/step, M particle-steps/s (fluid particles, as SPlisHSPlasH counts; and fluid + wall), the mean
pressure iterations per step, calls per step (torch.profiler over a few steps: top-level aten ops plus
compiled-graph calls; on CUDA also kernel launches), time per phase (neighbours, precompute, divergence,
viscosity, viscoelastic, incompressibility, transport; :class:`torchsph.simulate.PhaseTimers`) and the
compile time (the first steps' wall time above steady stepping).

Memory: a separate subprocess per size and path steps the scene (compiling it), then resets the peak
mark and reports the peak of three more steps: peak RSS (CPU, VmHWM) or peak allocated memory (CUDA).
The slope of that peak against the particle count (fluid + wall, least squares over the sizes) is the
bytes per particle; constants (the interpreter, torch, compiled code) drop out of the slope.

The thread count is printed and set for torch (``--threads``, default 1); ``OMP_WAIT_POLICY`` defaults to
PASSIVE (busy-waiting OpenMP threads distort a shared machine). ``--quick`` runs tiny sizes and a few
steps (the dry mode of ``benchmarks/speed/gpu.sh`` on a machine without CUDA).

    python benchmarks/speed/throughput.py [--device cpu] [--threads 1] [--methods dfsph_ev,ours]
        [--paths fused,eager,compiled] [--quick] [--no-memory | --memory-only] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.lib import ROOT

#: 2D: fluid particles per side of the 0.6 m x 0.6 m column; 3D: per side of the 0.4 m cube.
SIZES = {"2d": [36, 74, 150], "3d": [16, 26, 34]}
QUICK_SIZES = {"2d": [12, 20], "3d": [6, 8]}
PHASES = ("neighbours", "precompute", "divergence", "viscosity", "viscoelastic", "incompressibility", "transport")


def dam_break(dim: int, n: int, method: str, path: str, name: str = "00000") -> dict:
    """A dam break of n x n (2D) or n x n x n (3D) fluid particles on a lattice of spacing 2r."""
    if dim == 2:
        col, tank = 0.6, [1.6, 1.0]
    else:
        col, tank = 0.4, [1.0, 0.6, 0.4]
    r = col / (2 * n)
    raw = {
        "name": name, "dim": dim, "method": method, "particle_radius": r, "dt": 2.5e-4 if dim == 3 else 5e-4,
        "t_end": 1.0, "frame_dt": 0.01,
        "domain": {"min": [-0.1, -0.1], "max": [1.7, 1.6]},
        "solver": {"max_volume_error": 5e-4, "max_divergence_error": 1e-3, "min_iterations": 2,
                   "max_iterations": 100, "warm_start": True, "compile": "on" if path == "compiled" else "off",
                   "pair_backend": "fused" if path == "fused" else "reference", "stability": {"enabled": True}},
        "viscosity": 0.01,
        "boundaries": [{"shape": "box", "min": [0.0] * dim, "max": tank, "open_top": True}],
        "fluids": [{"shape": "box", "min": [0.0] * dim, "max": [col] * dim}],
    }
    if dim == 3:
        raw["gravity"] = [0.0, -9.81, 0.0]
        raw["domain"] = {"min": [-0.1, -0.1, -0.1], "max": [1.1, 1.2, 0.5]}
    if method in ("ours", "imm"):
        raw["phases"] = [{"name": "water", "density": 1000.0, "viscosity": 0.01},
                         {"name": "polymer", "density": 1000.0, "viscosity": 0.01}]
        raw["fluids"][0]["alpha"] = [0.5, 0.5]
        raw["material"] = {"C_d0": 0.5, "eta0": 0.05, "eta_max": 0.1, "relaxation_time": 0.05}
    else:
        raw["phases"] = [{"name": "water", "density": 1000.0, "viscosity": 0.01}]
    return raw


def small_tank(method: str, path: str, name: str) -> dict:
    """30 x 30 = 900 fluid particles collapsing in a small tank (the 'many small scenes' case)."""
    raw = dam_break(2, 30, method, path, name)
    raw["boundaries"][0]["max"] = [1.0, 0.8]
    raw["domain"] = {"min": [-0.1, -0.1], "max": [1.1, 1.4]}
    return raw


# ----------------------------------------------------------------------------------- worker side
def _sync(device):
    import torch
    if device.type == "cuda":
        torch.cuda.synchronize()


def _calls_per_step(sim, steps: int) -> dict:
    """Top-level aten ops + compiled-graph calls per step, and CUDA kernel launches per step."""
    import torch
    from torch.profiler import ProfilerActivity, profile

    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if sim.device.type == "cuda" else [])
    with profile(activities=acts) as prof:
        for _ in range(steps):
            sim.step(sim.stable_dt())
        _sync(sim.device)
    ops = graphs = launches = 0
    for e in prof.events():
        if e.name.startswith("cudaLaunchKernel") or e.name.startswith("cuLaunchKernel"):
            launches += 1
        par = e.cpu_parent
        while par is not None and not (par.name.startswith("aten::") or "Compiled" in par.name):
            par = par.cpu_parent
        if par is not None:
            continue
        if e.name.startswith("aten::"):
            ops += 1
        elif e.name.startswith("Torch-Compiled Region"):
            graphs += 1
    out = {"aten_ops": ops / steps, "compiled_graphs": graphs / steps, "calls": (ops + graphs) / steps}
    if sim.device.type == "cuda":
        out["kernel_launches"] = launches / steps
    del torch
    return out


def _worker_speed(spec: dict) -> dict:
    import torch
    from torchsph.api import Simulator, load_config
    from torchsph.simulate import PhaseTimers

    torch.set_num_threads(spec["threads"])
    dev = torch.device(spec["device"])
    out = {"threads": torch.get_num_threads(), "paths": {}}
    sims = {}
    for path in spec["paths"]:
        raws = _case_raws(spec, path)
        t0 = time.perf_counter()
        sim = Simulator(load_config({"scenes": raws} if len(raws) > 1 else raws[0]), device=dev, dtype=torch.float32)
        first = []
        for _ in range(spec["warmup"]):
            t = time.perf_counter()
            sim.step(sim.stable_dt())
            _sync(dev)
            first.append(time.perf_counter() - t)
        sims[path] = sim
        out["paths"][path] = {"setup_s": time.perf_counter() - t0, "first_steps_s": first, "pair_layout":
                              sim.pairs.pair_layout, "compiled": sim.fuser.enabled}
    rounds = {p: [] for p in sims}
    cpu = {p: [] for p in sims}
    iters = {p: 0.0 for p in sims}
    for _ in range(spec["rounds"]):
        for p, sim in sims.items():
            _sync(dev)
            t, c = time.perf_counter(), time.process_time()
            for _ in range(spec["steps"]):
                info = sim.step(sim.stable_dt())
                iters[p] += float(info.inc.iterations.double().mean())
            _sync(dev)
            rounds[p].append((time.perf_counter() - t) / spec["steps"])
            cpu[p].append((time.process_time() - c) / spec["steps"])
    for p, sim in sims.items():
        lay = sim.layout
        nf, nb = int(sum(lay.fluid_counts)), int(sum(lay.boundary_counts))
        w, c = _median_range(rounds[p]), _median_range(cpu[p])
        s = w[0]
        r = out["paths"][p]
        r.update(fluid_particles=nf, wall_particles=nb, scenes=sim.num_scenes, ms_per_step=1e3 * s,
                 ms_per_step_range=[1e3 * w[1], 1e3 * w[2]], cpu_ms_per_step=1e3 * c[0],
                 cpu_ms_per_step_range=[1e3 * c[1], 1e3 * c[2]], ms_per_step_fastest=1e3 * w[1],
                 mpsps=nf / s / 1e6, mpsps_with_walls=(nf + nb) / s / 1e6, cpu_mpsps=nf / c[0] / 1e6,
                 pressure_iterations=iters[p] / (spec["rounds"] * spec["steps"]),
                 compile_s=max(0.0, sum(r["first_steps_s"][:3]) - 3 * w[1]), status=sorted(set(sim.status())))
        timers = PhaseTimers(device=dev)
        timers.on_start(sim)
        for _ in range(spec["steps"]):
            sim.step(sim.stable_dt())
            timers.on_step(sim, None)
        timers.on_end(sim)
        per = timers.per_step()
        r["phase_ms"] = {k: 1e3 * per[k] for k in PHASES if k in per}
        r["calls_per_step"] = _calls_per_step(sim, 3)
    return out


def _median_range(vals: list) -> tuple:
    """(median, min, max) of a list of numbers."""
    v = sorted(vals)
    n = len(v)
    med = v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])
    return med, v[0], v[-1]


def _worker_memory(spec: dict) -> dict:
    import torch
    from torchsph.api import Simulator, load_config

    torch.set_num_threads(spec["threads"])
    dev = torch.device(spec["device"])
    raws = _case_raws(spec, spec["paths"][0])
    cfg = load_config({"scenes": raws} if len(raws) > 1 else raws[0])
    sim = Simulator(cfg, device=dev, dtype=torch.float32)
    for _ in range(spec["warmup"]):  # compiles, fills the allocator's caches
        sim.step(sim.stable_dt())
    _sync(dev)
    # the peak of steady stepping: compile-time memory (a constant) must not enter the slope
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    else:
        _reset_peak_rss()
    for _ in range(3):
        sim.step(sim.stable_dt())
    _sync(dev)
    lay = sim.layout
    n = int(sum(lay.fluid_counts)) + int(sum(lay.boundary_counts))
    peak = torch.cuda.max_memory_allocated() if dev.type == "cuda" else _peak_rss()
    return {"particles": n, "peak_bytes": peak}


def _reset_peak_rss() -> None:
    """Reset the kernel's peak-RSS mark of this process (Linux: ``5 > /proc/self/clear_refs``)."""
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")


def _peak_rss() -> int:
    """Peak resident set size since the last reset, bytes (VmHWM)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _case_raws(spec: dict, path: str) -> list:
    if spec["case"] == "small":
        return [small_tank(spec["method"], path, f"{k:05d}") for k in range(spec["batch"])]
    return [dam_break(spec["dim"], spec["n"], spec["method"], path, f"{k:05d}") for k in range(spec["batch"])]


# ----------------------------------------------------------------------------------- driver side
def _run_worker(kind: str, spec: dict, timeout: float) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    env["OMP_NUM_THREADS"] = str(spec["threads"])
    cmd = [sys.executable, __file__, "--worker", kind, json.dumps(spec)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s"}
    if p.returncode != 0:
        tail = (p.stderr or p.stdout).strip().splitlines()[-3:]
        return {"error": f"exit {p.returncode}: " + " | ".join(tail)}
    return json.loads(p.stdout.strip().splitlines()[-1])


def _slope(points: list) -> float | None:
    """Least-squares slope of peak bytes against particles."""
    pts = [(p["particles"], p["peak_bytes"]) for p in points if "peak_bytes" in p]
    if len(pts) < 2:
        return None
    mx = sum(x for x, _ in pts) / len(pts)
    my = sum(y for _, y in pts) / len(pts)
    den = sum((x - mx) ** 2 for x, _ in pts)
    return sum((x - mx) * (y - my) for x, y in pts) / den if den else None


def cases(args) -> list:
    sizes = QUICK_SIZES if args.quick else SIZES
    out = []
    for method in args.methods:
        for dim in (2, 3):
            for n in sizes[f"{dim}d"]:
                out.append({"case": "dam_break", "dim": dim, "n": n, "method": method, "batch": 1})
        mid = sizes["2d"][1]
        out.append({"case": "dam_break", "dim": 2, "n": mid, "method": method, "batch": 8})
        out.append({"case": "small", "dim": 2, "n": 30, "method": method, "batch": 8 if args.quick else 64})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1, help="torch / OpenMP threads (default 1)")
    ap.add_argument("--methods", default="dfsph_ev,ours", type=lambda s: s.split(","))
    ap.add_argument("--paths", default="fused,eager,compiled", type=lambda s: s.split(","))
    ap.add_argument("--warmup", type=int, default=None, help="untimed steps first (default 20; quick 4)")
    ap.add_argument("--steps", type=int, default=None, help="steps per timed round (default 10; quick 2)")
    ap.add_argument("--rounds", type=int, default=None, help="timed rounds per path (default 5; quick 2)")
    ap.add_argument("--quick", action="store_true", help="tiny sizes and few steps (a dry run)")
    ap.add_argument("--no-memory", action="store_true", help="skip the memory subprocesses")
    ap.add_argument("--memory-only", action="store_true", help="only the memory subprocesses")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per subprocess")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--worker", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        kind, spec = args.worker[0], json.loads(args.worker[1])
        res = _worker_speed(spec) if kind == "speed" else _worker_memory(spec)
        print(json.dumps(res))
        return 0
    warm = args.warmup if args.warmup is not None else (4 if args.quick else 20)
    steps = args.steps if args.steps is not None else (2 if args.quick else 10)
    rounds = args.rounds if args.rounds is not None else (2 if args.quick else 5)
    print(f"torchsph throughput: device {args.device}, {args.threads} thread(s), OMP_WAIT_POLICY="
          f"{os.environ.get('OMP_WAIT_POLICY', 'PASSIVE')}, warmup {warm}, {rounds} interleaved rounds x {steps} "
          f"steps, median [min, max] of the rounds; load {os.getloadavg()[0]:.2f}", flush=True)
    results = {"device": args.device, "threads": args.threads, "cases": [], "memory": {},
               "loadavg_before": list(os.getloadavg())}
    for c in ([] if args.memory_only else cases(args)):
        spec = dict(c, device=args.device, threads=args.threads, paths=args.paths, warmup=warm, steps=steps,
                    rounds=rounds)
        res = _run_worker("speed", spec, args.timeout)
        results["cases"].append(dict(c, **res))
        label = f"{c['method']:8s} {c['dim']}D " + (f"{c['batch']}x900" if c["case"] == "small" else
                                                   f"n={c['n']:<4d} x{c['batch']}")
        if "error" in res:
            print(f"{label}: {res['error']}", flush=True)
            continue
        row = [label]
        for p, r in res["paths"].items():
            lo, hi = r["ms_per_step_range"]
            row.append(f"{p}: {r['fluid_particles']}+{r['wall_particles']} {r['ms_per_step']:.2f} [{lo:.2f}, {hi:.2f}] "
                       f"ms (CPU {r['cpu_ms_per_step']:.2f}) {r['mpsps']:.3f} Mps/s calls "
                       f"{r['calls_per_step']['calls']:.0f}")
        pp = res["paths"]
        for a in ("fused", "compiled"):
            if "eager" in pp and a in pp:
                row.append(f"{a}/eager speed {pp['eager']['ms_per_step'] / pp[a]['ms_per_step']:.2f}x (CPU "
                           f"{pp['eager']['cpu_ms_per_step'] / pp[a]['cpu_ms_per_step']:.2f}x)")
        print(" | ".join(row), flush=True)
    if not args.no_memory:
        sizes = QUICK_SIZES if args.quick else SIZES
        for method in args.methods:
            for dim in (2, 3):
                for path in args.paths:
                    pts = []
                    for n in sizes[f"{dim}d"]:
                        spec = {"case": "dam_break", "dim": dim, "n": n, "method": method, "batch": 1,
                                "device": args.device, "threads": args.threads, "paths": [path], "warmup": warm}
                        pts.append(_run_worker("memory", spec, args.timeout))
                    slope = _slope(pts)
                    key = f"{method}/{dim}d/{path}"
                    results["memory"][key] = {"points": pts, "bytes_per_particle": slope}
                    print(f"memory {key}: " + (f"{slope / 1024:.2f} KB per particle (fluid + wall)" if slope
                                               else "n/a") + f"  {pts}", flush=True)
    results["loadavg_after"] = list(os.getloadavg())
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
