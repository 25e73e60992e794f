"""Martin & Moyce (1952) dam-break surge front: torchsph ``dfsph_ev`` (and SPlisHSPlasH) against the experiment.

Scene (``configs/scenes/dam_break_martin_moyce_2d.yaml``): a water column a = 0.25 m wide and
n²a = 0.5 m high (n² = 2) in a 1.0 m x 0.6 m open tank, η = 0.001 Pa s, ``dt: cfl``, every
other key at its default; ``--radius`` sets the particle radius (default 5 mm and 2.5 mm).

Front x_front = max x of the fluid particles (particle centres), recorded after every step;
Z = x_front/a against T = t·sqrt(2g/a). Experiment: Martin & Moyce (1952), Phil. Trans. R. Soc.
A 244, 312–324, Fig. 3, n² = 2, the digitised points as PySPH ships them (``db_exp_data``),
a = 1.125 in and a = 2.25 in (below).

Metric: RMS over the experimental points with 0.8 ≤ T ≤ 3 of the relative error
(Z_sim(T − shift) − Z_exp)/Z_exp, minimised over a start-time shift in [0, 1] (the experiment's
gate takes time to open: its T = 0 is not the release). Printed per run: Z_sim vs Z_exp at each
experimental T, the RMS and the shift; also the RMS at shift 0 and with the front at max x + r.

SPlisHSPlasH (``--splishsplash-radius``, default 5 mm; 0 skips): the same scene in SPlisHSPlasH
2.19 DFSPH (``benchmarks/lib/splishsplash.py``): Akinci walls (one layer on the wall surface, one
spacing from the first fluid row), its CFL step set to torchsph's (0.4·2r/v_max within
[1e-5, 5e-3] s), density / divergence tolerances 0.05 % / 0.1 %, Standard viscosity ν = 1e-6,
no XSPH. Its box is closed at y = 1.6 (nothing reaches that high for T ≤ 3). Settings read back.

    python benchmarks/validation/dam_break_front.py [--radius 0.005 0.0025] [--set KEY=VALUE ...]
        [--splishsplash-radius 0.005] [--splishsplash-nu 1e-6 0.01] [--threads 1] [--json out.json]
        [--plot out.png]

A run that the stability criteria stop (``status``) is scored on the part it ran; the table
says how far (T) it got, and an RMS that the run does not cover is marked.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.lib import ROOT

SCENE = ROOT / "configs" / "scenes" / "dam_break_martin_moyce_2d.yaml"
A = 0.25  # column width a, m
H = 0.5  # column height n^2 a, m
TANK = (1.0, 0.6)
G = 9.81
ETA = 0.001
RHO0 = 1000.0
T_RANGE = (0.8, 3.0)
SHIFT_RANGE = (0.0, 1.0)

#: Martin & Moyce (1952) Fig. 3, n^2 = 2: (T, Z) digitised as in PySPH's db_exp_data.
MARTIN_MOYCE = {
    "a=1.125in": [(0.849, 1.245), (1.212, 1.443), (1.602, 1.884), (2.283, 2.689), (2.950, 3.728), (3.598, 4.528),
                  (3.905, 4.999)],
    "a=2.25in": [(0.832, 1.217), (1.219, 1.474), (1.997, 2.292), (2.547, 2.995), (3.345, 4.134)],
}


def t_scale(a: float = A) -> float:
    """T per second: T = t·sqrt(2g/a)."""
    return math.sqrt(2.0 * G / a)


def exp_points(t_range=T_RANGE):
    """(T, Z) arrays of the experimental points within ``t_range`` (both series)."""
    pts = [p for ser in MARTIN_MOYCE.values() for p in ser if t_range[0] <= p[0] <= t_range[1]]
    pts.sort()
    return np.array([p[0] for p in pts]), np.array([p[1] for p in pts])


def z_at(T_sim, Z_sim, T):
    """Z_sim interpolated at T (Z_sim(0) before the start)."""
    return np.interp(T, T_sim, Z_sim, left=Z_sim[0])


def score(T_sim, Z_sim, t_range=T_RANGE, shift_range=SHIFT_RANGE, step: float = 1e-3) -> dict:
    """RMS relative error of Z_sim(T − shift) against the experiment, minimised over the shift.

    Returns {rms, shift, rms_unshifted, points: [(T, Z_exp, Z_sim(T − shift))]}, RMS as fractions.
    """
    T_sim, Z_sim = np.asarray(T_sim, float), np.asarray(Z_sim, float)
    Te, Ze = exp_points(t_range)
    shifts = np.arange(shift_range[0], shift_range[1] + 0.5 * step, step)
    rms = np.array([math.sqrt(np.mean(((z_at(T_sim, Z_sim, Te - s) - Ze) / Ze) ** 2)) for s in shifts])
    k = int(np.argmin(rms))
    best = float(shifts[k])
    Zs = z_at(T_sim, Z_sim, Te - best)
    covered = bool(Te.max() - best <= T_sim.max() + 1e-9)
    return {"rms": float(rms[k]), "shift": best, "rms_unshifted": float(rms[0]), "covered": covered,
            "points": [[float(a), float(b), float(c)] for a, b, c in zip(Te, Ze, Zs)]}


def run_torchsph(radius: float, t_end: float | None = None, overrides=(), dtype: str = "float32") -> dict:
    """The scene at ``radius``; per-step (t, x_front). Returns T, Z (front = max x) and run figures."""
    import torch

    from torchsph.api import Simulator, load_config, run

    ov = [f"particle_radius={radius}"] + list(overrides)
    if t_end is not None:
        ov.append(f"t_end={t_end}")
    cfg = load_config(SCENE, ov)
    sim = Simulator(cfg, dtype=getattr(torch, dtype))
    ts, xs = [0.0], [float(sim.state.fluid.x[:, 0].max())]

    class Front:
        def on_step(self, s, info):
            ts.append(float(s.state.t))
            xs.append(float(s.state.fluid.x[:, 0].max()))

    res = run(sim, hooks=[Front()], handle_signals=False)
    ts, xs = np.array(ts), np.array(xs)
    return {"solver": "torchsph", "radius": radius, "overrides": list(overrides), "fluid_particles": int(sim.layout.fluid_counts[0]),
            "boundary_particles": int(sim.layout.boundary_counts[0]), "steps": res.steps, "run_s": res.seconds,
            "status": res.status[0], "dt_limit": sim.verdict()[0].get("dt_limit"), "t": ts, "x_front": xs}


def run_splishsplash(radius: float, t_end: float = 0.36, threads: int = 1, venv=None, nu: float = ETA / RHO0) -> dict:
    from benchmarks.lib import splishsplash as S

    r = radius
    sc = S.scene_json(obj_path="tank.obj", r=r, dt=1e-3, fluid_blocks=[((-r, -r), (A + r, H + r))], rho0=RHO0,
                      nu=nu, cfl=True, cfl_number=0.4, dt_min=1e-5, dt_max=5e-3)
    obj = S.box_obj((-r, -r, -0.5), (TANK[0] + r, 1.6, 0.5))
    t0 = time.perf_counter()
    res = S.run_worker(sc, stop_at=t_end, venv=venv or S.DEFAULT_VENV, threads=threads, track=True,
                       record_times=[0.0], files={"tank.obj": obj}, tag="sph_front")
    st = res["stats"]
    ts = np.concatenate([[0.0], st[:, 0]])
    xs = np.concatenate([[float(res["x"][0][:, 0].max())], st[:, 1]])
    return {"solver": "SPlisHSPlasH", "version": res.get("version"), "radius": radius, "nu": nu,
            "fluid_particles": res["fluid_particles"], "boundary_particles": res["boundary_particles"],
            "steps": res["steps"], "run_s": res["run_s"], "wall_s": time.perf_counter() - t0,
            "status": "ok" if res["finite"] else "non-finite", "settings": S.effective_settings(res),
            "pressure_iterations": float(np.mean(res["its"])), "pressure_iterations_first_steps": res["its"][:6].tolist(),
            "dt_mean": float(np.mean(res["step_dt"])), "t": ts, "x_front": xs}


def analyse(run: dict) -> dict:
    k = t_scale()
    T = run["t"] * k
    Z = run["x_front"] / A
    sc = score(T, Z)
    sc_r = score(T, (run["x_front"] + run["radius"]) / A)
    out = {k_: v for k_, v in run.items() if k_ not in ("t", "x_front")}
    out.update({"rms_pct": 100 * sc["rms"], "shift": sc["shift"], "rms_unshifted_pct": 100 * sc["rms_unshifted"],
                "rms_front_plus_r_pct": 100 * sc_r["rms"], "shift_front_plus_r": sc_r["shift"],
                "covered": sc["covered"], "points": sc["points"], "T_end": float(T[-1]),
                "curve": [[round(float(a), 4), round(float(b), 4)] for a, b in zip(T[::max(1, len(T) // 400)],
                                                                                Z[::max(1, len(T) // 400)])]})
    out["label"] = f"{run['solver']} r={run['radius'] * 1e3:g}mm"
    if run.get("overrides"):
        out["label"] += " " + " ".join(run["overrides"])
    if run["solver"] == "SPlisHSPlasH" and abs(run["nu"] - ETA / RHO0) > 1e-12:
        out["label"] += f" nu={run['nu']:g}"
    return out


def fmt(rows) -> str:
    Te, Ze = exp_points()
    hdr = ["T", "Z_exp"] + [r["label"] for r in rows]
    out = [hdr]
    for n, (t, z) in enumerate(zip(Te, Ze)):
        out.append([f"{t:.3f}", f"{z:.3f}"] + [f"{r['points'][n][2]:.3f}" for r in rows])
    out.append(["RMS %", ""] + [f"{r['rms_pct']:.2f}" if r["covered"] else f"n/a (T<{r['T_end']:.2f})" for r in rows])
    out.append(["shift", ""] + [f"{r['shift']:.3f}" for r in rows])
    out.append(["RMS % shift 0", ""] + [f"{r['rms_unshifted_pct']:.2f}" for r in rows])
    out.append(["RMS % front+r", ""] + [f"{r['rms_front_plus_r_pct']:.2f} ({r['shift_front_plus_r']:.2f})"
                                         for r in rows])
    out.append(["particles", ""] + [str(r["fluid_particles"]) for r in rows])
    out.append(["steps", ""] + [str(r["steps"]) for r in rows])
    out.append(["run s", ""] + [f"{r['run_s']:.1f}" for r in rows])
    out.append(["status", ""] + ["ok" if r["status"] == "ok" else f"stopped T={r['T_end']:.2f}" for r in rows])
    w = [max(len(row[k]) for row in out) for k in range(len(hdr))]
    lines = ["  ".join(c.rjust(w[k]) for k, c in enumerate(row)) for row in out]
    lines.insert(1, "-" * len(lines[0]))
    lines.insert(len(Te) + 2, "-" * len(lines[0]))
    return "\n".join(lines)


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for (name, pts), m in zip(MARTIN_MOYCE.items(), ("o", "s")):
        ax.plot([p[0] for p in pts], [p[1] for p in pts], m, mfc="none", color="k", label=f"Martin & Moyce 1952, {name}")
    for r in rows:
        c = np.array(r["curve"])
        note = f"+{r['shift']:.2f}; RMS {r['rms_pct']:.1f} %" if r["covered"] else f"stopped at T = {r['T_end']:.2f}"
        line, = ax.plot(c[:, 0] + r["shift"], c[:, 1], label=f"{r['label']} ({note})")
        ax.plot(c[:, 0], c[:, 1], ":", color=line.get_color(), lw=0.8)
    ax.axvspan(*T_RANGE, color="0.9", zorder=0)
    ax.set_xlabel("T = t sqrt(2g/a)")
    ax.set_ylabel("Z = x_front / a")
    ax.set_xlim(0, 4)
    ax.set_ylim(1, 4.2)
    ax.set_title("Dam-break surge front, n² = 2 (dotted: unshifted)")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, nargs="+", default=[0.005, 0.0025], help="torchsph particle radii, m")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a config override for the torchsph runs (repeatable; default: none, the scene as it is)")
    ap.add_argument("--splishsplash-radius", type=float, default=0.005, help="SPlisHSPlasH particle radius (0: skip)")
    ap.add_argument("--splishsplash-nu", type=float, nargs="+", default=[ETA / RHO0],
                    help="SPlisHSPlasH kinematic viscosities, m^2/s, one run each (default 1e-6; 0.01 is its default, "
                         "what it ran with when the key was at its pre-2.19 place)")
    ap.add_argument("--t-end", type=float, default=None, help="simulated seconds (default: the scene's 0.36 s, T = 3.19)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--sph-venv", default=None)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--plot", type=Path, default=None, help="PNG of Z(T): all runs and the experiment")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import warnings

    import torch

    warnings.filterwarnings("ignore", message="Sparse (CSR tensor support|invariant checks)")
    torch.set_num_threads(args.threads)
    rows = [analyse(run_torchsph(r, args.t_end, args.set)) for r in args.radius]
    sph_error = None
    if args.splishsplash_radius > 0:
        try:
            for nu in args.splishsplash_nu:
                rows.append(analyse(run_splishsplash(args.splishsplash_radius, args.t_end or 0.36, args.threads,
                                                     args.sph_venv, nu)))
        except Exception as exc:  # noqa: BLE001
            sph_error = str(exc)
            print(f"SPlisHSPlasH not measured: {exc}", flush=True)
    print(f"Martin & Moyce (1952) dam break, n^2 = 2, a = {A} m: Z = x_front/a (front = max x of the particles) at the "
          f"experimental T in [{T_RANGE[0]}, {T_RANGE[1]}], sim shifted by the best start-time shift in {list(SHIFT_RANGE)}")
    print(fmt(rows))
    for r in rows:
        if r["status"] != "ok" or not r["covered"]:
            print(f"{r['label']}: {r['status']}; reaches T = {r['T_end']:.2f}"
                  + ("" if r["covered"] else " (does not cover the metric's T range: RMS not scored)"))
        if r["solver"] == "SPlisHSPlasH":
            st = r["settings"]
            print(f"{r['label']}: ran with maxError {st['maxError_pct']:.3g} %, nu {st['viscosity_nu']:.3g} m^2/s, "
                  f"cflMethod {st['cflMethod']}, mean dt {r['dt_mean'] * 1e3:.3f} ms; pressure iterations of its first "
                  f"steps {r['pressure_iterations_first_steps']}")
    if sph_error:
        print(f"SPlisHSPlasH: {sph_error}")
    if args.plot:
        plot(rows, args.plot)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"scene": str(SCENE.relative_to(ROOT)), "a": A, "T_range": T_RANGE,
                                         "shift_range": SHIFT_RANGE, "experiment": MARTIN_MOYCE,
                                         "experiment_source": "Martin & Moyce 1952, Phil. Trans. R. Soc. A 244, Fig. 3, "
                                                              "n^2 = 2; digitised as in PySPH db_exp_data",
                                         "threads": args.threads, "splishsplash_error": sph_error, "runs": rows},
                                        indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
