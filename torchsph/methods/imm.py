"""``imm``: the IMM baseline [XWW23] as the paper compares against it ([ZLS24] §3.2, eq. 12).

The same mixture model, VFSPH and phase transport as ``ours``, with constant C_d = C_d0 and each
phase's own Newtonian viscosity μ_k (``phases[k].viscosity``, eq. 12 in the IMM-code form of
physics.md §3.3b) instead of the viscoelastic stress. No conformation tensor.

References:
    [XWW23] Y. Xu, X. Wang, J. Wang et al., "An Implicitly Stable Mixture Model for Dynamic
        Multi-fluid Simulations", SIGGRAPH Asia 2023 Conference Papers.
"""
from __future__ import annotations

import torch

from .. import mixture
from ..timestep import SAFETY, diffusion_limit, viscous_limit
from ..units import kinematic_viscosity
from ..viscosity import get_operator, monaghan1992, phase_viscosity_accel
from . import common
from .base import RUNNING, Method, Setup, register
from .common import accel_max, advance, divergence_free_solve, incompressibility_solve, mixture_precompute, \
    pressure_pass, step_info, walls_of


@register
class Imm(Method):
    name = "imm"
    fields = ("viscosity", "drag")

    def dt_limits(self, setup: Setup, state=None, info=None) -> dict:
        """physics.md §B.2 for the largest phase viscosity ν_k (μ_k/ρ_k, or μ_k where the scene reads kinematic,
        physics.md §5.3; the operator of ``visc_operator``; the drift drag uses Monaghan's pair tensor, so
        Monaghan's coefficient when it is smaller) and physics.md §B.5 for α diffusion."""
        p, lay = setup.params, setup.layout
        nu = kinematic_viscosity(p.phase_viscosity, p.rho0, p.kinematic.unsqueeze(1))
        coef = min(get_operator(setup.solver.visc_operator).EULER_DT[lay.dim], monaghan1992.EULER_DT[lay.dim])
        return {"viscosity": SAFETY * viscous_limit(nu.amax(1), lay.s, coef).min(),
                "diffusion": SAFETY * diffusion_limit(p.material.C_f, lay.s, lay.dim).min()}

    def initial_fields(self, setup: Setup, state, pairs):
        f, p = state.fluid, setup.params
        sc = pairs.scene
        return mixture_viscosity(setup, f.alpha, sc), p.material.C_d0[sc].clone()

    def make_step(self, setup: Setup):
        p, sv, lay = setup.params, setup.solver, setup.layout
        fuse = setup.fuse

        def precompute(state, pairs):
            return mixture_precompute(setup, state, pairs, dynamic_drag=False)

        def viscosity(state, pairs, v_phase, v_div, rho0, Cd, dt):
            f, sc = state.fluid, pairs.scene
            vb, Vb = walls_of(setup, state)
            v = mixture.mixture_velocity(f.alpha, v_phase)
            a_v = phase_viscosity_accel(pairs.ff, pairs.fb, v_phase, v, vb, rho0, p.phase_viscosity[sc], Cd,
                                        lay.V0, Vb, dim=lay.dim, wall_bc=sv.wall_bc,
                                        viscosity_units=p.kinematic[sc], operator=sv.visc_operator,
                                        alpha=f.alpha)
            v_phase = v_phase + dt * (a_v + p.gravity[sc].unsqueeze(1))
            return v_phase, accel_max(v_phase, v_div, dt, sc, lay.num_scenes, pairs.active)

        def finish(state, pairs, alpha, v_phase, v5, P, P_div, dt):
            f = state.fluid
            return advance(setup, f.replace(v_phase=v_phase, alpha=alpha), v5, dt), \
                mixture_viscosity(setup, f.alpha, pairs.scene)

        precompute, viscosity, finish = fuse(precompute), fuse(viscosity), fuse(finish)
        transport = common.phase_transfer_phase(setup)
        info_fn = fuse(step_info)

        def step(state, pairs, dt, switches=RUNNING):
            f, timer = state.fluid, switches.timer
            with timer("precompute"):
                rho, rho0, alpha2, Cd, fk, zeta, A = precompute(state, pairs)
            with timer("divergence"):
                v_phase, info_div, P_div = pressure_pass(setup, state, pairs, divergence_free_solve, f.alpha,
                                                         f.v_phase, rho, zeta, fk, A, dt)
            with timer("viscosity"):
                v_phase, a_max = viscosity(state, pairs, v_phase, v_phase, rho0, Cd, dt)
            with timer("incompressibility"):
                v_phase, info_inc, P = pressure_pass(setup, state, pairs, incompressibility_solve, f.alpha, v_phase,
                                                     rho, zeta, fk, A, dt)
            with timer("transport"):
                alpha, v_phase, v5, tinfo = transport(pairs, f.alpha, v_phase, dt, switches.settling)
            fluid, visc = finish(state, pairs, alpha, v_phase, v5, P, P_div, dt)
            new = common.new_state(state, fluid, P, P_div)
            return new, info_fn(setup, pairs, info_div, info_inc, viscosity=visc, drag=Cd, transport=tinfo,
                                max_accel=a_max)
        return step


def mixture_viscosity(setup: Setup, alpha, sc):
    """The IMM's mixture viscosity per particle as the scene reads it (the ``viscosity`` field): Σ_k α_k μ_k in
    Pa s, or where kinematic ν̄ = Σ_k α_k ρ_k ν_k / ρ̄ in m²/s (μ_k,dyn = ρ_k ν_k, physics.md §5.3 and A6)."""
    p = setup.params
    mu, rho0 = p.phase_viscosity[sc], p.rho0[sc]
    kin = p.kinematic[sc]
    return torch.where(kin, (alpha * rho0 * mu).sum(1) / (alpha * rho0).sum(1), (alpha * mu).sum(1))
