"""2D tank at rest: how still does hydrostatic water stay? torchsph ``dfsph_ev`` against SPlisHSPlasH (issue 9).

Scene (``configs/scenes/tank_rest_2d.yaml``): 0.5 m of water in a 0.8 m wide tank, r = 1 cm
(40 x 25 = 1000 fluid particles on the lattice on both sides), dt = 1 ms, 3 s, ρ = 1000 kg/m³,
η = 0.001 Pa s (ν = 1e-6 m²/s). Runs:

* (a) torchsph, lattice start, no settling;
* (b) torchsph with ``settle: {steps: N}`` (``--settle-steps``, default 3000; damped steps before
  t = 0, then the velocities are zeroed and the frames start);
* (c) SPlisHSPlasH 2.19 DFSPH on the same tank: Akinci 2012 walls (its own 2D surface sampling,
  one layer, the wall surface one spacing from the first fluid row as torchsph's first wall row),
  fixed dt 1 ms, density solve to a mean error of 0.05 % (torchsph ``max_volume_error 5e-4``),
  divergence solve 0.1 % (torchsph ``max_divergence_error 1e-3``), min 2 / max 100 iterations,
  "Standard" viscosity with ν = 1e-6 m²/s (its wall coefficient at its default 0), no XSPH. Its box
  is closed (a lid at y = 0.8 m, 0.3 m above the water). The worker reads every setting back from
  the running simulation (``settings`` in the JSON).

Unless ``--no-viscous``, the same two peers also run with ν = 0.01 m²/s (η = 10 Pa s): that is the
viscosity SPlisHSPlasH 2.19 falls back to (its "Standard viscosity" default) when the scene writes
``viscosity`` at its pre-2.19 place, as the earlier reference measurement (0.14 m/s at 1 s, 0.012 m/s
at 3 s) did; its maxError was then its default 0.01 %, not 0.05 %.

Figures: mean and max fluid speed at t = 0.5, 1, 2, 3 s; for (b) also the largest mean and the
largest max speed over the frames of the first second; the change of the fluid's centre of mass
height from t = 0 to the end (ΔCoM, mm: a fall is potential energy the motion can draw on,
g·|ΔCoM| per unit mass), the kinetic energy per unit mass ½⟨|v|²⟩ at the end over that, and run
times (s: torchsph settling + run; SPlisHSPlasH its stepping).

    python benchmarks/validation/tank_at_rest.py [--json out.json] [--threads 1] [--settle-steps 3000]
        [--no-splishsplash] [--no-viscous] [--sph-venv DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from benchmarks.lib import ROOT

SCENE = ROOT / "configs" / "scenes" / "tank_rest_2d.yaml"
TIMES = (0.5, 1.0, 2.0, 3.0)
R = 0.01
DT = 0.001
TANK = (0.8, 0.8)  # width, wall height
DEPTH = 0.5
ETA_WATER = 0.001  # Pa s
ETA_VISCOUS = 10.0  # Pa s: nu = 0.01 m^2/s, SPlisHSPlasH's default Standard viscosity
RHO0 = 1000.0


def _series_stats(frames: list, t_window: float = 1.0) -> dict:
    """Largest mean and max speed over the frames with 0 < t <= t_window."""
    sel = [f for f in frames if 0.0 < f[0] <= t_window + 1e-9]
    if not sel:
        return {}
    return {"window_s": t_window, "max_of_mean": max(f[1] for f in sel), "max_of_max": max(f[2] for f in sel)}


def _at(frames: list, times) -> dict:
    out = {}
    for t in times:
        f = min(frames, key=lambda f: abs(f[0] - t))
        if abs(f[0] - t) < 0.006:
            out[f"{t:g}"] = {"mean": f[1], "max": f[2], "t": f[0], "ke": f[4]}
    return out


def run_torchsph(overrides=(), settle_steps: int | None = None, dtype: str = "float32", t_end: float = 3.0,
                 label: str = "torchsph", scene=SCENE) -> dict:
    """One torchsph run of the tank with ``--set``-style ``overrides``; per-frame speeds and centre of mass."""
    import torch

    from torchsph.api import Simulator, load_config, run

    ov = list(overrides)
    if settle_steps:
        ov.append(f"settle.steps={int(settle_steps)}")
    ov.append(f"t_end={t_end}")
    cfg = load_config(scene, ov)
    t0 = time.perf_counter()
    sim = Simulator(cfg, dtype=getattr(torch, dtype))
    settle_s = time.perf_counter() - t0
    frames = []

    def on_frame(k, s):
        f = s.state.fluid
        sp = torch.linalg.vector_norm(f.v, dim=-1)
        frames.append((float(s.state.t), float(sp.mean()), float(sp.max()), float(f.x[:, 1].mean()),
                       float(0.5 * (sp * sp).mean())))

    res = run(sim, on_frame=on_frame, handle_signals=False)
    y0 = frames[0][3]
    c = cfg[0]
    return {"label": label, "solver": "torchsph", "overrides": ov, "dtype": dtype,
            "fluid_particles": int(sim.layout.fluid_counts[0]), "boundary_particles": int(sim.layout.boundary_counts[0]),
            "settle_steps": int(sim.settle_steps), "settle_s": settle_s if settle_steps else 0.0,
            "steps": res.steps, "run_s": res.seconds, "status": res.status[0],
            "speeds": _at(frames, TIMES), "first_second": _series_stats(frames),
            "com_change_mm": 1e3 * (frames[-1][3] - y0), "com_min_mm": 1e3 * (min(f[3] for f in frames) - y0),
            "viscosity_Pa_s": c.viscosity.eta,
            "series": [[round(f[0], 4), round(f[1], 5), round(f[2], 4)] for f in frames[::5]]}


def splishsplash_scene(nu: float = ETA_WATER / RHO0, **kw) -> dict:
    from benchmarks.lib import splishsplash as S

    # The wall surface (where SPlisHSPlasH puts its one layer of Akinci particles) at -r, W + r:
    # the first fluid row (r) one spacing from it, as torchsph's first wall row at -r.
    return S.scene_json(obj_path="tank.obj", r=R, dt=DT, fluid_blocks=[((-R, -R), (TANK[0] + R, DEPTH + R))],
                        rho0=RHO0, nu=nu, **kw)


def run_splishsplash(label: str = "SPlisHSPlasH", nu: float = ETA_WATER / RHO0, t_end: float = 3.0,
                     threads: int = 1, venv=None, scene: dict | None = None, wall_offset: float = 0.0, **kw) -> dict:
    """One SPlisHSPlasH run of the tank (``kw`` to :func:`benchmarks.lib.splishsplash.scene_json`)."""
    import numpy as np

    from benchmarks.lib import splishsplash as S

    sc = scene or splishsplash_scene(nu, **kw)
    lo, hi = -R - wall_offset, TANK[0] + R + wall_offset
    obj = S.box_obj((lo, -R - wall_offset, -0.5), (hi, TANK[1], 0.5))
    frame_times = [round(k * 0.01, 4) for k in range(int(round(t_end / 0.01)) + 1)]
    t0 = time.perf_counter()
    res = S.run_worker(sc, stop_at=t_end - 0.5 * DT, venv=venv or S.DEFAULT_VENV, threads=threads,
                       record_times=frame_times, files={"tank.obj": obj}, tag="sph_tank")
    wall = time.perf_counter() - t0
    frames = []
    for t, x, v in zip(res["t"], res["x"], res["v"]):
        s = np.linalg.norm(v, axis=1)
        frames.append((float(t), float(s.mean()), float(s.max()), float(x[:, 1].mean()), float(0.5 * (s * s).mean())))
    y0 = frames[0][3]
    its = res["its"]
    return {"label": label, "solver": "SPlisHSPlasH", "version": res.get("version"),
            "settings": S.effective_settings(res), "fluid_particles": res["fluid_particles"],
            "boundary_particles": res["boundary_particles"], "steps": res["steps"], "run_s": res["run_s"],
            "wall_s": wall, "status": "ok" if res["finite"] else "non-finite",
            "pressure_iterations": float(np.mean(its)), "pressure_iterations_first_steps": its[:5].tolist(),
            "speeds": _at(frames, TIMES), "first_second": _series_stats(frames),
            "com_change_mm": 1e3 * (frames[-1][3] - y0), "com_min_mm": 1e3 * (min(f[3] for f in frames) - y0),
            "series": [[round(f[0], 4), round(f[1], 5), round(f[2], 4)] for f in frames[::5]]}


def fmt_table(rows) -> str:
    hdr = ["run"] + [f"t={t:g}s mean/max" for t in TIMES] + ["ΔCoM mm", "KE/(g|ΔCoM|) 3s", "s"]
    out = [hdr]
    for r in rows:
        cells = [r["label"]]
        for t in TIMES:
            s = r["speeds"].get(f"{t:g}")
            cells.append("-" if s is None else f"{s['mean']:.4f} / {s['max']:.3f}")
        cells.append(f"{r['com_change_mm']:+.2f}")
        s3 = r["speeds"].get(f"{TIMES[-1]:g}")
        cells.append("-" if s3 is None or r["com_change_mm"] >= 0 else f"{s3['ke'] / (9.81e-3 * -r['com_change_mm']):.2f}")
        cells.append(f"{r['run_s'] + r.get('settle_s', 0.0):.1f}")
        out.append(cells)
    w = [max(len(row[k]) for row in out) for k in range(len(hdr))]
    lines = ["  ".join(c.ljust(w[k]) if k == 0 else c.rjust(w[k]) for k, c in enumerate(row)) for row in out]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1, help="torch / OpenMP threads (default 1)")
    ap.add_argument("--settle-steps", type=int, default=3000, help="steps of the settle block of run (b) (default 3000)")
    ap.add_argument("--t-end", type=float, default=3.0, help="simulated seconds (default 3)")
    ap.add_argument("--no-splishsplash", action="store_true", help="torchsph only")
    ap.add_argument("--no-viscous", action="store_true", help="skip the nu = 0.01 m^2/s pair of runs")
    ap.add_argument("--sph-venv", default=None, help="venv for pysplishsplash (default /tmp/sph_venv; created when missing)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures as one JSON object")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import warnings

    import torch

    warnings.filterwarnings("ignore", message="Sparse (CSR tensor support|invariant checks)")
    torch.set_num_threads(args.threads)
    T = args.t_end
    rows = [run_torchsph(label="(a) torchsph, lattice start", t_end=T),
            run_torchsph(label=f"(b) torchsph, settle {args.settle_steps} steps", settle_steps=args.settle_steps, t_end=T)]
    if not args.no_viscous:
        rows.append(run_torchsph([f"viscosity={ETA_VISCOUS}", f"phases.0.viscosity={ETA_VISCOUS}"],
                                 label="(a') torchsph, eta 10 Pa s", t_end=T))
    sph_error = None
    if not args.no_splishsplash:
        try:
            rows.append(run_splishsplash("(c) SPlisHSPlasH, nu 1e-6", t_end=T, threads=args.threads, venv=args.sph_venv))
            if not args.no_viscous:
                rows.append(run_splishsplash("(c') SPlisHSPlasH, nu 0.01 (its default)", nu=ETA_VISCOUS / RHO0,
                                             t_end=T, threads=args.threads, venv=args.sph_venv))
        except Exception as exc:  # noqa: BLE001 - reported in one line
            sph_error = str(exc)
            print(f"SPlisHSPlasH not measured: {exc}", flush=True)
    print(f"2D tank at rest: {rows[0]['fluid_particles']} fluid particles, r = {R} m, dt = {DT * 1e3:g} ms, water "
          f"{DEPTH} m deep in a {TANK[0]} m tank, lattice start, threads = {args.threads}")
    print(fmt_table(rows))
    b = rows[1]
    fs = b["first_second"]
    print(f"(b) over the frames of its first second: largest mean speed {fs['max_of_mean']:.4f} m/s, largest max speed "
          f"{fs['max_of_max']:.3f} m/s (settling took {b['settle_s']:.1f} s)")
    for r in rows:
        if r["solver"] == "SPlisHSPlasH":
            st = r["settings"]
            print(f"{r['label']}: ran with maxError {st['maxError_pct']:.3g} %, maxErrorV {st['maxErrorV_pct']:.3g} %, "
                  f"viscosityMethod {st['viscosityMethod']} nu {st['viscosity_nu']:.3g} m^2/s (boundary "
                  f"{st['viscosityBoundary']:g}), XSPH {st['xsph']:g}, boundary method {st['boundaryHandlingMethod']}; "
                  f"{r['boundary_particles']} wall particles; pressure iterations of its first steps "
                  f"{r['pressure_iterations_first_steps']}")
    if sph_error:
        print(f"SPlisHSPlasH: {sph_error}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"scene": str(SCENE.relative_to(ROOT)), "r": R, "dt": DT, "times": TIMES,
                                         "threads": args.threads, "torch_version": torch.__version__,
                                         "splishsplash_error": sph_error, "runs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
