"""``ours``: Algorithm 1 of [ZLS24] — implicit mixture model + VFSPH + conformation-tensor
viscoelasticity with the non-Newtonian mechanism and the bonding-effects network.

References:
    [ZLS24] Y. Zhang, L. Shen et al., "Multiphase Viscoelastic Non-Newtonian Fluid Simulation",
        Computer Graphics Forum (SCA 2024), Algorithm 1, eqs. 4–32.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import torch

from .. import mixture, rheology, viscoelastic
from ..sph import scatter_sum
from ..timestep import SAFETY, beta_limit, diffusion_limit, elastic_limit, euler_conformation_limit, \
    max_eigenvalue, oldroyd_b_limit, viscous_limit
from ..units import dynamic_viscosity, kinematic_viscosity
from ..viscosity import get_operator, monaghan1992, solvent_viscosity_accel
from . import common
from .base import RUNNING, Method, Setup, register
from .common import accel_max, advance, divergence_free_solve, incompressibility_solve, mixture_precompute, \
    pressure_pass, step_info, walls_of
from .ours_semi_implicit import coupled_step4


@register
class Ours(Method):
    name = "ours"
    fields = ("conformation", "viscosity", "drag")
    #: compiled 1.08-1.18x faster than eager at 35k-68k particles, 0.89-0.98x below 25k (1 CPU thread,
    #: benchmarks/throughput.py; docs/performance.md)
    cpu_compile_min_particles = 30_000

    def config_warnings(self, setup: Setup, alpha, scene) -> list[str]:
        """physics.md A5 (eq. 31 thins where it should thicken) and §3.3b (solvent viscosity too small
        against the polymer viscosity: checkerboard modes)."""
        out = []
        m = setup.params.material
        a2 = alpha[:, 1].double().cpu()
        sc = scene.cpu()

        def pc(t):
            return t.double().cpu()[sc]
        msg = rheology.thickening_warning(pc(m.eta0), pc(m.eta_max), pc(m.alpha0), pc(m.kappa_n), pc(m.kappa_delta),
                                          alpha2=a2)
        if msg:
            out.append(msg)
        eta_f = setup.params.phase_viscosity[:, 0].double().cpu()
        eta_p = m.eta0.double().cpu()
        low = eta_f < 1e-3 * eta_p
        if bool(low.any()):
            s = int(torch.nonzero(low)[0])
            u = "m^2/s" if setup.scenes[s].material.viscosity_units == "kinematic" else "Pa s"
            out.append(f"scene {setup.scenes[s].name}: solvent viscosity phases[0].viscosity = {float(eta_f[s]):g} "
                       f"{u} is below 1e-3 x eta0 = {float(eta_p[s]):g} {u}; the polymer stress alone leaves "
                       "checkerboard modes undamped (physics.md §3.3b)")
        return out

    def dt_limits(self, setup: Setup, state=None, info=None) -> dict:
        """physics.md §B: the solvent viscosity η_f (§B.2; the drift drag uses Monaghan's pair tensor, so
        Monaghan's coefficient when it is smaller), the Euler conformation update dt ≤ λ (physics.md §B.3),
        α diffusion (physics.md §B.5); with a state also the elastic limit of the stretched state
        (physics.md §B.3b: bound 3 with G·c_max, c_max the largest eigenvalue of the current C, per
        particle), the Oldroyd-B mode at the rest modulus (physics.md §B.3; the same bound at c_max = 1,
        which binds only where C is compressed), both for the current G = c η_s,dyn/τ_σ, and the β term for
        the current largest eigenvalue of C (physics.md §B.4; tr C bounds it). Viscosities as the scene
        reads them (physics.md A6).

        ``ct_integrator: semi_implicit`` (physics.md Step 4.3) drops both elastic bounds (physics.md §B.3 and physics.md
        §B.3b): the elastic coupling is trapezoidal, unconditionally stable for the linear Maxwell mode at any
        G and c_max. Still bounding: the CFL and force limits (the driver's: advection and the particle motion
        are explicit), the solvent viscosity (Step 3 stays explicit), the β term (kept as for split_exact;
        conservative, the Bernoulli solution is exact) and α diffusion (explicit transport)."""
        p, lay, m = setup.params, setup.layout, setup.material
        rho_min = p.rho0.min(dim=1).values
        nu_f = kinematic_viscosity(p.phase_viscosity[:, 0], rho_min, p.kinematic)
        coef = min(get_operator(setup.solver.visc_operator).EULER_DT[lay.dim], monaghan1992.EULER_DT[lay.dim])
        out = {"viscosity": SAFETY * viscous_limit(nu_f, lay.s, coef).min(),
               "diffusion": SAFETY * diffusion_limit(p.material.C_f, lay.s, lay.dim).min()}
        if m.ct_integrator == "euler":
            out["euler_conformation"] = SAFETY * euler_conformation_limit(p.material.relaxation_time).min()
        if state is None or info is None or info.viscosity is None:
            return out
        f = state.fluid
        sc = f.scene
        a2 = f.alpha[:, 1]
        rho, lam, G = _modulus(setup, state, info.viscosity)
        if m.ct_integrator != "semi_implicit":
            out["elastic"] = SAFETY * _active_min(elastic_limit(G, max_eigenvalue(f.C), lam, rho, lay.s, lay.dim),
                                                  f.active)
            out["oldroyd_b"] = SAFETY * _active_min(oldroyd_b_limit(G, lam, rho, lay.s, lay.dim), f.active)
        beta = rheology.thinning_factor(a2, p.material.beta0[sc], p.material.alpha0[sc], p.material.epsilon[sc])
        beta = viscoelastic.beta_rate(beta, lam, m.beta_scaling)
        c_max = f.C.diagonal(dim1=-2, dim2=-1).sum(-1)
        out["beta"] = SAFETY * _active_min(beta_limit(beta, c_max), f.active)
        return out

    def setup_limits(self, setup: Setup, state, info) -> dict:
        """:meth:`dt_limits` at the initial state, with the elastic limit of physics.md §B.3b at set-up: c_max = 1
        and the high-shear η_s (γ → ∞; the larger end of the law, so the γ = 0 end where it thins), the
        stiffest modulus the scene's law gives without stretching."""
        out = self.dt_limits(setup, state, info)
        if "elastic" in out:
            f = state.fluid
            a2 = f.alpha[:, 1]
            eta = torch.maximum(_solution_viscosity(setup, a2, torch.full_like(a2, _HIGH_SHEAR), f.scene),
                                _solution_viscosity(setup, a2, torch.zeros_like(a2), f.scene))
            rho, lam, G = _modulus(setup, state, eta)
            out["elastic"] = SAFETY * _active_min(elastic_limit(G, 1.0, lam, rho, setup.layout.s, setup.layout.dim),
                                                  f.active)
        return out

    def watched_limits(self, setup: Setup, state, info) -> dict:
        """During a fixed-dt run: the elastic limit of physics.md §B.3b for the current C and η_s."""
        if info is None or getattr(info, "viscosity", None) is None:
            return {}
        rho, lam, G = _modulus(setup, state, info.viscosity)
        lay = setup.layout
        return {"elastic": SAFETY * _active_min(elastic_limit(G, max_eigenvalue(state.fluid.C), lam, rho, lay.s, lay.dim),
                                                state.fluid.active)}

    def initial_fields(self, setup: Setup, state, pairs):
        """η_s and C_d at t = 0: eq. 32 on the initial pairs, eqs. 29–31 at γ = 0."""
        a2 = state.fluid.alpha[:, 1]
        drag = common.drag_coefficient(setup, pairs, a2, setup.material.dynamic_drag)
        return _solution_viscosity(setup, a2, torch.zeros_like(a2), pairs.scene), drag

    def make_step(self, setup: Setup):
        """One step of Algorithm 1 [ZLS24]:

        1. precompute ρ̄, C_d (bonding network, eq. 32), β (eq. 27), f_k, ζ, factor A;
        2. divergence-free solve, distribute by eq. 11;
        3. the IMM-form solvent viscosity η_f (physics.md §3.3b) from the post-Step-2 velocities, then gravity;
        4. velocity gradient, shear rate, η_s (eqs. 29–31), conformation update (eq. 18), polymer
           stress (eqs. 16, 19, 20) from the updated C and its divergence (eq. 25), distributed by eq. 26;
        4b. with ``material.bonded_drag`` (not in the paper): the network's implicit interphase drag on the
           drift (physics.md Step 1.3b);
        5. incompressibility solve, distribute by eq. 11;
        6. phase transport (eqs. 13–14); positions move with the Step-5 v̄.
        """
        m = setup.material
        ph = _phases(setup)
        transport = common.phase_transfer_phase(setup)
        info_fn = setup.fuse(step_info)
        coupled = coupled_step4(setup, _solution_viscosity) if m.ct_integrator == "semi_implicit" else None

        def step(state, pairs, dt, switches=RUNNING):
            """Algorithm 1 Steps 1–6 as phases (see :meth:`make_step`)."""
            f, timer = state.fluid, switches.timer
            with timer("precompute"):
                rho, rho0, alpha2, Cd, fk, zeta, A, beta = ph.precompute(state, pairs)
            with timer("divergence"):  # Step 2
                v_phase, info_div, P_div = pressure_pass(setup, state, pairs, divergence_free_solve, f.alpha,
                                                         f.v_phase, rho, zeta, fk, A, dt)
            v_div = v_phase
            with timer("viscosity"):
                v_phase = ph.viscosity(state, pairs, v_phase, rho, Cd, dt)
            ct = {}
            with timer("viscoelastic"):
                if coupled is not None:  # ct_integrator: semi_implicit (physics.md Step 4.3)
                    v_phase, C, eta_s, clamps, a_max, kry = coupled(state, pairs, v_phase, alpha2, beta, rho, fk,
                                                                    v_div, dt)
                    ct = {"conformation_iterations": kry.iterations, "conformation_residual": kry.residual}
                else:
                    C, clamped, eta_s = ph.conformation(state, pairs, v_phase, alpha2, beta, dt)
                    if m.ct_integrator == "euler":
                        repair = viscoelastic.spd_repair_straight_through if setup.diff_mode else viscoelastic.spd_repair
                        C = repair(C, clamped)
                    v_phase, C, eta_s, clamps, a_max = ph.stress(state, pairs, C, clamped, eta_s, v_phase, v_div,
                                                                 rho, alpha2, fk, dt)
            if m.bonded_drag:  # the network's interphase drag (not in the paper; physics.md Step 1.3b)
                with timer("bonded_drag"):
                    v_phase = ph.bonded_drag(state, pairs, v_phase, rho0, Cd, dt)
            with timer("incompressibility"):  # Step 5
                v_phase, info_inc, P = pressure_pass(setup, state, pairs, incompressibility_solve, f.alpha, v_phase,
                                                     rho, zeta, fk, A, dt)
            with timer("transport"):  # Step 6
                alpha, v_phase, v5, tinfo = transport(pairs, f.alpha, v_phase, dt, switches.settling)
            new = common.new_state(state, ph.finish(state, pairs, alpha, v_phase, C, v5, P, P_div, dt), P, P_div)
            return new, info_fn(setup, pairs, info_div, info_inc, clamps=clamps, viscosity=eta_s, drag=Cd,
                                transport=tinfo, max_accel=a_max, **ct)
        return step


class _Phases(NamedTuple):
    """The fused phases of one step of ``ours`` (:func:`_phases`)."""

    precompute: Callable
    viscosity: Callable
    conformation: Callable
    stress: Callable
    bonded_drag: Callable
    finish: Callable


def _phases(setup: Setup) -> _Phases:
    """The pure phases of Algorithm 1 that :meth:`Ours.make_step` chains, each through ``setup.fuse``."""
    p, m, sv, lay = setup.params, setup.material, setup.solver, setup.layout
    S = lay.num_scenes

    def precompute(state, pairs):  # Step 1
        rho, rho0, alpha2, Cd, fk, zeta, A = mixture_precompute(setup, state, pairs, m.dynamic_drag)
        sc = pairs.scene
        beta = rheology.thinning_factor(alpha2, p.material.beta0[sc], p.material.alpha0[sc], p.material.epsilon[sc])
        return rho, rho0, alpha2, Cd, fk, zeta, A, beta

    def viscosity(state, pairs, v_phase, rho, Cd, dt):  # Step 3: solvent viscosity (post-Step-2), gravity
        f, sc = state.fluid, pairs.scene
        vb, Vb = walls_of(setup, state)
        if m.solvent_visc == "imm":
            v = mixture.mixture_velocity(f.alpha, v_phase)
            v_phase = v_phase + dt * solvent_viscosity_accel(
                pairs.ff, pairs.fb, v_phase, v, vb, rho, Cd, p.phase_viscosity[sc, 0], lay.V0, Vb,
                dim=lay.dim, wall_bc=sv.wall_bc, viscosity_units=p.kinematic[sc], operator=sv.visc_operator)
        return v_phase + dt * p.gravity[sc].unsqueeze(1)

    def conformation(state, pairs, v_phase, alpha2, beta, dt):  # Step 4.1–4.3 (the SPD repair follows)
        f, sc = state.fluid, pairs.scene
        vb, Vb = walls_of(setup, state)
        v = mixture.mixture_velocity(f.alpha, v_phase)
        L = viscoelastic.velocity_gradient(pairs.ff, pairs.fb, v, vb, lay.V0, Vb, sv.wall_bc,
                                           grad_correction=sv.grad_correction)
        gamma = rheology.shear_rate(L, eps=rheology.DIFF_SHEAR_EPS if setup.diff_mode else 0.0)
        eta_s = _solution_viscosity(setup, alpha2, gamma, sc)
        C, clamped = viscoelastic.update_conformation(
            f.C, L, dt, p.material.relaxation_time[sc], beta, integrator=m.ct_integrator,
            convected_form=m.convected_form, beta_scaling=m.beta_scaling, repair=False,
            spectral=not setup.diff_mode)
        return C, clamped, eta_s

    def stress(state, pairs, C, clamped, eta_s, v_phase, v_div, rho, alpha2, fk, dt):  # Step 4.4–4.5
        sc = pairs.scene
        _, Vb = walls_of(setup, state)
        tau = viscoelastic.stress_time(p.material.relaxation_time[sc], m.stress_time_scale)
        # η_s as the scene reads it; the stress takes the dynamic one, ρ̄ν where kinematic (physics.md A6)
        sigma = viscoelastic.polymer_stress(C, alpha2, dynamic_viscosity(eta_s, rho, p.kinematic[sc]), tau)
        M = viscoelastic.stress_divergence(pairs.ff, pairs.fb, sigma, lay.V0, Vb, sv.wall_bc, form=m.stress_form)
        if m.artificial_stress:  # physics.md §1.2 [GMS01]
            M = M + viscoelastic.artificial_stress(pairs.ff, pairs.fb, sigma, lay.V0, Vb, sv.wall_bc,
                                                   epsilon=p.material.artificial_stress_epsilon[sc],
                                                   n=p.material.artificial_stress_n[sc], spacing=lay.s)
        v_phase = mixture.distribute(v_phase, M / rho.unsqueeze(1), fk, dt)
        return v_phase, C, eta_s, scatter_sum(clamped.long(), sc, S), accel_max(v_phase, v_div, dt, sc, S,
                                                                              pairs.active)

    def bonded_drag(state, pairs, v_phase, rho0, Cd, dt):  # before Step 5 (physics.md Step 1.3b)
        sc = pairs.scene
        return mixture.bonded_drift_drag(state.fluid.alpha, v_phase, rho0, Cd, p.material.C_d0[sc],
                                         p.material.relaxation_time[sc], dt)

    def finish(state, pairs, alpha, v_phase, C, v5, P, P_div, dt):
        return advance(setup, state.fluid.replace(v_phase=v_phase, alpha=alpha, C=C), v5, dt)

    fuse = setup.fuse
    return _Phases(fuse(precompute), fuse(viscosity), fuse(conformation), fuse(stress), fuse(bonded_drag),
                   fuse(finish))


#: the shear rate (1/s) at which :meth:`Ours.setup_limits` takes the high-shear end of the viscosity law
_HIGH_SHEAR = 1e12


def _modulus(setup: Setup, state, eta_s):
    """(ρ̄, λ, G) per particle for the time-step limits of physics.md §B.3/§B.3b: G = c η_s,dyn/τ_σ, with η_s as
    the scene reads it (``eta_s``; ρ̄ν where kinematic, physics.md A6)."""
    p, f = setup.params, state.fluid
    sc = f.scene
    rho = mixture.mixture_density(f.alpha, p.rho0[sc])
    lam = p.material.relaxation_time[sc]
    eta = dynamic_viscosity(eta_s, rho, p.kinematic[sc])
    return rho, lam, f.alpha[:, 1] * eta / viscoelastic.stress_time(lam, setup.material.stress_time_scale)


def _active_min(limit: torch.Tensor, active) -> torch.Tensor:
    """The smallest per-particle limit over the active particles (``active`` None: all; emitters' slots)."""
    if active is not None and limit.dim() > 0:
        limit = torch.where(active, limit, torch.full_like(limit, torch.inf))
    return limit.min()


def _solution_viscosity(setup: Setup, alpha2, gamma, sc):
    """η_s (eqs. 29–31) with the batch's rheology variant."""
    p, m = setup.params.material, setup.material
    return rheology.effective_viscosity(alpha2, gamma, p.eta0[sc], p.eta_max[sc], p.alpha0[sc], p.cross_l[sc],
                                        p.cross_N[sc], p.kappa_n[sc], p.epsilon[sc], delta_kappa=p.kappa_delta[sc],
                                        variant=m.rheology_variant)
