"""The elastic time-step limit of physics.md §B.3b against the measured blow-up dt (issue 20 item 2).

The limit: bound 3 of physics.md §B.3 with the tangent modulus G·c_max, c_max the largest eigenvalue of C
(``torchsph.timestep.elastic_limit``; ``dt: cfl`` applies it times the safety factor 0.8 and records it as
``elastic``). Measured here by bisecting the fixed dt at which a run blows up, on two scenes:

1. **A pre-stretched periodic shear wave** (2D, n × n particles, s = 5 cm, ρ = 1, pure polymer with G = 100 Pa
   through ``stress_time_scale`` = 0.01 s, λ = 100 s so the stretch barely relaxes, η_f = 1e-3 Pa s). C starts
   as the uniaxial stretch diag(c_max, 1) along x (λ_max(C) = c_max), the velocity as the shear wave
   u_y = A sin(2πx/L), A = 0.01 m/s, plus 1e-4 A of random noise (seed 0) that seeds every lattice mode. A run of
   ``steps`` steps blows up when max |v| exceeds 10 A or turns non-finite. ``stress_form: difference``: with the
   default symmetric form a uniform tension (c_max ≥ 3) is itself unstable at every dt (the SPH tensile
   instability, not a time-step limit; the run reports it with ``--stress-form symmetric``).
2. **Fig. 6 at τ_σ = 1 ms** (``configs/scenes/fig06_viscoelastic_2d_pas.yaml``, scene eta15: a diamond with
   G = 15 kPa, λ = 0.05 s; ``--set material.stress_time_scale=0.001``), 0.25 s: the impact stretches C. A run
   blows up when the library's stability criteria mark it unstable. The limit compared with the edge is the
   smallest elastic limit the adaptive step (``dt: cfl``) meets on the same scene; a ladder below the bisected
   edge checks the monotone rule of physics.md §B.9 (the diamond is not monotone near its edge).
3. **Fig. 6 at the kinematic reading** (``viscosity_units: kinematic``: the config's numbers as ν in m²/s,
   s = 1 cm), a short adaptive run: which limit binds (the force criterion or the elastic limit).

    python benchmarks/validation/elastic_limit.py [--json out.json] [--skip wave fig6 kinematic]
        [--c-max 1 3 7] [--n 10] [--steps 150] [--bisections 7] [--t-end 0.25] [--threads 1]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from collections import Counter

import torch

from benchmarks.lib import ROOT

FIG6 = ROOT / "configs" / "scenes" / "fig06_viscoelastic_2d_pas.yaml"
WAVE_A = 0.01  # m/s
WAVE_G, WAVE_TAU, WAVE_LAMBDA = 100.0, 0.01, 100.0


def _quiet_sim(configs, dtype):
    from torchsph.simulate import Simulator

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Simulator(configs, dtype=dtype)


# ------------------------------------------------------------------ 1. the pre-stretched shear wave
def wave_scene(n: int = 10, s: float = 0.05, stress_form: str = "difference") -> dict:
    """The periodic box of the pre-stretched shear wave (module docstring), ``dt: cfl`` (steps are given)."""
    L = n * s
    return {"dim": 2, "method": "ours", "particle_radius": s / 2, "dt": "cfl", "dt_max": 0.1, "t_end": 1.0,
            "frame_dt": 1.0, "gravity": [0.0, 0.0], "periodic": [True, True],
            "domain": {"min": [0.0, 0.0], "max": [L, L]},
            "phases": [{"name": "water", "density": 1.0, "viscosity": 1e-3},
                       {"name": "polymer", "density": 1.0, "viscosity": 0.0}],
            "material": {"alpha0": 0.0, "eta0": WAVE_G * WAVE_TAU, "eta_max": WAVE_G * WAVE_TAU,
                         "relaxation_time": WAVE_LAMBDA, "stress_time_scale": WAVE_TAU, "beta0": 0.0, "C_d0": 1.0,
                         "C_f": 0.0, "dynamic_drag": False, "stress_form": stress_form},
            "solver": {"max_volume_error": 1e-4, "max_divergence_error": 1e-3, "stability": {"enabled": False}},
            "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [L, L], "alpha": [0.0, 1.0]}]}


def wave_sim(raw: dict, c_max: float, dtype=torch.float64):
    """A Simulator of ``raw`` with C = diag(c_max, 1) and the shear wave u_y = A sin(2πx/L) plus noise."""
    from torchsph.config import load_config

    sim = _quiet_sim(load_config(raw), dtype)
    f = sim.state.fluid
    C = torch.eye(2, dtype=f.C.dtype).repeat(f.C.shape[0], 1, 1)
    C[:, 0, 0] = c_max
    L = raw["domain"]["max"][0]
    v = torch.zeros_like(f.x)
    v[:, 1] = WAVE_A * torch.sin(2 * math.pi * f.x[:, 0] / L)
    g = torch.Generator().manual_seed(0)
    v = v + 1e-4 * WAVE_A * torch.randn(v.shape, generator=g, dtype=torch.float64).to(v.dtype)
    sim.set_fluid(C=C, v_phase=v.unsqueeze(1).expand_as(f.v_phase).clone())
    return sim


def wave_limit(raw: dict, c_max: float) -> dict:
    """What ``dt: cfl`` takes at the pre-stretched state: the binding limit's name and the elastic limit (with
    the safety factor, and the bare bound of physics.md §B.3b)."""
    from torchsph.timestep import SAFETY

    sim = wave_sim(raw, c_max)
    dt = sim.stable_dt()
    lim = float(sim.method.dt_limits(sim.setup, sim.state, sim._initial_info())["elastic"])
    return {"dt_limit": sim.dt_bound, "dt": dt, "limit": lim, "bound": lim / SAFETY}


def wave_blows_up(raw: dict, c_max: float, dt: float, steps: int) -> tuple[bool, int]:
    """(blew up, steps run): max |v| > 10 A or non-finite within ``steps`` steps of ``dt``."""
    sim = wave_sim(raw, c_max)
    for k in range(steps):
        sim.step(dt)
        vm = float(torch.linalg.vector_norm(sim.state.fluid.v_phase, dim=-1).max())
        if not math.isfinite(vm) or vm > 10 * WAVE_A:
            return True, k + 1
    return False, steps


def bisect(blows_up, lo: float, hi: float, steps: int, log=None) -> dict:
    """Geometric bisection of the blow-up dt in [lo, hi]: ``blows_up(dt) -> bool``; lo must be stable and hi
    unstable (both are run). Returns the bracket and every run."""
    runs = []

    def test(dt):
        b = bool(blows_up(dt))
        runs.append({"dt": dt, "blew_up": b})
        if log:
            log(f"    dt = {dt * 1e3:.4g} ms: {'blows up' if b else 'stable'}")
        return b

    ok_lo, bad_hi = not test(lo), test(hi)
    for _ in range(steps if ok_lo and bad_hi else 0):
        mid = math.sqrt(lo * hi)
        if test(mid):
            hi = mid
        else:
            lo = mid
    return {"lo": lo, "hi": hi, "edge": math.sqrt(lo * hi), "bracketed": ok_lo and bad_hi, "runs": runs}


def wave(c_max: float, n: int = 10, steps: int = 150, bisections: int = 7, stress_form: str = "difference",
         log=None) -> dict:
    """The shear wave at one c_max: the limit, the edge bisected in [bound/2, 2 bound] (bracketed: the bound lies
    within 2x of the edge), the ratios."""
    raw = wave_scene(n, stress_form=stress_form)
    lim = wave_limit(raw, c_max)
    t0 = time.perf_counter()
    b = bisect(lambda dt: wave_blows_up(raw, c_max, dt, steps)[0], 0.5 * lim["bound"], 2.0 * lim["bound"],
               bisections, log)
    return {"c_max": c_max, "n": n, "steps": steps, "stress_form": stress_form, **lim, **b,
            "limit_over_edge": lim["limit"] / b["edge"], "bound_over_edge": lim["bound"] / b["edge"],
            "seconds": time.perf_counter() - t0}


# ------------------------------------------------------------------ 2. Fig. 6 at τ_σ = 1 ms
def fig6_configs(t_end: float, scene: str = "eta15", overrides=()):
    from torchsph.config import load_config

    cfg = load_config(FIG6, ["material.stress_time_scale=0.001", f"t_end={t_end}", f"frame_dt={t_end}", "dt=cfl",
                             *overrides])
    return [c for c in cfg if c.name == scene]


def fig6_adaptive(t_end: float = 0.25, dtype=torch.float32, overrides=()) -> dict:
    """The adaptive run: its status, the limits that bound its steps, the smallest value of each limit."""
    sim = _quiet_sim(fig6_configs(t_end, overrides=overrides), dtype)
    bound, mins = Counter(), {}
    while sim.state.t < t_end - 1e-9 and bool(sim.alive.all()):
        dt = min(sim.stable_dt(), t_end - sim.state.t)
        info = sim._last_info if sim._last_info is not None else sim._initial_info()
        for k, v in sim.method.dt_limits(sim.setup, sim.state, info).items():
            mins[k] = min(mins.get(k, math.inf), float(v))
        bound[sim.dt_bound] += 1
        sim.step(dt)
    return {"status": sim.status()[0], "steps": sim.steps, "dt_limit_steps": dict(bound), "min_limits": mins}


def fig6_blows_up(dt: float, t_end: float = 0.25, dtype=torch.float32) -> dict:
    """A fixed-dt run (steps of ``dt``, the last one landing on t_end): status and the smallest elastic limit met."""
    sim = _quiet_sim(fig6_configs(t_end), dtype)
    low = math.inf
    while sim.state.t < t_end - 1e-9 and bool(sim.alive.all()):
        info = sim.step(min(dt, t_end - sim.state.t))
        low = min(low, float(sim.method.watched_limits(sim.setup, sim.state, info)["elastic"]))
    st = sim.status()[0]
    return {"dt": dt, "status": st, "blew_up": st != "ok", "t": sim.state.t, "min_elastic": low}


def fig6(t_end: float = 0.25, bisections: int = 5, lo: float = 5e-4, hi: float = 1.5e-3, ladder: int = 5,
         log=None) -> dict:
    from torchsph.timestep import SAFETY

    t0 = time.perf_counter()
    ad = fig6_adaptive(t_end)
    if log:
        log(f"  adaptive: {ad['status']}, {ad['steps']} steps, bound by {ad['dt_limit_steps']}")
    runs = {}

    def blows(dt):
        r = fig6_blows_up(dt, t_end)
        runs[dt] = r
        return r["blew_up"]
    b = bisect(blows, lo, hi, bisections, log)
    # the monotone rule: every dt of a ladder from lo to the bisected stable end must be stable too
    lad = [lo * (b["lo"] / lo) ** (k / ladder) for k in range(1, ladder)]
    for dt in lad:
        blows(dt)
        if log:
            log(f"    ladder dt = {dt * 1e3:.4g} ms: {runs[dt]['status']}")
    unstable = sorted(dt for dt, r in runs.items() if r["blew_up"])
    stable_below = [dt for dt, r in runs.items() if not r["blew_up"] and (not unstable or dt < unstable[0])]
    monotone = {"lo": max(stable_below, default=None), "hi": unstable[0] if unstable else None}
    edge = math.sqrt(monotone["lo"] * monotone["hi"]) if monotone["lo"] and monotone["hi"] else b["edge"]
    lim = ad["min_limits"].get("elastic", math.inf)
    return {"scene": "eta15", "t_end": t_end, "adaptive": ad, "bisection": b, "monotone": monotone,
            "runs": [runs[k] for k in sorted(runs)], "edge": edge, "limit": lim, "bound": lim / SAFETY,
            "limit_over_edge": lim / edge, "bound_over_edge": lim / SAFETY / edge,
            "limit_over_bisected_edge": lim / b["edge"], "seconds": time.perf_counter() - t0}


# ------------------------------------------------------------------ 3. Fig. 6 at the kinematic reading
def fig6_kinematic(t_end: float = 0.1) -> dict:
    """Fig. 6 (all seven scenes, the config's numbers read as ν in m²/s), a short adaptive run."""
    from torchsph.config import load_config

    cfg = load_config(FIG6, ["material.viscosity_units=kinematic", f"t_end={t_end}", f"frame_dt={t_end}"])
    sim = _quiet_sim(cfg, torch.float32)
    bound, mins, dts = Counter(), {}, []
    while sim.state.t < t_end - 1e-9 and bool(sim.alive.any()):
        dt = min(sim.stable_dt(), t_end - sim.state.t)
        info = sim._last_info if sim._last_info is not None else sim._initial_info()
        for k, v in sim.method.dt_limits(sim.setup, sim.state, info).items():
            mins[k] = min(mins.get(k, math.inf), float(v))
        bound[sim.dt_bound] += 1
        dts.append(dt)
        sim.step(dt)
    return {"t_end": t_end, "status": sim.status(), "steps": sim.steps, "dt_limit_steps": dict(bound),
            "dt_min": min(dts), "dt_mean": sum(dts) / len(dts), "min_limits": mins}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--skip", nargs="*", default=[], choices=("wave", "fig6", "kinematic"))
    ap.add_argument("--c-max", nargs="*", type=float, default=[1.0, 3.0, 7.0])
    ap.add_argument("--n", type=int, default=10, help="shear wave: n x n particles")
    ap.add_argument("--steps", type=int, default=150, help="shear wave: steps per run")
    ap.add_argument("--bisections", type=int, default=7)
    ap.add_argument("--stress-form", default="difference", choices=("difference", "symmetric"))
    ap.add_argument("--t-end", type=float, default=0.25, help="Fig. 6 runs")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)

    def log(msg):
        print(msg, flush=True)
    out = {}
    if "wave" not in a.skip:
        out["wave"] = []
        for c in a.c_max:
            log(f"shear wave, c_max = {c:g}")
            r = wave(c, a.n, a.steps, a.bisections, a.stress_form, log)
            out["wave"].append(r)
            log(f"  dt_limit {r['dt_limit']}, limit {r['limit'] * 1e3:.4g} ms (bound {r['bound'] * 1e3:.4g} ms), "
                f"edge {r['edge'] * 1e3:.4g} ms: limit/edge {r['limit_over_edge']:.3f}, "
                f"bound/edge {r['bound_over_edge']:.3f}")
    if "fig6" not in a.skip:
        log("Fig. 6 eta15 at tau_sigma = 1 ms")
        r = fig6(a.t_end, log=log)
        out["fig6"] = r
        log(f"  adaptive min elastic limit {r['limit'] * 1e3:.4g} ms (bound {r['bound'] * 1e3:.4g} ms); bisected "
            f"edge {r['bisection']['edge'] * 1e3:.4g} ms, monotone edge {r['edge'] * 1e3:.4g} ms: limit/edge "
            f"{r['limit_over_edge']:.3f}, bound/edge {r['bound_over_edge']:.3f}")
    if "kinematic" not in a.skip:
        log("Fig. 6 at the kinematic reading, adaptive")
        r = fig6_kinematic()
        out["kinematic"] = r
        log(f"  {r['steps']} steps, bound by {r['dt_limit_steps']}, dt min {r['dt_min'] * 1e3:.4g} ms; smallest "
            f"limits (ms): " + ", ".join(f"{k} {v * 1e3:.4g}" for k, v in r["min_limits"].items()))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
