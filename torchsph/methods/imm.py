"""``imm``: the IMM baseline [XWW23] as the paper compares against it (§3.2, eq. 12).

The same mixture model, VFSPH and phase transport as ``ours``, with constant C_d = C_d0 and each
phase's own Newtonian viscosity μ_k (``phases[k].viscosity``, eq. 12 in the IMM-code form of
PHYSICS §3.3b) instead of the viscoelastic stress. No conformation tensor.

References:
    [XWW23] Y. Xu, X. Wang, J. Wang et al., "An Implicitly Stable Mixture Model for Dynamic
        Multi-fluid Simulations", SIGGRAPH Asia 2023 Conference Papers.
"""
from __future__ import annotations

from .. import mixture
from ..state import SolverData
from ..viscosity import phase_viscosity_accel
from . import common
from .base import Method, Setup, register
from .common import advance, divergence_free_solve, incompressibility_solve, mixture_precompute, pressure_pass, \
    step_info, walls_of


@register
class Imm(Method):
    name = "imm"
    num_phases = 2
    fields = ("viscosity", "drag")

    def initial_fields(self, setup: Setup, state, pairs):
        f, p = state.fluid, setup.params
        sc = pairs.scene
        return (f.alpha * p.phase_viscosity[sc]).sum(1), p.material.C_d0[sc].clone()

    def make_step(self, setup: Setup):
        p, m, sv, lay = setup.params, setup.material, setup.solver, setup.layout

        def step(state, pairs, dt):
            f, timer = state.fluid, setup.timer
            sc = pairs.scene
            vb, Vb = walls_of(setup, state)
            with timer("precompute"):
                rho, rho0, alpha2, Cd, fk, zeta, A = mixture_precompute(setup, state, pairs, dynamic_drag=False)
            with timer("divergence"):
                v_phase, info_div, P_div = pressure_pass(setup, state, pairs, divergence_free_solve, f.alpha,
                                                         f.v_phase, rho, zeta, fk, A, dt)
            with timer("viscosity"):
                v = mixture.mixture_velocity(f.alpha, v_phase)
                a_v = phase_viscosity_accel(pairs.ff, pairs.fb, v_phase, v, vb, rho0, p.phase_viscosity[sc], Cd,
                                            lay.V0, Vb, dim=lay.dim, wall_bc=sv.wall_bc,
                                            viscosity_units=m.viscosity_units, operator=sv.visc_operator,
                                            alpha=f.alpha)
                v_phase = v_phase + dt * (a_v + p.gravity[sc].unsqueeze(1))
            with timer("incompressibility"):
                v_phase, info_inc, P = pressure_pass(setup, state, pairs, incompressibility_solve, f.alpha, v_phase,
                                                     rho, zeta, fk, A, dt)
            with timer("transport"):
                alpha, v_phase, v5, tinfo = common.phase_transfer(setup, pairs, f.alpha, v_phase, dt)
            fluid = f.replace(v_phase=v_phase, alpha=alpha)
            new = advance(setup, state, fluid, SolverData(pressure=P, pressure_div=P_div), v5, dt)
            visc = (f.alpha * p.phase_viscosity[sc]).sum(1)
            return new, step_info(setup, pairs, info_div, info_inc, viscosity=visc, drag=Cd, transport=tinfo)
        return step
