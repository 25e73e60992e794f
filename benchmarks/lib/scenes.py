"""Scenes, stability monitor and timers shared by the Table 2/3/4 benchmarks.

* :func:`drop_block` — the "maximum stable dt" scene of physics.md §B scaled down to 2D: an
  ``n × n`` block (spacing s) dropped ``drop`` m onto the floor of a 2-layer open-top box.
* :func:`stir_scene` — the Fig. 11 / Table 4 stirring tank (water column | polymer column, a
  rotating two-blade fan at the tank centre), 2D.
* :func:`settle_scene` — physics.md V2 scaled down: a heavy/light 50/50 mixture settling in a tank.
* :func:`stability` — the ``solver.stability`` block of the physics.md §B protocol for the library's monitor
  (:mod:`torchsph.stability`: the 8 criteria of physics.md §B, per scene, on the device); the scene
  builders put it in their configs.
* :func:`run_batch` — run a batch of scenes at a fixed dt to T under a time budget, return
  the library's verdict per scene (:func:`verdicts`).
* :func:`segregation_index` — S = Var_V(α2)/(ᾱ2(1 − ᾱ2)) per scene (M = 1 − S).
"""
from __future__ import annotations

import copy
import math
import time

import torch

from torchsph.api import Simulator, load_config
from torchsph.methods import get_method
from torchsph.simulate import run
from torchsph.stability import CRITERIA as LIB_CRITERIA
from torchsph.sph import scatter_sum

G = 9.81
WATER = 0.01  # Pa s, η_f / μ_water


# ------------------------------------------------------------------------------------------
# common command-line options
# ------------------------------------------------------------------------------------------

def add_common_args(ap):
    ap.add_argument("--json", metavar="PATH", help="write the figures as one JSON object")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch.set_num_threads (default 1: on the shared 2-core machine small torch ops "
                         "get much slower with 2 threads)")
    ap.add_argument("--device", default="cpu", help="torch device (cpu, cuda, ...)")
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--size", default="small", choices=("small", "paper"),
                    help="small: 2D scenes sized for 2 CPU cores (< ~10 min); paper: larger scenes for a GPU")
    return ap


def setup(args):
    torch.set_num_threads(max(1, args.threads))
    return torch.device(args.device), getattr(torch, args.dtype)


def sync(device):
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


# ------------------------------------------------------------------------------------------
# scenes
# ------------------------------------------------------------------------------------------

def _two_phases(mu_water=WATER, mu_polymer=1.0, rho=(1000.0, 1000.0)):
    return [{"name": "water", "density": float(rho[0]), "viscosity": float(mu_water)},
            {"name": "polymer", "density": float(rho[1]), "viscosity": float(mu_polymer)}]


def drop_block(method: str, eta: float, *, dt: float, seed: int = 0, n: int = 20, s: float = 0.02,
               drop: float = 0.1, t_end: float = 0.5, jitter: float = 0.05, lam: float = 0.006,
               eta_f: float = WATER, rho: float = 1000.0, tank_w: float = 1.0, max_speed: float = 100.0,
               visc_operator: str = "monaghan", cg_tolerance: float = 1e-4, dim: int = 2,
               skin: float = 0.2, speed_bound: float | None = None, closed: bool = False) -> dict:
    """physics.md §B protocol scene: an n^dim block, bottom ``drop`` m above the floor, centred in an
    open-top box ``tank_w`` wide (2-layer lattice walls; ``closed``: with a lid, so that a low-viscosity
    slosh cannot overflow the walls); one seed of uniform ±``jitter``·s jitter.

    * ``ours``: pure polymer α = (0, 1), α0 = 0 (η_s = η0 = η_max = η), β0 = 0, C_d0 = 1, λ, η_f.
    * ``imm``: two phases μ_water = η_f, μ_polymer = η, fluid α = (0, 1), constant C_d = 1.
    * ``dfsph_ev``/``dfsph_iv``: one phase, viscosity η (Monaghan operator by default).

    Stability: :func:`stability` with max |v| ≤ ``speed_bound`` and physics.md §B's energy allowance
    (:func:`drop_energy_tolerance`).
    """
    W = n * s
    x0 = 0.5 * (tank_w - W)
    lo = [x0, drop] + [x0] * (dim - 2)
    hi = [x0 + W, drop + W] + [x0 + W] * (dim - 2)
    # walls one block width above the block's top: at the paper size (W = 0.4 m) a low-viscosity block's
    # slosh ran up walls that ended 0.1 m above it and left the domain, so the domain criterion judged
    # an overflow; at the small size (W = 0.1 m) this is the same 0.3 m as before
    top = drop + 2 * W
    raw = {
        "name": f"{method}-eta{eta:g}-seed{seed}", "dim": dim, "method": method, "particle_radius": s / 2,
        "dt": dt, "t_end": t_end, "frame_dt": t_end, "seed": seed, "jitter": jitter,
        "domain": {"min": [-0.1] * dim, "max": [tank_w + 0.1, 2.5] + [tank_w + 0.1] * (dim - 2)},
        "solver": {"max_volume_error": 5e-4, "max_divergence_error": 1e-3, "min_iterations": 2,
                   "max_iterations": 100, "max_speed": max_speed, "visc_operator": visc_operator,
                   "cg_tolerance": cg_tolerance, "cg_max_iterations": 100,
                   "stability": stability(speed_bound, energy_tolerance=drop_energy_tolerance(drop, W))},
        "neighbors": {"skin": skin},
        "boundaries": [{"shape": "box", "min": [0.0] * dim, "max": [tank_w, top] + [tank_w] * (dim - 2),
                        "open_top": not closed}],
        "fluids": [{"shape": "box", "min": lo, "max": hi}],
    }
    if dim == 3:
        raw["gravity"] = [0.0, -G, 0.0]
    if get_method(method).num_phases == 2:  # the mixture methods: ours (polymer via C), imm (via μ_polymer)
        raw["phases"] = _two_phases(eta_f, eta if method == "imm" else eta_f, (rho, rho))
        raw["fluids"][0]["alpha"] = [0.0, 1.0]
        raw["material"] = {"C_d0": 1.0, "C_f": 0.0, "beta0": 0.0, "alpha0": 0.0, "eta0": max(eta, 1e-9),
                           "eta_max": max(eta, 1e-9), "relaxation_time": lam}
    else:
        raw["phases"] = [{"name": "fluid", "density": rho, "viscosity": eta}]
        raw["viscosity"] = eta
    return raw


def stir_scene(method: str, *, dt: float, t_end: float, s: float = 0.01, tank=(0.6, 0.5), fill: float = 0.3,
               mu_water: float = WATER, mu_polymer: float = 10.0, omega: float = 10.0, blade: float = 0.26,
               blade_thick: float = 0.04, lam: float = 0.006, C_d0: float = 0.6, C_f: float = 0.0,
               rho=(1000.0, 1000.0), max_speed: float = 100.0, seed: int = 0, jitter: float = 0.0,
               skin: float = 0.2, speed_bound: float | None = None) -> dict:
    """Fig. 11 analogue (2D): water column (left half) | polymer column (right half) in an open-top
    tank, and a two-blade fan (one polygon bar of length ``blade`` through its centre) rotating at
    ``omega`` rad/s about the centre of the fluid (mid-width, ``fill/2`` above the floor). The fluid is
    sampled around the bar with a one-spacing gap. The default 0.26 m bar's corners clear the floor by
    1.8 cm; a 0.30 m bar (the first default) swept its corners through the floor and squeezed the fluid
    there.

    ``ours``: polymer viscosity via the conformation tensor, η0 = η_max = ``mu_polymer``, α0 = 0,
    β0 = 0, λ, bonding network on; solvent η_f = ``mu_water``. ``imm``: μ_k = (mu_water, mu_polymer),
    constant C_d = C_d0. Stability: :func:`stability` with max |v| ≤ ``speed_bound``; the library's
    energy criterion counts the fan's work.
    """
    Wt, Ht = tank
    cx, cy = 0.5 * Wt, 0.5 * fill
    half, th = 0.5 * blade, 0.5 * blade_thick
    verts = [[cx - half, cy - th], [cx + half, cy - th], [cx + half, cy + th], [cx - half, cy + th]]
    gx, gy = half + s, th + s  # notch left in the fluid around the bar
    left = [[0.0, 0.0], [cx, 0.0], [cx, cy - gy], [cx - gx, cy - gy], [cx - gx, cy + gy], [cx, cy + gy],
            [cx, fill], [0.0, fill]]
    right = [[cx, 0.0], [Wt, 0.0], [Wt, fill], [cx, fill], [cx, cy + gy], [cx + gx, cy + gy],
             [cx + gx, cy - gy], [cx, cy - gy]]
    return {
        "name": f"stir-{method}", "dim": 2, "method": method, "particle_radius": s / 2, "dt": dt,
        "t_end": t_end, "frame_dt": t_end, "seed": seed, "jitter": jitter,
        "domain": {"min": [-0.1, -0.1], "max": [Wt + 0.1, Ht + 1.5]},
        "solver": {"max_volume_error": 5e-4, "max_divergence_error": 1e-3, "min_iterations": 2,
                   "max_iterations": 100, "max_speed": max_speed, "stability": stability(speed_bound)},
        "neighbors": {"skin": skin},
        "phases": _two_phases(mu_water, mu_polymer, rho),
        "material": {"C_d0": C_d0, "C_f": C_f, "beta0": 0.0, "alpha0": 0.0, "eta0": mu_polymer,
                     "eta_max": mu_polymer, "relaxation_time": lam},
        "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [Wt, Ht], "open_top": True},
                       {"shape": "polygon", "vertices": verts,
                        "motion": {"rotate": {"center": [cx, cy], "omega": omega}}}],
        "fluids": [{"shape": "polygon", "vertices": left, "alpha": [1.0, 0.0]},
                   {"shape": "polygon", "vertices": right, "alpha": [0.0, 1.0]}],
    }


def settle_scene(method: str, *, dt: float, t_end: float, s: float = 0.02, size=(0.6, 0.5),
                 rho=(900.0, 1000.0), alpha=(0.3, 0.7), C_d0: float = 0.3, C_f: float = 0.0005,
                 lam: float = 0.004, eta: float = 1.0, mu_water: float = WATER, seed: int = 0,
                 jitter: float = 0.0, bond_normalise: bool = True, speed_bound: float | None = None) -> dict:
    """physics.md V2 scaled down (2D): a closed-bottom tank filled with a uniform mixture α = ``alpha``
    of a light (ρ_0) and a heavy (ρ_1) phase that may separate under gravity.

    ``ours``: bonding network (dynamic C_d), α0 = 0, η0 = η_max = ``eta``, λ; ``imm``: constant
    C_d = C_d0 and phase viscosities (mu_water, eta).
    """
    W, H = size
    return {
        "name": f"settle-{method}", "dim": 2, "method": method, "particle_radius": s / 2, "dt": dt,
        "t_end": t_end, "frame_dt": t_end, "seed": seed, "jitter": jitter,
        "domain": {"min": [-0.1, -0.1], "max": [W + 0.1, H + 1.0]},
        "solver": {"max_volume_error": 5e-4, "max_divergence_error": 1e-3, "stability": stability(speed_bound)},
        "phases": _two_phases(mu_water, eta, rho),
        "material": {"C_d0": C_d0, "C_f": C_f, "beta0": 0.0, "alpha0": 0.0, "eta0": eta, "eta_max": eta,
                     "relaxation_time": lam, "bond_normalise": bond_normalise},
        "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [W, H + 0.1], "open_top": True}],
        "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [W, H], "alpha": list(alpha)}],
    }


def make_sim(raws: list[dict], device, dtype) -> Simulator:
    return Simulator(load_config({"scenes": copy.deepcopy(raws)}), device=device, dtype=dtype)


# ------------------------------------------------------------------------------------------
# stability: the library's physics.md §B criteria (torchsph.stability), configured per scene
# ------------------------------------------------------------------------------------------

#: the library's criterion names (torchsph.stability.CRITERIA; index = Simulator.fail_code)
CRITERIA = LIB_CRITERIA[1:]
#: the criteria that mean a blow-up (finite, speed, domain, C, α), as opposed to the accuracy ones (volume
#: error, pressure-iteration cap, energy creation)
BLOWUP = ("finite", "speed", "domain", "conformation", "alpha")
#: ``solver.stability`` overrides that leave only :data:`BLOWUP` able to trip (the accuracy criteria at the
#: largest thresholds the config allows); their figures are still measured (:func:`soft_breaches`)
BLOWUP_ONLY = {"max_volume_error": 10.0, "mean_volume_error": 1.0, "capped_fraction": 1.0, "energy_tolerance": 100.0}
#: the physics.md §B protocol thresholds of the old benchmark monitor, used by :func:`soft_breaches`
PROTOCOL = {"mean_volume_error": 1e-3, "max_volume_error": 0.05, "capped_fraction": 0.01, "energy_tolerance": 0.05}


def stability(speed_bound=None, *, energy_tolerance: float = PROTOCOL["energy_tolerance"], **overrides) -> dict:
    """The ``solver.stability`` block of the physics.md §B block-drop protocol for the library's monitor: max |v| ≤
    ``speed_bound`` (None: the library's 'auto'), max φ − 1 ≤ 0.05 after 10 steps, run-mean of
    mean (φ − 1)+ ≤ 1e-3 and ≤ 1 % of steps at the pressure-iteration cap, both judged over the whole run
    (at its end, not during it: ``average_min_steps`` out of reach), energy creation ≤ ``energy_tolerance``
    of the library's energy scale; ``overrides`` replace any key."""
    st = {"max_speed": "auto" if speed_bound is None else float(speed_bound),
          "max_volume_error": PROTOCOL["max_volume_error"], "grace_steps": 10,
          "mean_volume_error": PROTOCOL["mean_volume_error"], "capped_fraction": PROTOCOL["capped_fraction"],
          "average_min_steps": 10 ** 6, "energy_tolerance": float(energy_tolerance)}
    st.update(overrides)
    return st


def drop_energy_tolerance(drop: float, W: float, tol: float = PROTOCOL["energy_tolerance"]) -> float:
    """physics.md §B's "E_kin ≤ E_pot(0) − E_pot(t) + 0.05 E_pot(0)" takes E_pot(0) from the floor, M g (drop + W/2);
    the library's energy scale takes it from the lowest particle, M g W/2: the tolerance that gives physics.md §B's
    allowance in the library's terms."""
    return tol * (drop + 0.5 * W) / (0.5 * W)


def soft_breaches(verdict: dict) -> list[str]:
    """The accuracy criteria a verdict's figures breach at the :data:`PROTOCOL` thresholds (for runs with
    :data:`BLOWUP_ONLY`, where they were measured but could not trip)."""
    out = []
    if verdict["mean_volume_error"] > PROTOCOL["mean_volume_error"]:
        out.append("volume_mean")
    if verdict["max_volume_error"] > PROTOCOL["max_volume_error"]:
        out.append("volume_max")
    if verdict["capped_fraction"] > PROTOCOL["capped_fraction"]:
        out.append("pressure_cap")
    if verdict["energy_ratio"] > PROTOCOL["energy_tolerance"]:
        out.append("energy")
    return out


class _BatchControl:
    """Hook of :func:`run_batch`: the largest phase speed per scene (a figure, on the device), progress,
    and the early stop when every scene is frozen (the library freezes a scene at its first breach) or the
    budget is spent. One host sync every ``check_every`` steps."""

    def __init__(self, sim, n_steps, budget_s, check_every, progress, stop_when_hopeless, on_step):
        self.n_steps, self.budget_s, self.check_every = n_steps, budget_s, check_every
        self.progress, self.stop_when_hopeless, self.user_on_step = progress, stop_when_hopeless, on_step
        self.t0 = time.perf_counter()
        self.timed_out = False
        self.steps = 0
        self.max_speed = torch.zeros(sim.num_scenes, dtype=torch.float64, device=sim.device)

    def on_step(self, sim, info):
        self.steps += 1
        f = sim.state.fluid
        sp = torch.linalg.vector_norm(f.v_phase, dim=-1).amax(1).double()
        self.max_speed = torch.maximum(self.max_speed, torch.zeros_like(self.max_speed).scatter_reduce(
            0, f.scene, sp, reduce="amax"))
        if self.user_on_step is not None:
            self.user_on_step(sim, info)

    def stop(self, sim) -> bool:
        k = self.steps
        if k % self.check_every and k != self.n_steps:
            return False
        if self.stop_when_hopeless and not bool(sim.alive.any()):
            return True
        if time.perf_counter() - self.t0 > self.budget_s:
            self.timed_out = k < self.n_steps
            return True
        if self.progress is not None:
            self.progress(k, self.n_steps)
        return False


def verdicts(sim: Simulator, max_speed=None) -> list[dict]:
    """Per scene, from the library: {'stable', 'failed': [the criterion that froze it] or [], 'status'
    (Simulator.status), 'steps', the monitor's figures (mean/max volume error, capped_fraction,
    capped_steps, energy_ratio, max_trace_C, alpha_range), 'max_speed' (from :func:`run_batch`'s hook)}."""
    codes = sim.fail_code.cpu().tolist()
    steps = sim.monitor.steps
    vmax = max_speed.cpu().tolist() if max_speed is not None else [None] * sim.num_scenes
    has_c = "conformation" in sim.method.fields
    out = []
    for s, v in enumerate(sim.verdict()):
        failed = [LIB_CRITERIA[codes[s]]] if codes[s] else []
        out.append({"stable": not failed and v["status"] == "ok", "failed": failed, "status": v["status"],
                    "steps": steps, "mean_volume_error": v["mean_volume_error"],
                    "max_volume_error": v["max_volume_error"], "capped_fraction": v["capped_fraction"],
                    "capped_steps": int(round(v["capped_fraction"] * steps)), "max_speed": vmax[s],
                    "energy_ratio": v["energy_ratio"], "max_trace_C": v["max_trace_C"] if has_c else None,
                    "alpha_range": [v["alpha_min"], v["alpha_max"]]})
    return out


def run_batch(sim: Simulator, dt: float, t_end: float, *, budget_s: float = math.inf, check_every: int = 50,
              progress=None, stop_when_hopeless: bool = True, on_step=None, hooks=()):
    """Run ``sim`` (its scenes' fixed ``dt``) to ``t_end`` with the library's run loop; the library's
    stability monitor judges every scene (thresholds from each scene's ``solver.stability``, e.g.
    :func:`stability`) and freezes it at its first breach. Stops early when every scene is frozen
    (``stop_when_hopeless``) or the budget is spent (the run's one frame at t_end is still written, so
    the run averages are judged over the steps done, as in a finished run). Returns (:func:`verdicts`,
    info dict with seconds, steps, steps_planned, timed_out)."""
    n_steps = int(round(t_end / dt))
    ctl = _BatchControl(sim, n_steps, budget_s, check_every, progress, stop_when_hopeless, on_step)
    t0 = time.perf_counter()
    res = run(sim, t_end=t_end, frame_dt=t_end, hooks=[ctl, *hooks])
    if res.interrupted:  # the library's run ends at a step boundary on SIGINT/SIGTERM; a benchmark stops too
        raise SystemExit(f"stopped by {res.interrupted}")
    sync(sim.device)
    return verdicts(sim, ctl.max_speed), {"seconds": time.perf_counter() - t0, "steps": ctl.steps,
                                          "steps_planned": n_steps, "timed_out": ctl.timed_out}


# ------------------------------------------------------------------------------------------
# mixing / segregation
# ------------------------------------------------------------------------------------------

def segregation_index(sim: Simulator) -> list[float]:
    """S = Var_V(α2)/(ᾱ2(1 − ᾱ2)) per scene (all fluid particles have volume V0, so the volume-
    weighted variance is the plain variance over particles). 0 = perfectly mixed, 1 = separated."""
    b = sim.batch
    f = b.fluid
    S = sim.num_scenes
    a2 = f.alpha[:, 1].double()
    cnt = scatter_sum(torch.ones_like(a2), f.scene, S)
    mean = scatter_sum(a2, f.scene, S) / cnt
    var = scatter_sum((a2 - mean[f.scene]) ** 2, f.scene, S) / cnt
    return (var / (mean * (1 - mean)).clamp_min(1e-12)).cpu().tolist()


def phase_volumes(sim: Simulator) -> list[list[float]]:
    b = sim.batch
    f = b.fluid
    return (scatter_sum(b.V0 * f.alpha.double(), f.scene, sim.num_scenes)).cpu().tolist()


def centroid_offset(sim: Simulator) -> list[float]:
    """ȳ_water − ȳ_polymer (α-weighted) per scene; > 0: phase 0 on top."""
    b = sim.batch
    f = b.fluid
    S = sim.num_scenes
    y = f.x[:, 1].double()
    a = f.alpha.double()
    out = []
    for k in (0, 1):
        out.append(scatter_sum(a[:, k] * y, f.scene, S) / scatter_sum(a[:, k], f.scene, S).clamp_min(1e-30))
    return (out[0] - out[1]).cpu().tolist()


# ------------------------------------------------------------------------------------------
# relaxation of the jittered initial state
# ------------------------------------------------------------------------------------------

def relax_positions(raw: dict, device, dtype, steps: int = 40, dt: float = 1e-3) -> tuple[torch.Tensor, float]:
    """Positions of ``raw``'s fluid after a damped, gravity-free relaxation (DFSPH, velocities zeroed
    after every step), and the max φ − 1 left.

    Why: in 2D a uniform ±0.05 s jitter puts max φ at ≈ 1.056; the position-level incompressibility
    solve removes that in one step, i.e. it injects ≈ (1 mm)/dt of velocity — 9 m/s at dt = 0.1 ms —
    which would make *small* time steps fail the speed/energy criteria. Relaxing once, at a fixed dt
    independent of the dt under test, gives every rung of the ladder the same disordered start.
    """
    r = copy.deepcopy(raw)
    r.update(method="dfsph_ev", gravity=[0.0] * r["dim"], viscosity=0.01, dt=dt, frame_dt=r["t_end"])
    r["phases"] = [{"name": "fluid", "density": 1000.0, "viscosity": 0.01}]
    r["fluids"] = [{k: v for k, v in fl.items() if k != "alpha"} for fl in r["fluids"]]
    r.pop("material", None)
    # not a physical run (gravity off, velocities zeroed): the physics.md §B criteria would freeze it (with g = 0 the
    # 'auto' speed bound is 1 m/s) and leave the jitter unrelaxed
    r["solver"] = dict(r["solver"], max_speed=1e4, max_volume_error=1e-4, stability={"enabled": False})
    sim = make_sim([r], device, dtype)
    for _ in range(steps):
        info = sim.step(dt)
        sim.state.fluid.v_phase = torch.zeros_like(sim.state.fluid.v_phase)
    return sim.state.fluid.x.detach().clone(), float(info.max_volume_error[0])
