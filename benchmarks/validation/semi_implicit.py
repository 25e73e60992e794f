"""The semi-implicit conformation update (``material.ct_integrator: semi_implicit``, physics.md Step 4.3), measured.

1. **Maxwell shear wave** (physics.md I4's Oldroyd-B mode, periodic 2D, 8 × 40 particles, L_y = 1, k = 2π,
   ρ = 1, η_p = 1 Pa s, λ = 0.2 s (G = 5 Pa), η_f = 0.002 Pa s Morris, A0 = 0.01, t = 0.9 s, float64): for
   euler / split_exact / semi_implicit (θ = 0.5 and 0.55) at dt = f × the elastic limit of physics.md §B.3
   (no safety factor, 14.9 ms), f ∈ {0.5, 1, 2, 3, 5, 10}: the status, max |A − A_exact| / A0 against the
   first component of exp(Mt)(A0, 0), the frequency and decay rate (Prony fit) against the analytic mode,
   BiCGSTAB iterations per step (mean, max) and wall time.
2. **Fig. 6 at the kinematic reading**: ``configs/scenes/fig06_viscoelastic_2d_pas.yaml`` (7 scenes, s = 1 cm)
   with every viscosity × 1000 (equal densities ρ = 1000, so this is the m²/s reading of physics.md A6),
   run to t = 0.3 s: semi_implicit at a fixed 1.5 ms (the paper's Fig. 6 step) and split_exact at
   ``dt: cfl`` (the step its limits allow), plus semi_implicit at ``dt: cfl``, split_exact at 1.5 ms and —
   to separate the explicit solvent viscosity (Step 3, ν_f = 0.02 m²/s after the scaling) from the elastic
   coupling — semi_implicit (θ = 0.5 and 0.55) and split_exact (cfl) with η_f left at 0.02 Pa s; euler at
   ``dt: cfl`` and 1.5 ms for the explicit ladder. ``--particle-radius`` repeats the runs at a coarser s (the
   geometry stays: s = 2 cm keeps ≈ 12 particles across a diamond, s = 5 cm ≈ 5 and needs ``--scenes``
   without the ball), towards the paper's implied s ≈ 8.5–10 cm (physics.md A6). Per run: each scene's
   status, steps, mean/min dt and the limits that bound it, wall time (and per step), BiCGSTAB iterations
   per step (mean, max), the largest final residual, SPD clamps.

    python benchmarks/validation/semi_implicit.py [--json out.json] [--skip wave fig06] [--t-end 0.3]
        [--threads 1] [--runs split_exact_cfl ...] [--particle-radius 0.01 0.025]
        [--scenes eta1 eta5 ...]
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
import warnings

import numpy as np
import torch

from benchmarks.lib import ROOT

FACTORS = (0.5, 1.0, 2.0, 3.0, 5.0, 10.0)
K, A0 = 2 * math.pi, 0.01
ETA_P, LAM, ETA_F, NY = 1.0, 0.2, 0.002, 40
FIG06 = ROOT / "configs" / "scenes" / "fig06_viscoelastic_2d_pas.yaml"
#: the Fig. 6 runs: name → (integrator, dt, scale the solvent η_f too, solver.ct_theta)
FIG06_RUNS = {
    "semi_implicit_1.5ms": ("semi_implicit", 1.5e-3, True, 0.5),
    "split_exact_cfl": ("split_exact", "cfl", True, 0.5),
    "semi_implicit_cfl": ("semi_implicit", "cfl", True, 0.5),
    "split_exact_1.5ms": ("split_exact", 1.5e-3, True, 0.5),
    "semi_implicit_1.5ms_solvent_unscaled": ("semi_implicit", 1.5e-3, False, 0.5),
    "semi_implicit_1.5ms_solvent_unscaled_theta0.55": ("semi_implicit", 1.5e-3, False, 0.55),
    "split_exact_cfl_solvent_unscaled": ("split_exact", "cfl", False, 0.5),
    "euler_cfl": ("euler", "cfl", True, 0.5),
    "euler_1.5ms": ("euler", 1.5e-3, True, 0.5),
    "euler_cfl_solvent_unscaled": ("euler", "cfl", False, 0.5),
    "semi_implicit_cfl_solvent_unscaled": ("semi_implicit", "cfl", False, 0.5),
}
#: the wave runs: (integrator, solver.ct_theta)
WAVE_RUNS = (("euler", 0.5), ("split_exact", 0.5), ("semi_implicit", 0.5), ("semi_implicit", 0.55))


class _Record:
    """A run hook: BiCGSTAB iterations and residual, SPD clamps and dt of every step."""

    def __init__(self):
        self.iters, self.res, self.clamps, self.dts, self.bounds = [], [], 0, [], {}

    def on_step(self, sim, info):
        if info.conformation_iterations is not None:
            self.iters.append(float(info.conformation_iterations.max()))
            self.res.append(float(info.conformation_residual.max()))
        self.clamps += int(info.clamps.sum())
        self.dts.append(sim._last_dt if sim.configs[0].dt == "cfl" else float(sim.configs[0].dt))

    def summary(self):
        it = np.array(self.iters) if self.iters else np.zeros(1)
        return {"iterations_mean": float(it.mean()), "iterations_max": float(it.max()),
                "residual_max": max(self.res) if self.res else 0.0, "clamps": self.clamps}


# ----------------------------------------------------------------------------- 1. the shear wave
def wave_scene(integrator: str, theta: float = 0.5) -> dict:
    """The wave scene (the step is passed to sim.step, not read from the config)."""
    s = 1.0 / NY
    return {"dim": 2, "method": "ours", "particle_radius": s / 2, "dt": 1e-3, "t_end": 1.0, "frame_dt": 1.0,
            "gravity": [0.0, 0.0], "periodic": [True, True], "domain": {"min": [0.0, 0.0], "max": [8 * s, 1.0]},
            "phases": [{"name": "water", "density": 1.0, "viscosity": ETA_F},
                       {"name": "polymer", "density": 1.0, "viscosity": 0.0}],
            "material": {"alpha0": 0.0, "eta0": ETA_P, "eta_max": ETA_P, "relaxation_time": LAM, "beta0": 0.0,
                         "C_d0": 1.0, "C_f": 0.0, "dynamic_drag": False, "ct_integrator": integrator},
            "solver": {"max_volume_error": 1e-4, "max_divergence_error": 1e-3, "visc_operator": "morris",
                       "ct_theta": theta},
            "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [8 * s, 1.0], "alpha": [0.0, 1.0]}]}


def maxwell(t):
    """First component of exp(Mt)(A0, 0), M = [[−ν_f k², −Gk/ρ], [k, −1/λ]] (physics.md I4), and (ω, decay)."""
    M = np.array([[-ETA_F * K * K, -ETA_P / LAM * K], [K, -1.0 / LAM]])
    w, V = np.linalg.eig(M)
    c = np.linalg.solve(V, np.array([A0, 0.0], dtype=complex))
    a = (V[0][None, :] * c[None, :] * np.exp(np.outer(t, w))).sum(1).real
    top = w[np.argmax(w.imag)]
    return a, float(top.imag), float(-top.real)


def prony(t, a):
    """(ω, decay) of a sampled damped oscillation: a_{n+1} = p a_n + q a_{n−1} by least squares."""
    if len(a) < 4 or not np.isfinite(a).all():
        return float("nan"), float("nan")
    p, q = np.linalg.lstsq(np.stack([a[1:-1], a[:-2]], 1), a[2:], rcond=None)[0]
    with np.errstate(all="ignore"):
        s = np.log(np.roots([1.0, -p, -q]).astype(complex)) / (t[1] - t[0])
    s = s[np.argmax(s.imag)]
    return float(s.imag), float(-s.real)


def run_wave(integrator: str, dt: float, theta: float = 0.5, t_end: float = 0.9) -> dict:
    from torchsph.config import load_config
    from torchsph.simulate import Simulator

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulator(load_config(wave_scene(integrator, theta)), dtype=torch.float64)
    f = sim.state.fluid
    v = torch.stack([A0 * torch.sin(K * f.x[:, 1]), torch.zeros_like(f.x[:, 1])], 1)
    sim.set_fluid(v_phase=v.unsqueeze(1).expand_as(f.v_phase).clone())
    rec = _Record()
    steps = int(math.ceil(t_end / dt))
    amps, t0 = [], time.perf_counter()
    for _ in range(steps):
        info = sim.step(dt)
        rec.on_step(sim, info)
        f = sim.state.fluid
        b = torch.sin(K * f.x[:, 1])
        v = torch.einsum("nk,nkd->nd", f.alpha, f.v_phase)
        amps.append(float((v[:, 0] * b).sum() / (b * b).sum()))
        if sim.status()[0] != "ok":
            break
    wall = time.perf_counter() - t0
    t = dt * np.arange(1, len(amps) + 1)
    a = np.array(amps)
    ref, om_ref, dec_ref = maxwell(t)
    om, dec = prony(t, a)
    status = sim.status()[0]
    return {"integrator": integrator, "theta": theta, "dt": dt, "status": status, "steps": len(amps),
            "max_err_over_A0": float(np.abs(a - ref).max() / A0) if np.isfinite(a).all() else float("inf"),
            "omega_rel": om / om_ref - 1, "decay_rel": dec / dec_ref - 1, "wall_s": wall, **rec.summary()}


def wave_table() -> dict:
    from torchsph.timestep import oldroyd_b_limit

    limit = float(oldroyd_b_limit(ETA_P / LAM, LAM, 1.0, 1.0 / NY, 2))
    rows = []
    for fac in FACTORS:
        for integ, theta in WAVE_RUNS:
            r = run_wave(integ, fac * limit, theta)
            r["factor"] = fac
            rows.append(r)
            print(f"wave x{fac:<4} {integ:13s} θ={theta:<4} dt={r['dt']:.4g} {r['status'][:40]:40s} "
                  f"err/A0={r['max_err_over_A0']:.3g} "
                  f"omega {r['omega_rel']:+.2%} decay {r['decay_rel']:+.2%} iters {r['iterations_mean']:.1f}/"
                  f"{r['iterations_max']:.0f} {r['wall_s']:.1f}s", flush=True)
    return {"elastic_limit_s": limit, "rows": rows}


# ----------------------------------------------------------------------------- 2. Fig. 6, kinematic
def fig06_scenes(integrator: str, dt, scale_solvent: bool, t_end: float, theta: float = 0.5,
                 particle_radius: float | None = None, names=None) -> list:
    """The Fig. 6 scenes with every viscosity × 1000 (ρ = 1000: the m²/s reading), η_f too unless told not;
    ``particle_radius`` replaces the config's 5 mm (s = 2r; the geometry stays, so fewer particles); ``names``
    keeps only those scenes (the 5 cm ball holds no particle at s = 5 cm)."""
    from torchsph.config import read_yaml

    raw = read_yaml(FIG06, ValueError)
    out = []
    for sc in raw["scenes"]:
        if names and sc["name"] not in names:
            continue
        sc = copy.deepcopy(sc)
        for k, ph in enumerate(sc["phases"]):
            if k > 0 or scale_solvent:
                ph["viscosity"] = 1000.0 * ph["viscosity"]
        m = sc["material"]
        m["eta0"], m["eta_max"] = 1000.0 * m["eta0"], 1000.0 * m["eta_max"]
        m["ct_integrator"] = integrator
        sc.update(dt=dt, t_end=t_end, frame_dt=t_end / 10)
        sc["solver"] = {**sc["solver"], "ct_theta": theta}
        if particle_radius is not None:
            sc["particle_radius"] = particle_radius
        out.append(sc)
    return out


def run_fig06(name: str, t_end: float, particle_radius: float | None = None, names=None) -> dict:
    from torchsph.config import load_config
    from torchsph.simulate import Simulator, run

    integrator, dt, scale_solvent, theta = FIG06_RUNS[name]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sim = Simulator(load_config({"scenes": fig06_scenes(integrator, dt, scale_solvent, t_end, theta,
                                                            particle_radius, names)}),
                        dtype=torch.float64)
    rec = _Record()
    t0 = time.perf_counter()
    res = run(sim, hooks=[rec], handle_signals=False)
    wall = time.perf_counter() - t0
    dts = np.array(rec.dts) if rec.dts else np.zeros(1)
    out = {"name": name, "integrator": integrator, "dt": dt, "scale_solvent": scale_solvent, "theta": theta,
           "particle_radius": float(sim.configs[0].particle_radius), "particles": int(sim.state.fluid.x.shape[0]),
           "steps": res.steps, "wall_per_step_s": wall / max(res.steps, 1),
           "dt_mean": float(dts.mean()), "dt_min": float(dts.min()), "dt_bounds": dict(sim.dt_bounds),
           "wall_s": wall, "status": dict(zip([s.name for s in sim.configs], res.status)),
           "warnings": [str(w.message) for w in caught if "exceeds" in str(w.message)], **rec.summary()}
    ok = sum(s == "ok" for s in res.status)
    print(f"fig06 r={out['particle_radius']:g} {name:48s} ok {ok}/{len(res.status)} steps {res.steps} "
          f"dt {out['dt_mean']:.3g} (min {out['dt_min']:.3g}) {wall:.0f}s ({out['wall_per_step_s']:.3f} s/step) "
          f"iters {out['iterations_mean']:.1f}/{out['iterations_max']:.0f} "
          f"bounds {out['dt_bounds']}", flush=True)
    for s, st in out["status"].items():
        if st != "ok":
            print(f"    {s}: {st}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", help="write the measurements here")
    ap.add_argument("--skip", nargs="*", default=[], choices=("wave", "fig06"))
    ap.add_argument("--t-end", type=float, default=0.3, help="Fig. 6 run length, s")
    ap.add_argument("--runs", nargs="*", default=list(FIG06_RUNS), choices=list(FIG06_RUNS), help="Fig. 6 runs")
    ap.add_argument("--particle-radius", type=float, nargs="*", default=[None],
                    help="Fig. 6 particle radii, m (default: the config's 0.005, s = 1 cm)")
    ap.add_argument("--scenes", nargs="*", default=None, help="Fig. 6 scene names (default: all 7)")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    args = sys.argv[1:] if argv is None else argv
    out = {"command": "python benchmarks/validation/semi_implicit.py " + " ".join(args)}
    if "wave" not in a.skip:
        out["wave"] = wave_table()
    if "fig06" not in a.skip:
        for r in a.particle_radius:
            out["fig06" if r is None else f"fig06_r{r:g}"] = [run_fig06(n, a.t_end, r, a.scenes) for n in a.runs]
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
