"""Step 4 of ``ours`` with ``material.ct_integrator: semi_implicit`` (physics.md Step 4.3).

The physics is in :mod:`torchsph.semi_implicit`.

:func:`coupled_step4` builds the phase that replaces the explicit conformation update and stress force
(Steps 4.1–4.5) by the trapezoidal conformation–velocity update: the fused pieces (set-up, operator, finish)
go through ``setup.fuse``; the BiCGSTAB loop between them is eager, with one host sync per iteration.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import torch

from .. import mixture, rheology, semi_implicit, viscoelastic
from ..units import dynamic_viscosity
from ..sph import scatter_sum
from .base import Setup
from .common import accel_max, walls_of

__all__ = ["CoupledSystem", "coupled_step4"]


class CoupledSystem(NamedTuple):
    """The linear system of one coupled step, (I − θ²dt² A) δv = rhs, and what its finish needs."""

    v_star: torch.Tensor  # (N, D) post-Step-3 mixture velocity v*
    L_star: torch.Tensor  # (N, D, D) L(v*)
    eta_s: torch.Tensor  # (N,) η_s from L* (eqs. 29–31)
    G: torch.Tensor  # (N,) c η_s/τ_σ
    zeta: torch.Tensor  # (N,) Σ_k α_k f_k
    lam: torch.Tensor  # (N,) λ
    b_rate: torch.Tensor  # (N,) β rate of the (C − I) C term
    pred: semi_implicit.Predictor
    rhs: torch.Tensor  # (N, D) dt ζ/ρ̄ ∇·σ̄_θ at δv = 0
    operator: Callable  # δv → (I − θ²dt² A) δv


def coupled_step4(setup: Setup, solution_viscosity: Callable):
    """The semi-implicit Step 4 of ``ours``: ``step4(state, pairs, v_phase, alpha2, beta, rho, fk, v_div, dt)
    -> (v_phase, C, eta_s, clamps (S,), max_accel (S,), torchsph.krylov.KrylovInfo)``, plus ``system(...)`` (the same
    arguments but ``v_div``) that returns the :class:`CoupledSystem` (for tests).

    ``solution_viscosity(setup, alpha2, gamma, scene)`` is η_s of eqs. 29–31 (``ours``' own).
    """
    p, m, sv, lay = setup.params, setup.material, setup.solver, setup.layout
    S, cf, th = lay.num_scenes, m.convected_form, sv.ct_theta
    eps_C = viscoelastic.EPS_C

    def grad(state, pairs, v, at_rest: bool):
        vb, Vb = walls_of(setup, state)
        if at_rest and vb is not None:
            vb = torch.zeros_like(vb)
        return viscoelastic.velocity_gradient(pairs.ff, pairs.fb, v, vb, lay.V0, Vb, sv.wall_bc,
                                              grad_correction=sv.grad_correction)

    def div(state, pairs, sigma):
        _, Vb = walls_of(setup, state)
        return viscoelastic.stress_divergence(pairs.ff, pairs.fb, sigma, lay.V0, Vb, sv.wall_bc, form=m.stress_form)

    def prepare(state, pairs, v_phase, alpha2, beta, rho, fk, dt):  # Steps 4.1–4.2, the predictor and r
        f, sc = state.fluid, pairs.scene
        v = mixture.mixture_velocity(f.alpha, v_phase)
        L = grad(state, pairs, v, False)
        eta_s = solution_viscosity(setup, alpha2, rheology.shear_rate(L), sc)
        lam = p.material.relaxation_time[sc]
        # G = c η_s,dyn/τ_σ: η_s as the scene reads it, ρ̄ν where kinematic (physics.md A6)
        G = alpha2 * dynamic_viscosity(eta_s, rho, p.kinematic[sc]) / viscoelastic.stress_time(lam, m.stress_time_scale)
        b_rate = viscoelastic.beta_rate(beta, lam, m.beta_scaling, alpha2)
        zeta = mixture.mobility(f.alpha, fk)
        pred = semi_implicit.predict(f.C, L, dt, lam, b_rate, convected_form=cf, eps_C=eps_C)
        w = (dt * zeta / rho).unsqueeze(1)
        rhs = w * div(state, pairs, semi_implicit.theta_stress(G, pred, None, dt, theta=th, convected_form=cf))
        return v, L, eta_s, G, zeta, lam, b_rate, pred, rhs

    def apply(state, pairs, x, G, zeta, rho, pred, dt):  # (I − θ²dt² A) x: one gradient, one divergence pass
        Gc = G.reshape(G.shape + (1, 1))
        J = semi_implicit.cayley_tangent(pred, viscoelastic._stretch_gradient(grad(state, pairs, x, True), cf), dt)
        return x - (th * th * dt * zeta / rho).unsqueeze(1) * div(state, pairs, Gc * J)

    def finish(state, pairs, x, L_star, G, lam, b_rate, pred, v_phase, v_div, rho, fk, dt):
        f, sc = state.fluid, pairs.scene
        sigma = semi_implicit.theta_stress(G, pred, grad(state, pairs, x, True), dt, theta=th, convected_form=cf)
        a = div(state, pairs, sigma) / rho.unsqueeze(1)
        v_phase = mixture.distribute(v_phase, a, fk, dt)
        L_new = grad(state, pairs, mixture.mixture_velocity(f.alpha, v_phase), False)
        C, flags = semi_implicit.finish_conformation(pred, L_star, L_new, dt, lam, b_rate, theta=th,
                                                     convected_form=cf, eps_C=eps_C)
        return v_phase, C, scatter_sum(flags.long(), sc, S), accel_max(v_phase, v_div, dt, sc, S, pairs.active)

    prepare_f, apply_f, finish_f = setup.fuse(prepare), setup.fuse(apply), setup.fuse(finish)

    def system(state, pairs, v_phase, alpha2, beta, rho, fk, dt) -> CoupledSystem:
        v, L, eta_s, G, zeta, lam, b_rate, pred, rhs = prepare_f(state, pairs, v_phase, alpha2, beta, rho, fk, dt)

        def operator(x):
            return apply_f(state, pairs, x, G, zeta, rho, pred, dt)
        return CoupledSystem(v, L, eta_s, G, zeta, lam, b_rate, pred, rhs, operator)

    def step4(state, pairs, v_phase, alpha2, beta, rho, fk, v_div, dt):
        s = system(state, pairs, v_phase, alpha2, beta, rho, fk, dt)
        x, info = semi_implicit.solve(s.operator, s.rhs, pairs.scene, S, sv.ct_tolerance, sv.ct_max_iterations)
        v_phase, C, clamps, a_max = finish_f(state, pairs, x, s.L_star, s.G, s.lam, s.b_rate, s.pred,
                                             v_phase, v_div, rho, fk, dt)
        return v_phase, C, s.eta_s, clamps, a_max, info

    step4.system = system
    return step4

