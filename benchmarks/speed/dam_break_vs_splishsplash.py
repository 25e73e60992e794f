"""2D dam break: torchsph ``dfsph_ev`` (1 scene and a batch) against SPlisHSPlasH's DFSPH.

The same scene on both sides: tank 1.6 m x 1.0 m, water column 0.6 m x 0.6 m in the lower
left corner (74 x 74 = 5476 fluid particles on both sides), particle radius r = 0.004 m
(spacing 2r, support 4r), fixed dt = 0.5 ms, density solve to a mean error of 0.05 %
(torchsph ``max_volume_error = 5e-4``, SPlisHSPlasH ``maxError = 0.05`` %), divergence solve
0.1 %, min 2 / max 100 iterations, Akinci 2012 boundary particles, viscosity 0.01 Pa s
(ν = 1e-5 m²/s: torchsph explicit Laplacian, SPlisHSPlasH "Standard" with ν).

Both start at t = 0 (the column at rest, then collapsing); each side runs ``--warmup`` steps
untimed and then ``--steps`` timed steps. Figures: fluid particles, s/step, particle-steps/s
(**fluid particles only**, as SPlisHSPlasH counts them; the boundary counts are reported
separately), mean pressure / divergence iterations of the timed steps, and the surge-front
position x_max (and column height y_max) of the fluid at the end, as a check that both
sides simulate the same flow.

SPlisHSPlasH runs in a subprocess of its own venv (``--sph-venv``, created with
``python3 -m venv`` and ``pip install pysplishsplash`` when missing, reused otherwise), with
``LD_PRELOAD`` of the libGLdispatch / libGLX it bundles in ``pysplishsplash.libs`` (without it
the import segfaults here), ``OMP_NUM_THREADS = --threads``; its libraries never meet torch's
(the plumbing is ``benchmarks/lib/splishsplash.py``). Its tolerances and viscosity go in the
namespaced blocks SPlisHSPlasH 2.19 reads (``Configuration.DFSPH``, ``"Standard viscosity"``);
until issue 9 this script wrote them where 2.19 ignores them, so SPlisHSPlasH ran at its defaults
maxError 0.01 % and ν = 0.01 m²/s. The settings it ran with are read back (JSON
``splishsplash.settings``, and the last lines of the output).
Its stepping is timed inside that process from a per-step callback (``base.setTimeStepCB``),
so scene loading, boundary sampling and the first ``--warmup`` steps are excluded. If it
cannot be installed or run, one line says why (JSON ``splishsplash_error``) and the torchsph
figures are still reported.

``OMP_WAIT_POLICY`` defaults to PASSIVE for both sides (``--omp-wait-policy``, '' leaves the
environment alone): on this shared 2-core machine busy-waiting OpenMP threads make 2-thread
runs of either solver 5-50x slower whenever another process is running.

Three torchsph paths run by default (``--paths fused,eager,compiled``): ``fused`` (the default of
``torchsph run``: ``solver.pair_backend: fused``, the C++ pair passes of ``torchsph._ext``), ``eager`` (the
pure-PyTorch reference: ``pair_backend: reference``, ``compile: off``) and ``compiled`` (``compile: on``,
compiled during the untimed warm-up of its first repeat).

Every run is repeated ``--repeats`` times (default 5), interleaved (SPlisHSPlasH, then each torchsph path
and its batch, then the next repeat), so that load changes hit all of them alike; each figure is the median
over the repeats with its range [min, max], and the ratio to SPlisHSPlasH is taken within each repeat. Both
wall time and CPU time (``time.process_time`` of the process, all threads; for SPlisHSPlasH its worker's)
are reported: on a shared machine the CPU time is the steadier measure of the work done.

    python benchmarks/speed/dam_break_vs_splishsplash.py [--steps 100] [--warmup 20] [--batch 8] [--repeats 5]
        [--paths fused,eager,compiled] [--threads T] [--torchsph-boundary akinci|lattice] [--skin 0.25]
        [--sph-venv DIR] [--no-splishsplash] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from benchmarks.lib import splishsplash as S

# Scene constants shared by both sides.
R = 0.004
DT = 0.0005
TANK = (1.6, 1.0)
COLUMN = (0.6, 0.6)
RHO0 = 1000.0
ETA = 0.01  # Pa s
MAX_ERROR_PCT = 0.05  # mean density error, percent
MAX_ERROR_V_PCT = 0.1  # divergence error, percent


def torchsph_scene(boundary: str, skin: float, name: str = "00000", warm_start: bool = True,
                   path: str = "eager") -> dict:
    box = {"shape": "box", "min": [0.0, 0.0], "max": list(TANK), "open_top": True}
    if boundary == "akinci":
        box["volume"] = "akinci"
    return {
        "name": name,
        "dim": 2,
        "method": "dfsph_ev",
        "particle_radius": R,
        "dt": DT,
        "t_end": 1.0,
        "frame_dt": 0.01,
        "domain": {"min": [-0.1, -0.1], "max": [1.7, 1.6]},
        "solver": {"max_volume_error": MAX_ERROR_PCT / 100.0, "max_divergence_error": MAX_ERROR_V_PCT / 100.0,
                   "min_iterations": 2, "max_iterations": 100, "warm_start": warm_start,
                   "compile": "on" if path == "compiled" else "off",
                   "pair_backend": "fused" if path == "fused" else "reference"},
        "neighbors": {"skin": skin},
        "phases": [{"name": "water", "density": RHO0, "viscosity": ETA}],
        "viscosity": ETA,
        "boundaries": [box],
        "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": list(COLUMN)}],
    }


# ------------------------------------------------------------------------------------ torchsph
def run_torchsph(num_scenes: int, args, path: str = "eager") -> dict:
    import torch
    from torchsph.api import Simulator, load_config

    base = torchsph_scene(args.torchsph_boundary, args.skin, warm_start=not args.no_warm_start, path=path)
    raw = {"scenes": [dict(base, name=f"{k:05d}") for k in range(num_scenes)]} if num_scenes > 1 else base
    configs = load_config(raw)
    t0 = time.perf_counter()
    sim = Simulator(configs, device=args.device, dtype=torch.float32)
    init_s = time.perf_counter() - t0
    lay = sim.layout

    def sync():
        if sim.device.type == "cuda":
            torch.cuda.synchronize()

    t0 = time.perf_counter()
    for _ in range(args.warmup):
        sim.step(DT)
    sync()
    warmup_s = time.perf_counter() - t0  # includes the compile of the compiled path
    p_it = torch.zeros(sim.num_scenes, dtype=torch.float64, device=sim.device)
    d_it = torch.zeros_like(p_it)
    p_max = torch.zeros_like(p_it)
    t0 = time.perf_counter()
    c0 = time.process_time()
    for _ in range(args.steps):
        info = sim.step(DT)
        p_it += info.inc.iterations.double()
        p_max = torch.maximum(p_max, info.inc.iterations.double())
        if info.div is not None:
            d_it += info.div.iterations.double()
    sync()
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    nf = int(sum(lay.fluid_counts))
    nb = int(sum(lay.boundary_counts))
    x0 = sim.state.fluid.x[: lay.fluid_counts[0]].detach().cpu()
    status = sim.status()
    return {
        "scenes": sim.num_scenes,
        "fluid_particles": nf,
        "boundary_particles": nb,
        "steps": args.steps,
        "seconds": seconds,
        "s_per_step": seconds / args.steps,
        "cpu_s_per_step": cpu / args.steps,
        "psps": nf * args.steps / seconds,
        "cpu_psps": nf * args.steps / cpu,
        "psps_incl_boundary": (nf + nb) * args.steps / seconds,
        "pressure_iterations": float(p_it.mean()) / args.steps,
        "pressure_iterations_max": float(p_max.max()),
        "divergence_iterations": float(d_it.mean()) / args.steps,
        "x_max": float(x0[:, 0].max()),
        "y_max": float(x0[:, 1].max()),
        "t_end": (args.warmup + args.steps) * DT,
        "init_s": init_s,
        "warmup_s": warmup_s,
        "path": path,
        "pair_layout": sim.pairs.pair_layout,
        "neighbor_rebuilds": _rebuilds(sim),
        "status": status[0] if len(set(status)) == 1 else status,
    }


def _rebuilds(sim) -> int:
    """Neighbour-list builds so far (-1 if this torchsph version does not count them)."""
    for obj in (sim, getattr(getattr(sim, "pairs", None), "nlist", None)):
        n = getattr(obj, "rebuilds", None)
        if isinstance(n, int):
            return n
    return -1


# ------------------------------------------------------------------------------- SPlisHSPlasH
def splishsplash_scene(obj_path: str) -> dict:
    """The dam break as a SPlisHSPlasH scene: DFSPH, fixed dt, Akinci boundary, 2D cubic kernel.

    The fluid block [0, 0.6]² holds 74 x 74 particles from 0.008 to 0.592 (start + 2r ..), as
    torchsph places them; the wall surface at 0 is one spacing from the first fluid row.
    """
    return S.scene_json(obj_path=obj_path, r=R, dt=DT, fluid_blocks=[((0.0, 0.0), COLUMN)], rho0=RHO0, nu=ETA / RHO0,
                        viscosity_method="standard", max_error_pct=MAX_ERROR_PCT, max_error_v_pct=MAX_ERROR_V_PCT,
                        min_iterations=2, max_iterations=100, max_iterations_v=100)


def run_splishsplash(args) -> dict:
    import numpy as np

    t_end = (args.warmup + args.steps) * DT
    res = S.run_worker(splishsplash_scene("tank.obj"), stop_at=(args.warmup + args.steps - 0.5) * DT,
                       venv=args.sph_venv, python=args.sph_python, threads=args.threads,
                       wait_policy=args.omp_wait_policy, record_times=[t_end], timeout=args.sph_timeout,
                       files={"tank.obj": S.box_obj((0.0, 0.0, -0.5), (TANK[0], TANK[1], 0.5))}, tag="sph_dambreak")
    stamps, its, itsv = res["stamps"], res["its"], res["itsv"]
    cpu = res.get("cpu_stamps")
    x = res["x"][-1]
    n, nb = res["fluid_particles"], res["boundary_particles"]
    done = len(stamps)
    w = min(args.warmup, done - 1)
    start = stamps[w - 1] if w > 0 else res["run_start"]
    timed = done - w
    sec = float(stamps[-1] - start)
    cpu_s = float(cpu[-1] - cpu[w - 1]) if cpu is not None and len(cpu) == done and w > 0 else None
    return {"fluid_particles": int(n), "boundary_particles": int(nb), "steps": timed, "seconds": sec,
            "s_per_step": sec / timed, "psps": n * timed / sec, "psps_incl_boundary": (n + nb) * timed / sec,
            "cpu_s_per_step": cpu_s / timed if cpu_s else None, "cpu_psps": n * timed / cpu_s if cpu_s else None,
            "pressure_iterations": float(np.mean(its[w:])), "pressure_iterations_max": int(max(its[w:])),
            "divergence_iterations": float(np.mean(itsv[w:])),
            "pressure_iterations_first_steps": its[:10].tolist(),
            "x_max": float(x[:, 0].max()), "y_max": float(x[:, 1].max()), "x_min": float(x[:, 0].min()),
            "t_end": res["t_end"], "init_s": res["init_s"], "warmup_s": float(start - res["run_start"]),
            "finite": res["finite"], "ld_preload": res["ld_preload"], "version": res.get("version"),
            "settings": S.effective_settings(res)}


# ------------------------------------------------------------------------------------- report
def _stats(vals) -> dict | None:
    """Median and range of a list of numbers (None entries dropped)."""
    v = sorted(x for x in vals if x is not None)
    if not v:
        return None
    return {"median": v[len(v) // 2] if len(v) % 2 else 0.5 * (v[len(v) // 2 - 1] + v[len(v) // 2]),
            "min": v[0], "max": v[-1], "n": len(v)}


def _fmt(st, scale=1.0, digits=2) -> str:
    if st is None:
        return "-"
    return f"{scale * st['median']:.{digits}f} [{scale * st['min']:.{digits}f}, {scale * st['max']:.{digits}f}]"


def _aggregate(label: str, runs: list, sph_runs: list | None) -> dict:
    """One row of the table: the median run's figures plus medians and ranges over the repeats (ratios to
    SPlisHSPlasH within each repeat)."""
    wall = _stats([r["s_per_step"] for r in runs])
    cpu = _stats([r.get("cpu_s_per_step") for r in runs])
    mid = sorted(runs, key=lambda r: r["s_per_step"])[len(runs) // 2]
    row = dict(mid, label=label, repeats=len(runs), ms_per_step=_stats([1e3 * r["s_per_step"] for r in runs]),
               cpu_ms_per_step=_stats([1e3 * r["cpu_s_per_step"] for r in runs if r.get("cpu_s_per_step")]),
               s_per_step_stats=wall, cpu_s_per_step_stats=cpu)
    if sph_runs:
        row["ratio_stats"] = _stats([r["psps"] / s["psps"] for r, s in zip(runs, sph_runs)])
        row["cpu_ratio_stats"] = _stats([r["cpu_psps"] / s["cpu_psps"] for r, s in zip(runs, sph_runs)
                                         if r.get("cpu_psps") and s.get("cpu_psps")])
        row["ratio"] = row["ratio_stats"]["median"]
        row["cpu_ratio"] = row["cpu_ratio_stats"]["median"] if row["cpu_ratio_stats"] else None
    return row


def _fmt_table(rows) -> str:
    hdr = ["solver", "fluid", "bnd", "ms/step wall", "ms/step CPU", "M psps", "vs SPlisH wall", "vs SPlisH CPU",
           "p-iter", "div-iter", "x_max", "y_max"]
    out = [hdr]
    for r in rows:
        out.append([r["label"], str(r["fluid_particles"]), str(r["boundary_particles"]), _fmt(r["ms_per_step"]),
                    _fmt(r.get("cpu_ms_per_step")), f"{r['psps'] / 1e6:.3f}", _fmt(r.get("ratio_stats"), digits=3),
                    _fmt(r.get("cpu_ratio_stats"), digits=3), f"{r['pressure_iterations']:.2f}",
                    f"{r['divergence_iterations']:.2f}", f"{r['x_max']:.3f}", f"{r['y_max']:.3f}"])
    w = [max(len(row[k]) for row in out) for k in range(len(hdr))]
    lines = ["  ".join(c.rjust(w[k]) if k else c.ljust(w[k]) for k, c in enumerate(row)) for row in out]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


PATHS = ("fused", "eager", "compiled")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100,
                    help="timed steps per run (default 100: with the 20 warm-up steps, t = 0.01-0.06 s on both sides)")
    ap.add_argument("--warmup", type=int, default=20, help="untimed steps from t = 0 first (default 20)")
    ap.add_argument("--batch", type=int, default=8, help="scenes in the torchsph batch run (default 8; 0 skips)")
    ap.add_argument("--repeats", type=int, default=5, help="interleaved repeats of every run (default 5)")
    ap.add_argument("--threads", type=int, default=os.cpu_count(), help="torch / OpenMP threads (default: all cores)")
    ap.add_argument("--device", default="cpu", help="torchsph device (SPlisHSPlasH is CPU only)")
    ap.add_argument("--torchsph-boundary", choices=("akinci", "lattice"), default="akinci",
                    help="torchsph wall volumes: Akinci psi = 1/sum W (default, as SPlisHSPlasH) or lattice V_b = V0")
    ap.add_argument("--no-warm-start", action="store_true",
                    help="torchsph without the DFSPH warm start (SPlisHSPlasH warm-starts; torchsph's config "
                         "default is off, as in the IMM codes)")
    ap.add_argument("--skin", type=float, default=0.25,
                    help="torchsph neighbors.skin of the reference paths (Verlet skin / h; the config default 0.25; "
                         "0 = rebuild every step; the fused path rebuilds its cell list every step)")
    ap.add_argument("--sph-venv", default="/tmp/sph_venv", help="venv for pysplishsplash (created when missing)")
    ap.add_argument("--sph-python", default="python3", help="interpreter that creates --sph-venv")
    ap.add_argument("--sph-timeout", type=float, default=600.0, help="seconds allowed for the SPlisHSPlasH run")
    ap.add_argument("--no-splishsplash", action="store_true", help="torchsph figures only")
    ap.add_argument("--omp-wait-policy", default="PASSIVE",
                    help="OMP_WAIT_POLICY for both solvers (default PASSIVE; '' leaves the environment as is)")
    ap.add_argument("--paths", default=",".join(PATHS),
                    help="torchsph paths, comma-separated: fused (the C++ pair passes, the default path), eager "
                         "(the pure-PyTorch reference) and/or compiled (solver.compile on; its compile falls in the "
                         "untimed warm-up)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures as one JSON object")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.warmup < 1 or args.batch < 0 or args.threads < 1 or args.repeats < 1:
        ap.error("need --steps >= 1, --warmup >= 1, --batch >= 0, --threads >= 1, --repeats >= 1")
    paths = [p for p in args.paths.split(",") if p]
    if not paths or any(p not in PATHS for p in paths):
        ap.error(f"--paths: comma-separated {'/'.join(PATHS)}, got {args.paths!r}")

    if args.omp_wait_policy:
        os.environ["OMP_WAIT_POLICY"] = args.omp_wait_policy  # before torch (and its OpenMP) loads
    import warnings

    import torch

    warnings.filterwarnings("ignore", message="Sparse (CSR tensor support|invariant checks)")
    torch.set_num_threads(args.threads)
    load0 = os.getloadavg()

    result = {"dt": DT, "steps": args.steps, "warmup": args.warmup, "threads": args.threads, "repeats": args.repeats,
              "device": args.device, "torchsph_boundary": args.torchsph_boundary, "skin": args.skin,
              "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", ""), "psps_counts": "fluid particles only",
              "scene": {"tank": list(TANK), "column": list(COLUMN), "particle_radius": R, "max_error_pct": MAX_ERROR_PCT,
                        "max_error_v_pct": MAX_ERROR_V_PCT, "viscosity_Pa_s": ETA},
              "torch_version": torch.__version__}

    sph_runs, sph_error = [], None
    x1 = {p: [] for p in paths}
    bat = {p: [] for p in paths}
    loads = []
    for rep in range(args.repeats):
        if not args.no_splishsplash and sph_error is None:
            try:
                sph_runs.append(run_splishsplash(args))
            except Exception as exc:  # noqa: BLE001 - any failure is reported in one line
                sph_error = str(exc)
                print(f"SPlisHSPlasH not measured: {exc}", flush=True)
        for path in paths:
            x1[path].append(run_torchsph(1, args, path))
            if args.batch > 0:
                bat[path].append(run_torchsph(args.batch, args, path))
        loads.append(os.getloadavg()[0])
        print(f"repeat {rep + 1}/{args.repeats} done (load {loads[-1]:.2f})", flush=True)
    if args.no_splishsplash:
        sph_error = "skipped (--no-splishsplash)"
    sph_ok = sph_runs if len(sph_runs) == args.repeats else None

    rows, runs = [], {}
    for path in paths:
        one = _aggregate(f"torchsph dfsph_ev x1 {path}", x1[path], sph_ok)
        rows.append(one)
        b = _aggregate(f"torchsph dfsph_ev x{args.batch} {path}", bat[path], sph_ok) if args.batch > 0 else None
        if b:
            rows.append(b)
        runs[path] = (one, b)
    sph = None
    if sph_ok:
        sph = _aggregate("SPlisHSPlasH DFSPH x1", sph_runs, None)
        sph["ratio_stats"] = sph["cpu_ratio_stats"] = {"median": 1.0, "min": 1.0, "max": 1.0, "n": len(sph_runs)}
        rows.append(sph)
    ts1, tsb = runs[paths[0]]

    def strip(r):
        return None if r is None else {k: v for k, v in r.items() if k != "label"}

    result.update({
        "num_fluid_particles": ts1["fluid_particles"],
        "torchsph_psps": ts1["psps"],
        "torchsph_batch8_psps": tsb["psps"] if tsb else None,
        "batch": args.batch,
        "splishsplash_psps": sph["psps"] if sph else None,
        "ratio": ts1.get("ratio"),
        "cpu_ratio": ts1.get("cpu_ratio"),
        "ratio_batch8": tsb.get("ratio") if tsb else None,
        "torchsph": strip(ts1),
        "torchsph_batch": strip(tsb),
        "splishsplash": strip(sph),
        "splishsplash_error": sph_error,
        "paths": {p: {"x1": strip(o), "batch": strip(b)} for p, (o, b) in runs.items()},
        "loadavg_before": list(load0),
        "loadavg_after": list(os.getloadavg()),
        "loadavg_per_repeat": loads,
    })

    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2, default=float))
    t_end = (args.warmup + args.steps) * DT
    print(f"2D dam break, {ts1['fluid_particles']} fluid particles per scene, r = {R}, dt = {DT * 1e3:g} ms, "
          f"{args.warmup} warm-up + {args.steps} timed steps (t_end = {t_end:.3f} s), threads = {args.threads}, "
          f"OMP_WAIT_POLICY = {result['omp_wait_policy'] or '(unset)'}, torchsph walls: {args.torchsph_boundary}, "
          f"skin = {args.skin}, warm start = {not args.no_warm_start}; median [min, max] of {args.repeats} "
          "interleaved repeats")
    print(_fmt_table(rows))
    print("psps = fluid particles x steps / s (boundary particles not counted); x_max / y_max: fluid front and "
          "height of scene 0 at t_end; CPU = process CPU time (the steadier figure on a shared machine)")
    if sph:
        print(f"SPlisHSPlasH {sph.get('version', '?')}: pressure iterations of the first steps "
              f"{sph['pressure_iterations_first_steps']}; setup + boundary sampling + warm-up "
              f"{sph['init_s'] + sph['warmup_s']:.2f} s (not timed)")
        st = sph["settings"]
        print(f"SPlisHSPlasH ran with maxError {st['maxError_pct']:.3g} %, maxErrorV {st['maxErrorV_pct']:.3g} %, "
              f"viscosityMethod {st['viscosityMethod']}, nu {st['viscosity_nu']:.3g} m^2/s")
    else:
        print(f"SPlisHSPlasH: {sph_error}")
    print(f"load average before/after: {load0[0]:.2f} / {result['loadavg_after'][0]:.2f} "
          f"(other processes share the {os.cpu_count()} cores: timings vary run to run)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
