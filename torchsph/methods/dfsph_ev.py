"""``dfsph_ev``: DFSPH [BK17] in volume form with explicit viscosity — the paper's DFSPH_ev baseline.

Newtonian viscosity or the Cross model of eq. 28 (the scene's ``viscosity`` block), Monaghan or
Morris operator (``solver.visc_operator``). Explicit, so the viscous time-step limit of physics.md
§B.2 applies.

References:
    [BK17] J. Bender, D. Koschier, "Divergence-free SPH for incompressible and viscous fluids",
        IEEE TVCG 23(3) 2017. doi:10.1109/TVCG.2016.2578335
"""
from __future__ import annotations

from ..timestep import SAFETY, viscous_limit
from ..units import kinematic_viscosity
from ..viscosity import explicit_viscosity_accel, get_operator
from .base import Method, Setup, register
from .common import single_phase_step, walls_of


@register
class DfsphEv(Method):
    name = "dfsph_ev"

    def dt_limits(self, setup: Setup, state=None, info=None) -> dict:
        """physics.md §B.2: dt ≤ 0.8 · c s²/ν, ν = the largest viscosity the law reaches / the lightest phase (the
        number itself where the scene reads it as ν, physics.md A6)."""
        p, lay = setup.params, setup.layout
        eta = p.viscosity.eta if setup.viscosity_model == "newtonian" else \
            p.viscosity.eta_zero.maximum(p.viscosity.eta_inf)
        nu = kinematic_viscosity(eta, p.rho0.min(dim=1).values, p.kinematic)
        coef = get_operator(setup.solver.visc_operator).EULER_DT[lay.dim]
        return {"viscosity": SAFETY * viscous_limit(nu, lay.s, coef).min()}

    def make_step(self, setup: Setup):
        sv, lay = setup.solver, setup.layout

        def explicit(state, pairs, v, mu, rho, dt):
            vb, Vb = walls_of(setup, state)
            a = explicit_viscosity_accel(pairs.ff, pairs.fb, v, vb, lay.V0, Vb, mu, rho, lay.dim, sv.visc_operator,
                                         sv.wall_bc)
            return v + dt * a, None
        return single_phase_step(setup, explicit)
