"""Time-step sequences of the solvers, selected by name (DESIGN §3, STYLE §1).

Each method is a short, readable list of named sub-steps, mirroring Algorithm 1 of the paper
(precompute → divergence-free solve → advection → [viscous / viscoelastic forces] →
incompressibility solve → finalize). Every sub-step is a call into a physics module; the
driver (:mod:`torchsph.simulate`) owns neighbours, time, boundaries, output and failure
detection.

Registered methods:
    ``dfsph_ev``  DFSPH (volume form) with explicit Laplacian viscosity — the paper's DFSPH_ev.
    ``ours``      Algorithm 1 of the paper: implicit mixture model + VFSPH + conformation tensor.
    ``imm``       the IMM baseline: same mixture model, Newtonian phase viscosities, constant C_d.
    ``dfsph_iv``  DFSPH with the implicit viscosity of Weiler et al. 2018 (the paper's DFSPH_iv).

References:
    [BK17] Bender, Koschier 2017, doi:10.1109/TVCG.2016.2578335 (DFSPH).
    [XWW+23] Y. Xu, X. Wang, J. Wang et al., "An Implicitly Stable Mixture Model for Dynamic
        Multi-fluid Simulations" (IMM), SIGGRAPH Asia 2023 Conference Papers.
    [ZLS24] Zhang, Shen et al., "Multiphase Viscoelastic Non-Newtonian Fluid Simulation", CGF 2024.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from . import pressure
from .viscosity import explicit_viscosity_accel, implicit_viscosity_solve

__all__ = ["METHODS", "register", "StepInfo", "get_method"]

METHODS: dict = {}
INFO: dict = {}


@dataclass(frozen=True)
class MethodInfo:
    """What the configuration needs to know about a method: its phases."""

    name: str
    num_phases: int | None  # required number of phases (None: any; all phases move together)

    def default_phases(self) -> list[dict]:
        water = {"name": "water", "density": 1000.0, "viscosity": 0.01}
        if self.num_phases == 2:
            return [water, {"name": "polymer", "density": 1000.0, "viscosity": 1.0}]
        return [water]

    def check_phases(self, phases, where: str) -> None:
        from .config import ConfigError

        if self.num_phases is not None and len(phases) != self.num_phases:
            names = [ph.name for ph in phases]
            raise ConfigError(f"config error: {where} = {names!r}: method {self.name} needs exactly "
                              f"{self.num_phases} phases (water, polymer)")


def register(name: str, num_phases: int | None = None):
    def deco(fn):
        METHODS[name] = fn
        INFO[name] = MethodInfo(name, num_phases)
        return fn
    return deco


def get_method(name: str):
    if name not in METHODS:
        raise ValueError(f"method {name!r} is not available; available: {', '.join(sorted(METHODS))}")
    return METHODS[name]


def method_names() -> tuple:
    return tuple(METHODS)


def method_info(name: str) -> MethodInfo:
    return INFO[name]


@dataclass
class StepInfo:
    """Per-scene figures of one step (tensors of shape (S,))."""

    div: pressure.SolveInfo | None
    inc: pressure.SolveInfo
    mean_volume_error: torch.Tensor
    max_volume_error: torch.Tensor
    v_move: torch.Tensor | None = None  # velocity that moves the particles in Step 6 (default: v̄ after the step)
    extra: dict | None = None  # per-particle fields (viscosity, drag) and transport/C diagnostics
    viscosity_iterations: torch.Tensor | None = None  # (S,) CG iterations of an implicit viscosity solve


# --------------------------------------------------------------------------------------------
# Shared sub-steps
# --------------------------------------------------------------------------------------------

def divergence_free_solve(sim, g, v: torch.Tensor, rho, zeta, dt: float):
    """Algorithm 1 Step 2: Jacobi on v̄; returns (pressure acceleration to distribute, SolveInfo)."""
    sc = sim.solver_cfg
    if not sc.divergence_solve:
        return torch.zeros_like(v), None
    p_init = 0.5 * sim.batch.fluid.pressure_div if sc.warm_start else None
    _, a, P, info = pressure.solve_divergence(
        g.op, v, sim.batch.boundary.v, dt, g.A, rho, zeta, g.n_neighbors, sc.n_min, g.scene,
        sim.num_scenes, g.counts, sc.max_divergence_error, sc.min_iterations_div, sc.max_iterations,
        p_init=p_init, phi=g.phi, mode=sc.div_pass, A_min=g.A_min)
    sim.batch.fluid.pressure_div = P
    return a, info


def incompressibility_solve(sim, g, v: torch.Tensor, rho, zeta, dt: float):
    """Algorithm 1 Step 5: Jacobi on φ − 1 + dt Dφ/Dt; returns (pressure acceleration, SolveInfo)."""
    sc = sim.solver_cfg
    p_init = 0.5 * sim.batch.fluid.pressure if sc.warm_start else None
    _, a, P, info = pressure.solve_incompressibility(
        g.op, g.phi, v, sim.batch.boundary.v, dt, g.A, rho, zeta, g.scene, sim.num_scenes, g.counts,
        sc.max_volume_error, sc.min_iterations, sc.max_iterations, p_init=p_init, A_min=g.A_min)
    sim.batch.fluid.pressure = P
    return a, info


def baseline_viscosity(sim, g, v: torch.Tensor) -> torch.Tensor:
    """μ_i (Pa s) of the single-phase baselines from the scene's ``viscosity`` block.

    Newtonian: ``viscosity.eta``; Cross (eq. 28): shear rate from the velocity gradient of v
    (with the walls' velocities under no-slip), γ = sqrt(½ tr((L + Lᵀ)²)).
    """
    from .rheology import shear_rate
    from .viscoelastic import velocity_gradient
    from .viscosity import particle_viscosity

    b = sim.batch
    p = b.params
    sc = g.scene
    pv = p.viscosity
    model = pv.model
    gamma = None
    if model == "cross":
        bd = b.boundary
        L = velocity_gradient(g.ff, g.fb, v, bd.v if bd.num else None, b.V0, bd.volume if bd.num else None,
                              sim.solver_cfg.wall_bc)
        gamma = shear_rate(L)
    return particle_viscosity(model, pv.eta[sc], gamma, pv.eta_zero[sc], pv.eta_inf[sc],
                              pv.cross_l[sc], pv.cross_N[sc])


def _finish(sim, g, info_div, info_inc) -> StepInfo:
    over = (g.phi - 1.0).clamp_min(0.0)
    mx = torch.full((sim.num_scenes,), -torch.inf, dtype=over.dtype, device=over.device)
    mx = mx.scatter_reduce(0, g.scene, g.phi - 1.0, reduce="amax")
    from .sph import scatter_sum
    mean = scatter_sum(over, g.scene, sim.num_scenes) / g.counts
    return StepInfo(div=info_div, inc=info_inc, mean_volume_error=mean, max_volume_error=mx)


# --------------------------------------------------------------------------------------------
# DFSPH with explicit viscosity (the paper's DFSPH_ev baseline)
# --------------------------------------------------------------------------------------------

def _single_phase_step(sim, g, dt: float, viscous_update) -> StepInfo:
    """The DFSPH step [BK17] of both single-phase baselines, with the viscosity as a callback.

    1. precompute (the driver: pairs, φ, A);  2. divergence-free solve;  3. gravity, then
    ``viscous_update(v, μ) -> (v_new, iterations or None)`` with μ from the ``viscosity`` block;
    5. incompressibility solve;  6. positions (the driver). K phases move together.
    """
    b = sim.batch
    f, p = b.fluid, b.params
    rho = g.rho
    zeta = torch.ones_like(rho)
    v = f.v
    a_div, info_div = divergence_free_solve(sim, g, v, rho, zeta, dt)
    v = v + dt * a_div
    v = v + dt * p.gravity[g.scene]
    v, visc_iters = viscous_update(v, baseline_viscosity(sim, g, v))
    a_inc, info_inc = incompressibility_solve(sim, g, v, rho, zeta, dt)
    v = v + dt * a_inc
    f.v_phase = v.unsqueeze(1).expand_as(f.v_phase).clone()
    out = _finish(sim, g, info_div, info_inc)
    out.viscosity_iterations = visc_iters
    return out


def _walls(sim):
    bd = sim.batch.boundary
    return (bd.v, bd.volume) if bd.num else (None, None)


@register("dfsph_ev")
def step_dfsph_ev(sim, g, dt: float) -> StepInfo:
    """One DFSPH_ev step: DFSPH [BK17] in volume form with explicit viscosity (Newtonian or the
    Cross model of eq. 28; Monaghan or Morris operator) — the paper's DFSPH_ev baseline."""
    b, sc = sim.batch, sim.solver_cfg
    vb, Vb = _walls(sim)

    def explicit(v, mu):
        a = explicit_viscosity_accel(g.ff, g.fb, v, vb, b.V0, Vb, mu, g.rho, b.dim, sc.visc_operator,
                                     sc.wall_bc)
        return v + dt * a, None
    return _single_phase_step(sim, g, dt, explicit)


@register("dfsph_iv")
def step_dfsph_iv(sim, g, dt: float) -> StepInfo:
    """One DFSPH_iv step: DFSPH [BK17] with the implicit viscosity of Weiler et al. 2018, solved by
    CG per scene (:func:`torchsph.viscosity.implicit_viscosity_solve`); no viscous dt limit."""
    b, sc = sim.batch, sim.solver_cfg
    vb, Vb = _walls(sim)

    def implicit(v, mu):
        v, cg = implicit_viscosity_solve(g.ff, g.fb, v, vb, b.V0, Vb, mu, g.rho, dt, b.dim, g.scene,
                                         sim.num_scenes, tol=sc.cg_tolerance, max_iter=sc.cg_max_iterations,
                                         wall_bc=sc.wall_bc, operator=sc.visc_operator)
        return v, cg.iterations
    return _single_phase_step(sim, g, dt, implicit)


# --------------------------------------------------------------------------------------------
# The paper's method (Algorithm 1) and the IMM baseline
# --------------------------------------------------------------------------------------------

def _mixture_precompute(sim, g, dynamic_drag: bool):
    """Algorithm 1 Step 1: v̄ (eq. 5), ρ̄ (eq. 6), C_d (eq. 32), f_k and ζ (eqs. 11, 26), factor A."""
    from . import bonding, mixture

    b = sim.batch
    f, p, m = b.fluid, b.params, b.configs[0].material
    sc = g.scene
    rho0 = p.rho0[sc]
    rho = mixture.mixture_density(f.alpha, rho0)
    alpha2 = f.alpha[:, 1]
    Cd = bonding.drag_coefficient(g.ff, alpha2, b.V0, p.material.C_d0[sc], normalise=m.bond_normalise,
                                  dynamic=dynamic_drag)
    fk = mixture.distribution_factor(f.alpha, rho0, Cd, rho_bar=rho)
    zeta = mixture.mobility(f.alpha, fk) if sim.solver_cfg.mobility_correction else torch.ones_like(rho)
    A = pressure.dfsph_factor(g.op, rho, zeta)
    g.A, g.rho = A, rho
    return rho, rho0, alpha2, Cd, fk, zeta


def _pressure_pass(sim, g, which: str, rho, zeta, fk, dt):
    """Steps 2 / 5: solve on v̄, then distribute the pressure acceleration to the phases (eq. 11)."""
    from . import mixture

    f = sim.batch.fluid
    v = mixture.mixture_velocity(f.alpha, f.v_phase)
    if which == "div":
        a, info = divergence_free_solve(sim, g, v, rho, zeta, dt)
    else:
        a, info = incompressibility_solve(sim, g, v, rho, zeta, dt)
    f.v_phase = mixture.distribute(f.v_phase, a, fk, dt)
    return info


def _transport(sim, g, dt):
    """Step 6: phase transfer (eqs. 13–14) with the conservative limiter; returns the Step-5 v̄."""
    from . import mixture

    b = sim.batch
    f = b.fluid
    v5 = mixture.mixture_velocity(f.alpha, f.v_phase)
    f.alpha, f.v_phase, diag = mixture.phase_transport(
        g.ff, f.alpha, f.v_phase, v5, b.V0, b.params.material.C_f[g.scene], dt,
        limiter=sim.solver_cfg.transport_limiter)
    return v5, diag


@register("ours", num_phases=2)
def step_ours(sim, g, dt: float) -> StepInfo:
    """One step of Algorithm 1 [ZLS24]: mixture model + VFSPH + conformation-tensor viscoelasticity.

    1. precompute v̄, ρ̄, C_d (bonding network, eq. 32), β (eq. 27), f_k, ζ, factor A;
    2. divergence-free solve, distribute by eq. 11;
    3. gravity and the IMM-form solvent viscosity η_f (PHYSICS §3.3b);
    4. velocity gradient, shear rate, η_s (eqs. 29–31), conformation update (eq. 18),
       polymer stress (eqs. 16, 19, 20) and its symmetric divergence (eq. 25), distributed by eq. 26;
    5. incompressibility solve, distribute by eq. 11;
    6. phase transport (eqs. 13–14); positions move with the Step-5 v̄ (driver).
    """
    from . import mixture, rheology, viscoelastic

    b = sim.batch
    f, p, m = b.fluid, b.params, b.configs[0].material
    sc = g.scene
    bd = b.boundary
    Vb = bd.volume if bd.num else None
    wall_bc = sim.solver_cfg.wall_bc
    # Step 1
    rho, rho0, alpha2, Cd, fk, zeta = _mixture_precompute(sim, g, m.dynamic_drag)
    beta = rheology.thinning_factor(alpha2, p.material.beta0[sc], p.material.alpha0[sc], p.material.epsilon[sc])
    # Step 2
    info_div = _pressure_pass(sim, g, "div", rho, zeta, fk, dt)
    # Step 3: solvent viscosity from the post-Step-2 velocities, then gravity
    if m.solvent_visc == "imm":
        v = mixture.mixture_velocity(f.alpha, f.v_phase)
        a_f = mixture.solvent_viscosity_accel(g.ff, g.fb, f.v_phase, v, bd.v if bd.num else None, rho, Cd,
                                              p.phase_viscosity[sc, 0], b.V0, Vb, dim=b.dim, wall_bc=wall_bc,
                                              viscosity_units=m.viscosity_units,
                                              operator=sim.solver_cfg.visc_operator)
        f.v_phase = f.v_phase + dt * a_f
    f.v_phase = f.v_phase + dt * p.gravity[sc].unsqueeze(1)
    # Step 4: viscoelastic solver
    v = mixture.mixture_velocity(f.alpha, f.v_phase)
    L = viscoelastic.velocity_gradient(g.ff, g.fb, v, bd.v if bd.num else None, b.V0, Vb, wall_bc,
                                       grad_correction=sim.solver_cfg.grad_correction)
    gamma = rheology.shear_rate(L)
    eta_s = rheology.effective_viscosity(alpha2, gamma, p.material.eta0[sc], p.material.eta_max[sc], p.material.alpha0[sc],
                                         p.material.cross_l[sc], p.material.cross_N[sc], p.material.kappa_n[sc], p.material.epsilon[sc],
                                         delta_kappa=p.material.kappa_delta[sc], variant=m.rheology_variant)
    f.C, n_clamped = viscoelastic.update_conformation(
        f.C, L, dt, p.material.relaxation_time[sc], beta, integrator=m.ct_integrator,
        convected_form=m.convected_form, beta_scaling=m.beta_scaling)
    sigma = viscoelastic.polymer_stress(f.C, alpha2, eta_s, p.stress_time_scale[sc])
    M = viscoelastic.stress_divergence(g.ff, g.fb, sigma, b.V0, Vb, wall_bc, form=m.stress_form)
    f.v_phase = mixture.distribute(f.v_phase, M / rho.unsqueeze(1), fk, dt)
    # Step 5
    info_inc = _pressure_pass(sim, g, "inc", rho, zeta, fk, dt)
    # Step 6
    v5, tdiag = _transport(sim, g, dt)
    out = _finish(sim, g, info_div, info_inc)
    out.v_move = v5
    out.extra = {"viscosity": eta_s, "drag": Cd, "clamps": n_clamped, **tdiag}
    return out


@register("imm", num_phases=2)
def step_imm(sim, g, dt: float) -> StepInfo:
    """One step of the IMM baseline [XWW+23] as the paper compares against it (§3.2, eq. 12).

    The same mixture model, VFSPH and phase transport as ``ours``, with constant C_d = C_d0 and
    each phase's own Newtonian viscosity μ_k (``phases[k].viscosity``, eq. 12 in the IMM-code form
    of PHYSICS §3.3b) instead of the viscoelastic stress. No conformation tensor.
    """
    from . import mixture

    b = sim.batch
    f, p, m = b.fluid, b.params, b.configs[0].material
    sc = g.scene
    bd = b.boundary
    Vb = bd.volume if bd.num else None
    rho, rho0, alpha2, Cd, fk, zeta = _mixture_precompute(sim, g, dynamic_drag=False)
    info_div = _pressure_pass(sim, g, "div", rho, zeta, fk, dt)
    v = mixture.mixture_velocity(f.alpha, f.v_phase)
    a_v = mixture.phase_viscosity_accel(g.ff, g.fb, f.v_phase, v, bd.v if bd.num else None, rho0,
                                        p.phase_viscosity[sc], Cd, b.V0, Vb, dim=b.dim,
                                        wall_bc=sim.solver_cfg.wall_bc, viscosity_units=m.viscosity_units,
                                        operator=sim.solver_cfg.visc_operator, alpha=f.alpha)
    f.v_phase = f.v_phase + dt * (a_v + p.gravity[sc].unsqueeze(1))
    info_inc = _pressure_pass(sim, g, "inc", rho, zeta, fk, dt)
    v5, tdiag = _transport(sim, g, dt)
    out = _finish(sim, g, info_div, info_inc)
    out.v_move = v5
    visc = (f.alpha * p.phase_viscosity[sc]).sum(1)
    out.extra = {"viscosity": visc, "drag": Cd, "clamps": torch.zeros((), dtype=torch.long), **tdiag}
    return out
