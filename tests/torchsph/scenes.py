"""Scene builders and small drivers shared by the spec tests of ``tests/torchsph`` (issue 15).

Everything that touches the :class:`~torchsph.simulate.Simulator`'s attributes (``sim.state.fluid``
and friends) lives here, so that a rename in the driver is ported in one place.
"""
from __future__ import annotations

import copy
import math
import warnings

import numpy as np
import torch

from torchsph.config import load_config
from torchsph.simulate import Simulator

from ..flows import channel_scene, poiseuille_series
from ..helpers import tank_scene

DT = torch.float64


# ------------------------------------------------------------------ driver access
def make_sim(raw: dict, dtype=DT, quiet: bool = True, device="cpu") -> Simulator:
    """A Simulator of one raw scene (config warnings silenced unless ``quiet`` is false)."""
    with warnings.catch_warnings():
        if quiet:
            warnings.simplefilter("ignore")
        return Simulator(load_config(raw), dtype=dtype, device=device)


class _FluidView:
    """The simulator's current fluid state, live: reads go to ``sim.state.fluid`` (replaced by every
    step), writes replace the field through ``sim.set_fluid``; ``pressure`` is the Step-5 pressure."""

    def __init__(self, sim):
        object.__setattr__(self, "_sim", sim)

    def __getattr__(self, name):
        sim = object.__getattribute__(self, "_sim")
        if name == "pressure":
            return sim.state.solver.pressure
        return getattr(sim.state.fluid, name)

    def __setattr__(self, name, value):
        object.__getattribute__(self, "_sim").set_fluid(**{name: value})


class _BoundaryView:
    """The walls, live: static description (x0, volume, body, ptype, num) and the prescribed x, v now."""

    def __init__(self, sim):
        self._sim = sim

    def __getattr__(self, name):
        sim = self.__dict__["_sim"]
        if name in ("x", "v"):
            return getattr(sim.state.boundary, name)
        return getattr(sim.walls, name)


def fluid(sim):
    """The fluid state (x, v_phase, alpha, C, v, pressure), live across steps."""
    return _FluidView(sim)


def boundary(sim):
    return _BoundaryView(sim)


def factor(sim, pairs):
    """(ρ̄, A) of the current state with ζ ≡ 1 (what the single-phase step computes; physics.md §A.1)."""
    from torchsph.pressure import dfsph_factor

    f = sim.state.fluid
    rho = (f.alpha * sim.params.rho0[f.scene]).sum(1)
    return rho, dfsph_factor(pairs.op, rho, torch.ones_like(rho))


def masses(sim) -> torch.Tensor:
    """m_i = V0 Σ_k α_k ρ_k (physics.md §2)."""
    f = fluid(sim)
    return sim.layout.V0 * (f.alpha * sim.params.rho0[f.scene]).sum(1)


def set_velocity(sim, v: torch.Tensor) -> None:
    """Every phase velocity := v (no drift)."""
    f = fluid(sim)
    f.v_phase = v.to(f.v_phase.dtype).unsqueeze(1).expand_as(f.v_phase).clone()


# ------------------------------------------------------------------ scenes
def compressed_block() -> Simulator:
    """physics.md I1's block: 10 × 10 particles (s = 0.05) on the 2-layer floor of a walled tank, compressed about
    the floor centre by 1/sqrt(1.10) to φ_max ≈ 1.10, its first row kept one spacing above the floor row."""
    sim = make_sim(tank_scene(nx=10, ny=10, eta=0.0))
    f = fluid(sim)
    c = torch.tensor([0.25, 0.0], dtype=DT)
    scale = 1.0 / math.sqrt(1.10)
    f.x = c + (f.x - c) * scale
    f.x[:, 1] = f.x[:, 1] + 0.5 * 0.05 * (1 - scale)
    return sim


def periodic_box(method: str, nx: int, ny: int, s: float, rho=1.0, **over) -> dict:
    """Fully periodic 2D box of nx × ny lattice particles, no gravity, no walls."""
    W, H = nx * s, ny * s
    raw = {"dim": 2, "method": method, "particle_radius": s / 2, "dt": 1e-3, "t_end": 1.0, "frame_dt": 1.0,
           "gravity": [0.0, 0.0], "periodic": [True, True], "domain": {"min": [0.0, 0.0], "max": [W, H]},
           "phases": [{"name": "water", "density": rho, "viscosity": 0.0}],
           "solver": {"max_volume_error": 1e-4, "max_divergence_error": 1e-3},
           "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [W, H]}]}
    raw.update(copy.deepcopy(over))
    return raw


def polymer_material(eta_p: float, lam: float, **extra) -> dict:
    """`ours` material for a pure polymer (α = (0, 1)) with polymer viscosity η_p and relaxation time λ.

    α0 = 0 ⇒ η_s = η0 (eq. 30, "we simply set η_s = η0") and β = 0 (eq. 27); with c = α_2 = 1 and
    stress_time_scale = lambda the stress is σ = η_p (C − I)/λ: Oldroyd-B with G = η_p/λ.
    Constant C_d = 1 and C_f = 0 (no drift, no diffusion).
    """
    m = {"alpha0": 0.0, "eta0": eta_p, "eta_max": eta_p, "relaxation_time": lam, "beta0": 0.0,
         "C_d0": 1.0, "C_f": 0.0, "dynamic_drag": False}
    m.update(extra)
    return m


def polymer_phases(eta_f: float, rho: float = 1.0) -> list:
    """Water (solvent viscosity η_f, physics.md §3.3b) and polymer phases of equal density."""
    return [{"name": "water", "density": rho, "viscosity": eta_f},
            {"name": "polymer", "density": rho, "viscosity": 0.0}]


# ------------------------------------------------------------------ I4: shear wave
SHEAR_K = 2 * math.pi  # k of I4 (L_y = 1)
SHEAR_A0 = 0.01


def shear_wave_scene(method: str, op: str = "morris", **over) -> dict:
    """physics.md I4: periodic 2D, Nx = 8, Ny = 20, L_y = 1, ρ = 1."""
    raw = periodic_box(method, 8, 20, 0.05, rho=1.0, **over)
    raw["solver"]["visc_operator"] = op
    return raw


def oldroyd_shear_wave_scene(eta_p: float, lam: float, eta_f: float, **material) -> dict:
    raw = shear_wave_scene("ours", phases=polymer_phases(eta_f), material=polymer_material(eta_p, lam, **material))
    raw["fluids"][0]["alpha"] = [0.0, 1.0]
    return raw


def shear_wave_amplitudes(raw: dict, dt: float, steps: int, A0: float = SHEAR_A0):
    """Run the wave u_x = A0 sin(k y) and return (t, A(t), max |v_y|, status).

    A is the projection of v̄_x on sin(k y) at the current positions.
    """
    sim = make_sim(raw)
    f = fluid(sim)
    set_velocity(sim, torch.stack([A0 * torch.sin(SHEAR_K * f.x[:, 1]), torch.zeros_like(f.x[:, 1])], 1))
    amps = []
    for _ in range(steps):
        sim.step(dt)
        b = torch.sin(SHEAR_K * f.x[:, 1])
        amps.append(float((f.v[:, 0] * b).sum() / (b * b).sum()))
    t = dt * np.arange(1, steps + 1)
    return t, np.array(amps), float(f.v[:, 1].abs().max()), sim.status()[0]


def maxwell_mode(t, A0, nu_f, G, lam, rho=1.0, k=SHEAR_K):
    """First component of exp(M t)(A0, 0), M = [[−ν_f k², −Gk/ρ], [k, −1/λ]] (physics.md I4)."""
    M = np.array([[-nu_f * k * k, -G * k / rho], [k, -1.0 / lam]])
    w, V = np.linalg.eig(M)
    c = np.linalg.solve(V, np.array([A0, 0.0], dtype=complex))
    out = (V[0][None, :] * c[None, :] * np.exp(np.outer(np.asarray(t), w))).sum(1)
    return out.real


# ------------------------------------------------------------------ random mixture states
TWO_PHASES = [{"name": "water", "density": 1000.0, "viscosity": 0.01},
              {"name": "polymer", "density": 2000.0, "viscosity": 0.01}]


def mixture_box(method="ours", n=12, s=0.05, **material) -> dict:
    """physics.md U22/U25's periodic 2D box of n × n particles, two phases ρ = (1000, 2000), no gravity."""
    mat = {"C_d0": 0.5, "C_f": 0.01, "alpha0": 0.4, "beta0": 0.5, "eta0": 1.0, "eta_max": 2.0,
           "relaxation_time": 0.05, "cross_l": 1.0, "cross_N": 2.0}
    mat.update(material)
    raw = periodic_box(method, n, n, s, phases=copy.deepcopy(TWO_PHASES), material=mat,
                       fluids=[{"shape": "box", "min": [0.0, 0.0], "max": [n * s, n * s], "alpha": [0.5, 0.5]}])
    raw["solver"]["stability"] = dict(NO_STABILITY)
    return raw


#: the boxes that :func:`randomise` jitters by 0.1 s (φ errors up to 14 %) start deliberately violently: the
#: stability criteria of physics.md §B would freeze them at once, and these tests check identities, not stability
NO_STABILITY = {"enabled": False}


def randomise(sim, seed=0, vel=1e-2, jitter=0.1, drift=True):
    """Random α2 ∈ [0.2, 0.8], phase velocities (with drift unless ``drift`` is false), jitter, SPD C near I."""
    g = torch.Generator().manual_seed(seed)
    f = fluid(sim)
    N, D = f.x.shape
    dt = f.x.dtype
    a2 = 0.2 + 0.6 * torch.rand(N, generator=g, dtype=dt)
    f.alpha = torch.stack([1 - a2, a2], 1)
    v = vel * torch.randn(f.v_phase.shape, generator=g, dtype=dt)
    f.v_phase = v if drift else v[:, :1].expand_as(v).clone()
    f.x = f.x + jitter * sim.layout.s * (2 * torch.rand(f.x.shape, generator=g, dtype=dt) - 1)
    A = 0.05 * torch.randn(N, D, D, generator=g, dtype=dt)
    f.C = torch.eye(D, dtype=dt) + 0.5 * (A + A.transpose(1, 2))


# ------------------------------------------------------------------ I5: channel flows
CH_S = 0.05  # spacing of tests/flows.py's channel (20 rows across L = 1)
CH_LE = 1.0 + CH_S  # effective width: no-slip at the first wall row (physics.md I5)


def oldroyd_channel(eta_p: float, eta_f: float, lam: float, stress_form: str = "symmetric", dt: float = 5e-4,
                    t_end: float = 1.2) -> dict:
    """physics.md I5 Oldroyd-B Poiseuille (tests/flows.py channel: F = 8, ρ = 1, Morris) as a pure polymer."""
    raw = channel_scene("ours", dt=dt, t_end=t_end, phases=polymer_phases(eta_f),
                        material=polymer_material(eta_p, lam, stress_form=stress_form))
    raw["fluids"][0]["alpha"] = [0.0, 1.0]
    return raw


def run_channel(raw: dict, dt: float, sample_times, quiet: bool = True):
    """Step a channel with moving particles; returns the simulator and {t: (y, u, v_y, C)} at the samples."""
    sim = make_sim(raw, quiet=quiet)
    f = fluid(sim)
    marks = {int(round(t / dt)): t for t in sample_times}
    out = {}
    for k in range(1, max(marks) + 1):
        sim.step(dt)
        if k in marks:
            out[marks[k]] = (f.x[:, 1].numpy().copy(), f.v[:, 0].numpy().copy(), f.v[:, 1].numpy().copy(),
                             f.C.numpy().copy())
    return sim, out


def channel_errors(y, u, vy, C, t, lam, force=8.0, nu=1.0):
    """I5 figures: profile rel-L2 against the Morris series (L_e, y_e), |v_y|/peak, and away from the wall rows
    the max-norm errors of C_xy vs λ du/dy and C_xx − 1 vs 2(λ du/dy)², relative to their peaks."""
    ye = y + CH_S / 2
    ua = poiseuille_series(ye, t, force, nu, CH_LE)
    prof = float(np.linalg.norm(u - ua) / np.linalg.norm(ua))
    vy_rel = float(np.abs(vy).max() / ua.max())
    dudy = force / nu * (CH_LE / 2 - ye)
    inner = (y > 1.5 * CH_S) & (y < 1.0 - 1.5 * CH_S)
    cxy_ref = lam * dudy[inner]
    cxx_ref = 2 * (lam * dudy[inner]) ** 2
    cxy = float(np.abs(C[inner, 0, 1] - cxy_ref).max() / np.abs(cxy_ref).max())
    cxx = float(np.abs(C[inner, 0, 0] - 1 - cxx_ref).max() / np.abs(cxx_ref).max())
    return {"profile": prof, "vy": vy_rel, "cxy": cxy, "cxx": cxx}


def artificial_stress_weight(n: float = 4.0, dim: int = 2) -> float:
    """k = Σ_j f_j^n x_j ∂_x W_j / Σ_j x_j ∂_x W_j over an interior lattice (h = 2s, f = W(r)/W(s)): to leading
    order the artificial stress's pair sum is k ∇·R, so on a smooth flow it acts as the extra stress
    k R = −ε k σ₊ (physics.md §1.2; 0.674 in 2D, 0.469 in 3D at n = 4)."""
    from torchsph.kernels import cubic_spline, cubic_spline_grad
    from torchsph.lattice import lattice_offsets

    x = lattice_offsets(1.0, 2.0, dim)
    r = torch.linalg.vector_norm(x, dim=1)
    keep = (r > 0) & (r < 2.0)
    x, r = x[keep], r[keep]
    f = (cubic_spline(r, 2.0, dim) / cubic_spline(torch.tensor(1.0, dtype=r.dtype), 2.0, dim)) ** n
    g = cubic_spline_grad(x, r, 2.0, dim)
    return float((f * x[:, 0] * g[:, 0]).sum() / (x[:, 0] * g[:, 0]).sum())


def biased_channel(ye, eps: float, k: float, eta_p=0.95, eta_f=0.05, lam=0.05, force=8.0, rho=1.0, Le=CH_LE):
    """Steady I5 Oldroyd-B channel with the artificial stress's extra stress −ε k σ₊: u(y_e) and γ̇(y_e).

    Steady shear has σ = G [[2Wi², Wi], [Wi, 0]], Wi = λγ̇, whose tensile part has the shear component
    σ₊_xy = σ_xy r(Wi), r(Wi) = ½(1 + Wi/√(1 + Wi²)) (½ as Wi → 0). The x-momentum balance
    ρF(L_e/2 − y_e) = η_f γ̇ + η_p γ̇ (1 − ε k r(λγ̇)) gives γ̇(y) (bisection) and u = ∫ γ̇ dy_e from the wall;
    ε = 0 is the Newtonian steady profile F/(2ν) y_e (L_e − y_e), ν = (η_f + η_p)/ρ.
    """
    y = np.linspace(0.0, Le, 4001)
    tau = np.abs(rho * force * (Le / 2 - y))
    lo, hi = np.zeros_like(tau), tau / (eta_f + eta_p * (1 - eps * k)) + 1.0
    for _ in range(200):
        g = 0.5 * (lo + hi)
        W = lam * g
        res = eta_f * g + eta_p * g * (1 - eps * k * 0.5 * (1 + W / np.sqrt(1 + W * W))) - tau
        lo, hi = np.where(res < 0, g, lo), np.where(res < 0, hi, g)
    g = 0.5 * (lo + hi) * np.sign(Le / 2 - y)
    u = np.concatenate([[0.0], np.cumsum(0.5 * (g[1:] + g[:-1]) * np.diff(y))])
    return np.interp(ye, y, u), np.interp(ye, y, g)


def biased_channel_errors(y, u, C, eps, k, lam):
    """The I5 norms of :func:`channel_errors` (profile rel-L2; C_xy, C_xx − 1 max-norm away from the wall rows)
    against :func:`biased_channel` instead of the plain Oldroyd-B solution."""
    ye = y + CH_S / 2
    ub, gb = biased_channel(ye, eps, k, lam=lam)
    inner = (y > 1.5 * CH_S) & (y < 1.0 - 1.5 * CH_S)
    cxy_ref, cxx_ref = lam * gb[inner], 2 * (lam * gb[inner]) ** 2
    return {"profile_biased": float(np.linalg.norm(u - ub) / np.linalg.norm(ub)),
            "cxy_biased": float(np.abs(C[inner, 0, 1] - cxy_ref).max() / np.abs(cxy_ref).max()),
            "cxx_biased": float(np.abs(C[inner, 0, 0] - 1 - cxx_ref).max() / np.abs(cxx_ref).max())}


# ------------------------------------------------------------------ sub-step switches
def freeze_transport(monkeypatch) -> None:
    """Steps 1–5 only: Step 6's phase transfer returns α unchanged (physics.md U22, I3)."""
    from torchsph.methods import TransportInfo, common

    def no_transport(setup, pairs, alpha, v_phase, dt, settling=False):
        z = torch.zeros((), dtype=alpha.dtype)
        return alpha, v_phase, torch.einsum("nk,nkd->nd", alpha, v_phase), TransportInfo(z, z, torch.ones_like(z))
    monkeypatch.setattr(common, "phase_transfer", no_transport)

def momentum(sim) -> torch.Tensor:
    """Mass-weighted momentum P = Σ_i V0 Σ_k α_k ρ_k v_k (physics.md §2)."""
    f = fluid(sim)
    rho = sim.params.rho0[f.scene]
    return (sim.layout.V0 * (f.alpha * rho).unsqueeze(-1) * f.v_phase).sum((0, 1))


def momentum_scale(sim) -> float:
    """Σ_i m_i |v_i| over phases: Σ_i V0 Σ_k α_k ρ_k |v_k|."""
    f = fluid(sim)
    rho = sim.params.rho0[f.scene]
    return float((sim.layout.V0 * f.alpha * rho * f.v_phase.norm(dim=-1)).sum())


def momentum_drift(sim, steps: int = 3, dt: float = 1e-3, check=None) -> float:
    """The largest |P(t) − P(0)| / Σ m|v| over ``steps`` steps of ``dt`` (U22); ``check(info)`` after each step."""
    P0 = momentum(sim)
    worst = 0.0
    for _ in range(steps):
        info = sim.step(dt)
        if check is not None:
            check(info)
        worst = max(worst, float((momentum(sim) - P0).abs().max()) / momentum_scale(sim))
    return worst
