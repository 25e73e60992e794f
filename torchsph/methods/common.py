"""Sub-steps shared by the methods: pressure passes, the single-phase DFSPH step, mixture
precompute and phase transfer, and the end of every step (positions, walls, time).

Every function takes the run's :class:`~torchsph.methods.base.Setup`, the current
:class:`~torchsph.state.State` and the step's :class:`~torchsph.pairs.StepPairs`, and returns new
tensors; nothing is written into its inputs.

References:
    [BK17] J. Bender, D. Koschier, "Divergence-free SPH for incompressible and viscous fluids",
        IEEE TVCG 23(3) 2017. doi:10.1109/TVCG.2016.2578335
    [ZLS24] Zhang, Shen et al., "Multiphase Viscoelastic Non-Newtonian Fluid Simulation", CGF 2024.
"""
from __future__ import annotations

import torch

from .. import bonding, mixture, pressure
from ..neighbors import wrap_positions
from ..sph import scatter_sum
from ..state import SolverData, State
from ..units import dynamic_viscosity
from .base import RUNNING, Setup, StepInfo, TransportInfo

__all__ = ["scene_max", "walls_of", "new_state", "divergence_free_solve", "incompressibility_solve", "step_info", "advance",
           "baseline_viscosity", "single_phase_step", "mixture_precompute", "drag_coefficient", "pressure_pass",
           "phase_transfer",
           "phase_transfer_phase"]


def scene_max(values: torch.Tensor, scene: torch.Tensor, num_scenes: int) -> torch.Tensor:
    """(S,) max of per-particle ``values`` (N,) per scene (0 for a scene without particles)."""
    out = torch.zeros(num_scenes, dtype=values.dtype, device=values.device)
    return out.scatter_reduce(0, scene, values, reduce="amax")


def accel_max(v_after, v_before, dt, scene, num_scenes, active=None) -> torch.Tensor:
    """(S,) largest |Δv|/dt over the (``active``: (N,) bool, None: all) particles and phases: the non-pressure
    acceleration of a step."""
    dv = torch.linalg.vector_norm(v_after - v_before, dim=-1)
    if dv.dim() > 1:
        dv = dv.amax(-1)
    if active is not None:
        dv = torch.where(active, dv, torch.zeros_like(dv))
    return scene_max(dv / dt, scene, num_scenes)


def walls_of(setup: Setup, state: State):
    """(v_b, V_b) of the walls, or (None, None) for a batch without walls."""
    if setup.walls.num == 0:
        return None, None
    return state.boundary.v, setup.walls.volume


# --------------------------------------------------------------------------------------------
# pressure passes (Algorithm 1 Steps 2 and 5)
# --------------------------------------------------------------------------------------------

def divergence_free_solve(setup: Setup, state: State, pairs, v, rho, zeta, A, dt):
    """Algorithm 1 Step 2: Jacobi on v̄. Returns (pressure acceleration to distribute, SolveInfo or
    None when ``solver.divergence_solve`` is off, accumulated pressure P (N,) in Pa)."""
    sv = setup.solver
    if not sv.divergence_solve:
        return torch.zeros_like(v), None, state.solver.pressure_div
    vb, _ = walls_of(setup, state)
    p_init = state.solver.pressure_div if sv.warm_start else None
    _, a, P, info = pressure.solve_divergence(
        pairs.op, v, vb, dt, A, rho, zeta, pairs.n_neighbors, sv.n_min, pairs.scene, setup.layout.num_scenes,
        pairs.counts, sv.max_divergence_error, sv.min_iterations_div, sv.max_iterations, p_init=p_init,
        phi=pairs.phi, mode=sv.div_pass, A_ref=pairs.A_ref, fuse=setup.fuse)
    return a, info, P


def incompressibility_solve(setup: Setup, state: State, pairs, v, rho, zeta, A, dt):
    """Algorithm 1 Step 5: Jacobi on φ − 1 + dt Dφ/Dt. Returns (pressure acceleration, SolveInfo, P)."""
    sv = setup.solver
    vb, _ = walls_of(setup, state)
    p_init = state.solver.pressure if sv.warm_start else None
    _, a, P, info = pressure.solve_incompressibility(
        pairs.op, pairs.phi, v, vb, dt, A, rho, zeta, pairs.scene, setup.layout.num_scenes, pairs.counts,
        sv.max_volume_error, sv.min_iterations, sv.max_iterations, p_init=p_init,
        A_ref=pairs.A_ref, fuse=setup.fuse)
    return a, info, P


def step_info(setup: Setup, pairs, info_div, info_inc, **extra) -> StepInfo:
    """StepInfo with the per-scene volume errors at x^n: mean (φ − 1)+ and max (φ − 1)."""
    S = setup.layout.num_scenes
    over = (pairs.phi - 1.0).clamp_min(0.0)
    err = pairs.phi - 1.0
    if pairs.active is not None:  # emitters' inactive slots: in no sum (mean over the active counts)
        over = torch.where(pairs.active, over, torch.zeros_like(over))
        err = torch.where(pairs.active, err, torch.full_like(err, -torch.inf))
    mx = torch.full((S,), -torch.inf, dtype=over.dtype, device=over.device)
    mx = mx.scatter_reduce(0, pairs.scene, err, reduce="amax")
    mean = scatter_sum(over, pairs.scene, S) / pairs.counts
    extra.setdefault("clamps", torch.zeros(S, dtype=torch.long, device=over.device))
    return StepInfo(div=info_div, inc=info_inc, mean_volume_error=mean, max_volume_error=mx, **extra)


def advance(setup: Setup, fluid, v_move, dt):
    """Step 6 positions x += dt v_move (wrapped on periodic axes): the fluid state with the new x.

    Time and the walls prescribed at t + dt are the driver's (:meth:`torchsph.simulate.Simulator.step`):
    ``t`` is a host float that compiled phases never see; ``dt`` here may be a 0-d tensor."""
    lay = setup.layout
    x = fluid.x + dt * v_move
    if any(lay.periodic):
        x = wrap_positions(x, lay.periodic, lay.box_min, lay.box_max)
    return fluid.replace(x=x)


def new_state(state: State, fluid, P, P_div) -> State:
    """The state after a step: new fluid and pressures, the boundary and t still those of ``state``."""
    return State(fluid=fluid, boundary=state.boundary, solver=SolverData(pressure=P, pressure_div=P_div), t=state.t)


# --------------------------------------------------------------------------------------------
# single-phase DFSPH (the baselines dfsph_ev and dfsph_iv)
# --------------------------------------------------------------------------------------------

def baseline_viscosity(setup: Setup, state: State, pairs, v, rho=None) -> torch.Tensor:
    """μ_i of the single-phase baselines from the scene's ``viscosity`` block, as the scene reads it (Pa s, or
    m²/s with ``viscosity_units: kinematic``); with the particles' density ``rho`` (N,) the dynamic μ_i in Pa s
    (ρ_i ν_i where kinematic, physics.md A6).

    Newtonian: ``viscosity.eta``; Cross (eq. 28): shear rate from the velocity gradient of v
    (with the walls' velocities under no-slip), γ = sqrt(½ tr((L + Lᵀ)²)).
    """
    from ..rheology import DIFF_SHEAR_EPS, shear_rate
    from ..viscoelastic import velocity_gradient
    from ..viscosity import particle_viscosity

    pv, model = setup.params.viscosity, setup.viscosity_model
    sc = pairs.scene
    gamma = None
    if model == "cross":
        vb, Vb = walls_of(setup, state)
        L = velocity_gradient(pairs.ff, pairs.fb, v, vb, setup.layout.V0, Vb, setup.solver.wall_bc)
        gamma = shear_rate(L, eps=DIFF_SHEAR_EPS if setup.diff_mode else 0.0)
    mu = particle_viscosity(model, pv.eta[sc], gamma, pv.eta_zero[sc], pv.eta_inf[sc],
                            pv.cross_l[sc], pv.cross_N[sc])
    return mu if rho is None else dynamic_viscosity(mu, rho, setup.params.kinematic[sc])


def single_phase_step(setup: Setup, viscous_update, fusable: bool = True):
    """The DFSPH step [BK17] of both single-phase baselines, with the viscosity as a callback.

    1. precompute ρ and the factor A (ζ ≡ 1);  2. divergence-free solve;  3. gravity, then
    ``viscous_update(state, pairs, v, μ, ρ, dt) -> (v_new, iterations or None)`` with μ from the
    ``viscosity`` block;  5. incompressibility solve;  6. positions. K phases move together.
    Each phase goes through ``setup.fuse`` (compiled or eager); ``fusable=False`` keeps the viscosity
    phase eager (an implicit solve with its own convergence checks).
    """
    params, fuse, S = setup.params, setup.fuse, setup.layout.num_scenes

    def precompute(f, pairs):
        rho = mixture.mixture_density(f.alpha, params.rho0[pairs.scene])
        zeta = torch.ones_like(rho)
        return rho, zeta, pressure.dfsph_factor(pairs.op, rho, zeta), f.v

    def body_forces(state, pairs, v, a_div, rho, dt):
        v_div = v + dt * a_div
        v = v_div + dt * params.gravity[pairs.scene]
        v, visc_iters = viscous_update(state, pairs, v, baseline_viscosity(setup, state, pairs, v, rho), rho, dt)
        return v, v_div, visc_iters, accel_max(v, v_div, dt, pairs.scene, S, pairs.active)

    def finish(state, pairs, v, a_inc, P, P_div, dt):
        v = v + dt * a_inc
        f = state.fluid
        return advance(setup, f.replace(v_phase=v.unsqueeze(1).expand_as(f.v_phase).clone()), v, dt)

    precompute, finish = fuse(precompute), fuse(finish)
    body_forces = fuse(body_forces) if fusable else body_forces
    info_fn = fuse(step_info)

    def step(state: State, pairs, dt, switches=RUNNING):
        timer = switches.timer
        with timer("precompute"):
            rho, zeta, A, v = precompute(state.fluid, pairs)
        with timer("divergence"):
            a_div, info_div, P_div = divergence_free_solve(setup, state, pairs, v, rho, zeta, A, dt)
        with timer("viscosity"):
            v, v_div, visc_iters, a_max = body_forces(state, pairs, v, a_div, rho, dt)
        with timer("incompressibility"):
            a_inc, info_inc, P = incompressibility_solve(setup, state, pairs, v, rho, zeta, A, dt)
        new = new_state(state, finish(state, pairs, v, a_inc, P, P_div, dt), P, P_div)
        return new, info_fn(setup, pairs, info_div, info_inc, viscosity_iterations=visc_iters, max_accel=a_max)
    return step


# --------------------------------------------------------------------------------------------
# the mixture model (ours, imm)
# --------------------------------------------------------------------------------------------

def mixture_precompute(setup: Setup, state: State, pairs, dynamic_drag: bool):
    """Algorithm 1 Step 1: ρ̄ (eq. 6), C_d (eq. 32), f_k and ζ (eqs. 11, 26), factor A (physics.md §A.1).

    Returns (rho, rho0 per particle (N, K), alpha2, Cd, fk, zeta, A).
    """
    f = state.fluid
    rho0 = setup.params.rho0[pairs.scene]
    rho = mixture.mixture_density(f.alpha, rho0)
    alpha2 = f.alpha[:, 1]
    Cd = drag_coefficient(setup, pairs, alpha2, dynamic_drag)
    fk = mixture.distribution_factor(f.alpha, rho0, Cd, rho_bar=rho)
    zeta = mixture.mobility(f.alpha, fk) if setup.solver.mobility_correction else torch.ones_like(rho)
    A = pressure.dfsph_factor(pairs.op, rho, zeta)
    return rho, rho0, alpha2, Cd, fk, zeta, A


def drag_coefficient(setup: Setup, pairs, alpha2, dynamic: bool):
    """C_d per particle (eq. 32) on the step's pairs, with the batch's ``bond_normalise``: the bonding
    network when ``dynamic``, else the constant C_d0 (IMM)."""
    return bonding.drag_coefficient(pairs.ff, alpha2, setup.layout.V0, setup.params.material.C_d0[pairs.scene],
                                    normalise=setup.material.bond_normalise, dynamic=dynamic)


def pressure_pass(setup: Setup, state: State, pairs, solve, alpha, v_phase, rho, zeta, fk, A, dt):
    """Steps 2 / 5: ``solve`` (a pressure pass above) on v̄, then distribute the pressure acceleration
    to the phases (eq. 11). Returns (v_phase, SolveInfo, P)."""
    v = setup.fuse(mixture.mixture_velocity)(alpha, v_phase)
    a, info, P = solve(setup, state, pairs, v, rho, zeta, A, dt)
    return setup.fuse(mixture.distribute)(v_phase, a, fk, dt), info, P


def phase_transfer_phase(setup: Setup):
    """:func:`phase_transfer` as a step phase ``(pairs, alpha, v_phase, dt, settling)``: compiled through
    ``setup.fuse`` unless the limiter iterates with host checks (``imm_exclusion``)."""
    def transfer(pairs, alpha, v_phase, dt, settling):
        return phase_transfer(setup, pairs, alpha, v_phase, dt, settling)
    return transfer if setup.solver.transport_limiter == "imm_exclusion" else setup.fuse(transfer)


def phase_transfer(setup: Setup, pairs, alpha, v_phase, dt, settling: bool = False):
    """Step 6: phase transfer (eqs. 13–14) with the conservative limiter; none while ``settling``.

    Returns (alpha_new, v_phase_new, v5 the Step-5 v̄ that moves the particles, TransportInfo).
    """
    v5 = mixture.mixture_velocity(alpha, v_phase)
    if settling:  # a settling scene keeps its mixture (physics.md: α neither drifts nor moves)
        z = alpha.new_zeros(())
        return alpha, v_phase, v5, TransportInfo(z, z, alpha.new_ones(()))
    alpha_new, v_new, diag = mixture.phase_transport(
        pairs.ff, alpha, v_phase, v5, setup.layout.V0, setup.params.material.C_f[pairs.scene], dt,
        limiter=setup.solver.transport_limiter)
    if pairs.active is not None and alpha.shape[0]:  # the fraction of the active particles (a lone slot: θ = 1)
        diag["frac_limited"] = diag["frac_limited"] * alpha.shape[0] / pairs.active.sum().clamp_min(1)
    return alpha_new, v_new, v5, TransportInfo(**diag)
