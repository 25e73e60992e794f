"""Scenes, stability monitor and timers shared by the Table 2/3/4 benchmarks.

* :func:`drop_block` — the "maximum stable dt" scene of PHYSICS §B scaled down to 2D: an
  ``n × n`` block (spacing s) dropped ``drop`` m onto the floor of a 2-layer open-top box.
* :func:`stir_scene` — the Fig. 11 / Table 4 stirring tank (water column | polymer column, a
  rotating two-blade fan at the tank centre), 2D.
* :func:`settle_scene` — PHYSICS V2 scaled down: a heavy/light 50/50 mixture settling in a tank.
* :class:`StabilityMonitor` — the 8 stability criteria of PHYSICS §B, per scene of a batch,
  accumulated on the device (one host sync every ``check_every`` steps).
* :func:`run_batch` — run a batch of scenes at a fixed dt to T under a time budget, return
  the monitor's verdict per scene.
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
               skin: float = 0.2) -> dict:
    """PHYSICS §B protocol scene: an n^dim block, bottom ``drop`` m above the floor, centred in an
    open-top box ``tank_w`` wide (2-layer lattice walls); one seed of uniform ±``jitter``·s jitter.

    * ``ours``: pure polymer α = (0, 1), α0 = 0 (η_s = η0 = η_max = η), β0 = 0, C_d0 = 1, λ, η_f.
    * ``imm``: two phases μ_water = η_f, μ_polymer = η, fluid α = (0, 1), constant C_d = 1.
    * ``dfsph_ev``/``dfsph_iv``: one phase, viscosity η (Monaghan operator by default).
    """
    W = n * s
    x0 = 0.5 * (tank_w - W)
    lo = [x0, drop] + [x0] * (dim - 2)
    hi = [x0 + W, drop + W] + [x0 + W] * (dim - 2)
    top = drop + W + 0.1
    raw = {
        "name": f"{method}-eta{eta:g}-seed{seed}", "dim": dim, "method": method, "particle_radius": s / 2,
        "dt": dt, "t_end": t_end, "frame_dt": t_end, "seed": seed, "jitter": jitter,
        "domain": {"min": [-0.1] * dim, "max": [tank_w + 0.1, 2.5] + [tank_w + 0.1] * (dim - 2)},
        "solver": {"max_volume_error": 5e-4, "max_divergence_error": 1e-3, "min_iterations": 2,
                   "max_iterations": 100, "max_speed": max_speed, "visc_operator": visc_operator,
                   "cg_tolerance": cg_tolerance, "cg_max_iterations": 100},
        "neighbors": {"skin": skin},
        "boundaries": [{"shape": "box", "min": [0.0] * dim, "max": [tank_w, top] + [tank_w] * (dim - 2),
                        "open_top": True}],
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
               mu_water: float = WATER, mu_polymer: float = 10.0, omega: float = 10.0, blade: float = 0.3,
               blade_thick: float = 0.04, lam: float = 0.006, C_d0: float = 0.6, C_f: float = 0.0,
               rho=(1000.0, 1000.0), max_speed: float = 100.0, seed: int = 0, jitter: float = 0.0,
               skin: float = 0.2) -> dict:
    """Fig. 11 analogue (2D): water column (left half) | polymer column (right half) in an open-top
    tank, and a two-blade fan (one polygon bar of length ``blade`` through its centre) rotating at
    ``omega`` rad/s about the centre of the fluid (mid-width, ``fill/2`` above the floor). The fluid is
    sampled around the bar with a one-spacing gap.

    ``ours``: polymer viscosity via the conformation tensor, η0 = η_max = ``mu_polymer``, α0 = 0,
    β0 = 0, λ, bonding network on; solvent η_f = ``mu_water``. ``imm``: μ_k = (mu_water, mu_polymer),
    constant C_d = C_d0.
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
                   "max_iterations": 100, "max_speed": max_speed},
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
                 jitter: float = 0.0, bond_normalise: bool = True) -> dict:
    """PHYSICS V2 scaled down (2D): a closed-bottom tank filled with a uniform mixture α = ``alpha``
    of a light (ρ_0) and a heavy (ρ_1) phase that may separate under gravity.

    ``ours``: bonding network (dynamic C_d), α0 = 0, η0 = η_max = ``eta``, λ; ``imm``: constant
    C_d = C_d0 and phase viscosities (mu_water, eta).
    """
    W, H = size
    return {
        "name": f"settle-{method}", "dim": 2, "method": method, "particle_radius": s / 2, "dt": dt,
        "t_end": t_end, "frame_dt": t_end, "seed": seed, "jitter": jitter,
        "domain": {"min": [-0.1, -0.1], "max": [W + 0.1, H + 1.0]},
        "solver": {"max_volume_error": 5e-4, "max_divergence_error": 1e-3},
        "phases": _two_phases(mu_water, eta, rho),
        "material": {"C_d0": C_d0, "C_f": C_f, "beta0": 0.0, "alpha0": 0.0, "eta0": eta, "eta_max": eta,
                     "relaxation_time": lam, "bond_normalise": bond_normalise},
        "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [W, H + 0.1], "open_top": True}],
        "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [W, H], "alpha": list(alpha)}],
    }


def make_sim(raws: list[dict], device, dtype) -> Simulator:
    return Simulator(load_config({"scenes": copy.deepcopy(raws)}), device=device, dtype=dtype)


# ------------------------------------------------------------------------------------------
# stability monitor (PHYSICS §B, criteria 1-8)
# ------------------------------------------------------------------------------------------

CRITERIA = ("finite", "speed", "volume_mean", "volume_max", "pressure_cap", "domain", "energy", "conformation",
            "alpha")


class StabilityMonitor:
    """Accumulates the §B criteria per scene on the device.

    1 finite / 5 domain: from the driver's failure flags (``sim.fail_code``);
    2 max |v̄| ≤ ``speed_bound``;  3 run-mean of mean_i (φ_i − 1)+ ≤ 1e-3 and max φ_i ≤ 1.05 after step 10;
    4 pressure cap (either pass at max_iterations) in ≤ 1 % of steps;
    6 E_kin(t) ≤ E_pot(0) − E_pot(t) + 0.05 E_pot(0) (E_pot from the floor ``y_floor``; the tolerance
      is widened by the work done by moving boundaries when ``work_allowance`` is given);
    7 C SPD (no SPD-safeguard clamp), tr C < 1e4;  8 α ∈ [0, 1] (float tolerance 1e-5).
    """

    def __init__(self, sim: Simulator, speed_bound: float, y_floor: float = 0.0, energy_check: bool = True,
                 mean_vol_tol: float = 1e-3, max_vol_tol: float = 0.05, cap_frac: float = 0.01):
        self.sim = sim
        b = sim.batch
        S = sim.num_scenes
        dev = sim.device
        z = lambda: torch.zeros(S, dtype=torch.float64, device=dev)  # noqa: E731
        self.speed_bound = speed_bound
        self.y_floor = y_floor
        self.energy_check = energy_check
        self.tols = (mean_vol_tol, max_vol_tol, cap_frac)
        self.steps = 0
        self.sum_mean_vol = z()
        self.max_vol = torch.full((S,), -1.0, dtype=torch.float64, device=dev)
        self.capped = z()
        self.max_speed = z()
        self.energy_excess = torch.full((S,), -math.inf, dtype=torch.float64, device=dev)
        self.clamps = z()
        self.max_trace = z()
        self.min_eig = torch.full((S,), math.inf, dtype=torch.float64, device=dev)
        self.alpha_min = torch.full((S,), math.inf, dtype=torch.float64, device=dev)
        self.alpha_max = torch.full((S,), -math.inf, dtype=torch.float64, device=dev)
        self.ep0 = self._epot().double()
        self.t_first_bad = [None] * S

    def _mass(self):
        b = self.sim.batch
        f = b.fluid
        return torch.einsum("nk,nk->n", f.alpha, b.params.rho0[f.scene]) * b.V0

    def _epot(self):
        b = self.sim.batch
        f = b.fluid
        return scatter_sum(self._mass() * G * (f.x[:, 1] - self.y_floor), f.scene, self.sim.num_scenes)

    def _seg_max(self, val, init):
        S = self.sim.num_scenes
        out = torch.full((S,), init, dtype=val.dtype, device=val.device)
        return out.scatter_reduce(0, self.sim.state.fluid.scene, val, reduce="amax")

    def update(self, info):
        sim = self.sim
        b = sim.batch
        f = b.fluid
        S = sim.num_scenes
        sc = f.scene
        alive = sim.alive
        self.steps += 1
        self.sum_mean_vol += torch.where(alive, info.mean_volume_error.double(), 0.0)
        if self.steps > 10:
            self.max_vol = torch.maximum(self.max_vol, torch.where(alive, info.max_volume_error.double(), -1.0))
        cap = info.inc.capped.clone()
        if info.div is not None:
            cap = cap | info.div.capped
        self.capped += (cap & alive).double()
        v = f.v
        sp = torch.linalg.vector_norm(v, dim=1)
        self.max_speed = torch.maximum(self.max_speed, torch.where(alive, self._seg_max(sp, 0.0).double(), 0.0))
        if self.energy_check:
            ek = scatter_sum(0.5 * self._mass() * (v * v).sum(1), sc, S).double()
            ep = self._epot().double()
            ex = (ek - (self.ep0 - ep) - 0.05 * self.ep0) / self.ep0.clamp_min(1e-30)
            self.energy_excess = torch.maximum(self.energy_excess, torch.where(alive, ex, -math.inf))
        if "conformation" in sim.method.fields:
            C = f.C
            tr = C.diagonal(dim1=-2, dim2=-1).sum(-1)
            if C.shape[-1] == 2:
                a, c, d = C[:, 0, 0], C[:, 0, 1], C[:, 1, 1]
                lmin = 0.5 * (a + d) - torch.sqrt((0.25 * (a - d) ** 2 + c * c).clamp_min(0))
            else:
                lmin = torch.linalg.eigvalsh(0.5 * (C + C.transpose(1, 2)))[:, 0]
            self.max_trace = torch.maximum(self.max_trace, torch.where(alive, self._seg_max(tr, -math.inf).double(), 0))
            self.min_eig = torch.minimum(self.min_eig, torch.where(alive, -self._seg_max(-lmin, -math.inf).double(),
                                                                   math.inf))
            self.clamps += torch.where(alive, info.clamps.double(), 0.0)
        al = f.alpha
        if al.shape[1] > 1:
            self.alpha_min = torch.minimum(self.alpha_min, torch.where(alive, -self._seg_max(-al.amin(1), -math.inf)
                                                                       .double(), math.inf))
            self.alpha_max = torch.maximum(self.alpha_max, torch.where(alive, self._seg_max(al.amax(1), -math.inf)
                                                                       .double(), -math.inf))

    def verdicts(self) -> list[dict]:
        """Per scene: {'stable': bool, 'failed': [criterion names], figures...}."""
        sim = self.sim
        st = sim.status()
        n = max(self.steps, 1)
        mv_tol, xv_tol, cap_frac = self.tols
        h = {k: getattr(self, k).cpu().tolist() for k in ("sum_mean_vol", "max_vol", "capped", "max_speed",
                                                           "energy_excess", "clamps", "max_trace", "min_eig",
                                                           "alpha_min", "alpha_max")}
        codes = sim.fail_code.cpu().tolist()
        out = []
        for s in range(sim.num_scenes):
            bad = []
            if codes[s] == 1:
                bad.append("finite")
            if codes[s] == 2 or h["max_speed"][s] > self.speed_bound:
                bad.append("speed")
            if codes[s] == 3:
                bad.append("domain")
            mean_vol = h["sum_mean_vol"][s] / n
            if mean_vol > mv_tol:
                bad.append("volume_mean")
            if h["max_vol"][s] > xv_tol:
                bad.append("volume_max")
            if h["capped"][s] > cap_frac * n:
                bad.append("pressure_cap")
            if self.energy_check and h["energy_excess"][s] > 0:
                bad.append("energy")
            if "conformation" in sim.method.fields and (h["clamps"][s] > 0 or h["max_trace"][s] >= 1e4 or h["min_eig"][s] <= 0):
                bad.append("conformation")
            if h["alpha_min"][s] < -1e-5 or h["alpha_max"][s] > 1 + 1e-5:
                bad.append("alpha")
            out.append({"stable": not bad, "failed": bad, "status": st[s], "steps": self.steps,
                        "mean_volume_error": mean_vol, "max_volume_error": h["max_vol"][s],
                        "capped_steps": int(h["capped"][s]), "max_speed": h["max_speed"][s],
                        "energy_excess_over_Ep0": h["energy_excess"][s], "clamps": int(h["clamps"][s]),
                        "max_trace_C": h["max_trace"][s] if "conformation" in sim.method.fields else None,
                        "min_eig_C": h["min_eig"][s] if "conformation" in sim.method.fields else None,
                        "alpha_range": [h["alpha_min"][s], h["alpha_max"][s]]})
        return out

    def hopeless(self) -> torch.Tensor:
        """(S,) bool: scenes already certain to fail (frozen, speed, volume_max, C, α) — cheap check."""
        sim = self.sim
        bad = ~sim.alive | (self.max_speed > self.speed_bound) | (self.max_vol > self.tols[1])
        if "conformation" in sim.method.fields:
            bad = bad | (self.clamps > 0) | (self.max_trace >= 1e4)
        bad = bad | (self.alpha_min < -1e-5) | (self.alpha_max > 1 + 1e-5)
        if self.energy_check:
            bad = bad | (self.energy_excess > 0)
        return bad


class _BatchControl:
    """Hook of :func:`run_batch`: feeds the monitor, reports progress, stops hopeless or over-budget runs."""

    def __init__(self, mon, n_steps, budget_s, check_every, progress, stop_when_hopeless, on_step):
        self.mon, self.n_steps, self.budget_s, self.check_every = mon, n_steps, budget_s, check_every
        self.progress, self.stop_when_hopeless, self.user_on_step = progress, stop_when_hopeless, on_step
        self.t0 = time.perf_counter()
        self.timed_out = False

    def on_step(self, sim, info):
        self.mon.update(info)
        if self.user_on_step is not None:
            self.user_on_step(sim, info)

    def stop(self, sim) -> bool:
        k = self.mon.steps
        if k % self.check_every and k != self.n_steps:
            return False
        if self.stop_when_hopeless and bool(self.mon.hopeless().all()):
            return True
        if time.perf_counter() - self.t0 > self.budget_s:
            self.timed_out = k < self.n_steps
            return True
        if self.progress is not None:
            self.progress(k, self.n_steps)
        return False


def run_batch(sim: Simulator, dt: float, t_end: float, speed_bound: float, *, budget_s: float = math.inf,
              check_every: int = 50, progress=None, energy_check: bool = True, stop_when_hopeless: bool = True,
              on_step=None, hooks=()):
    """Run ``sim`` (its scenes' fixed ``dt``) to ``t_end`` with the library's run loop, until every scene
    is hopeless or the budget is spent. Returns (verdicts per scene, info dict with seconds, steps,
    timed_out)."""
    mon = StabilityMonitor(sim, speed_bound, energy_check=energy_check)
    n_steps = int(round(t_end / dt))
    ctl = _BatchControl(mon, n_steps, budget_s, check_every, progress, stop_when_hopeless, on_step)
    t0 = time.perf_counter()
    run(sim, t_end=t_end, frame_dt=t_end, hooks=[ctl, *hooks])
    sync(sim.device)
    verd = mon.verdicts()
    return verd, {"seconds": time.perf_counter() - t0, "steps": mon.steps, "steps_planned": n_steps,
                  "timed_out": ctl.timed_out}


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
    # not a physical run (gravity off, velocities zeroed): the §B criteria would freeze it (with g = 0 the
    # 'auto' speed bound is 1 m/s) and leave the jitter unrelaxed
    r["solver"] = dict(r["solver"], max_speed=1e4, max_volume_error=1e-4, stability={"enabled": False})
    sim = make_sim([r], device, dtype)
    for _ in range(steps):
        info = sim.step(dt)
        sim.state.fluid.v_phase = torch.zeros_like(sim.state.fluid.v_phase)
    return sim.state.fluid.x.detach().clone(), float(info.max_volume_error[0])
