"""``dfsph_iv``: DFSPH [BK17] with the implicit viscosity of Weiler et al. 2018 — the paper's DFSPH_iv.

The viscosity is solved per scene by CG (:func:`torchsph.viscosity.implicit_viscosity_solve`);
no viscous time-step limit.

References:
    [BK17] J. Bender, D. Koschier, IEEE TVCG 23(3) 2017. doi:10.1109/TVCG.2016.2578335
    [WKBB18] M. Weiler, D. Koschier, M. Brand, J. Bender, CGF 37(2) 2018. doi:10.1111/cgf.13349
"""
from __future__ import annotations

from ..viscosity import implicit_viscosity_solve
from .base import Method, Setup, register
from .common import single_phase_step, walls_of


@register
class DfsphIv(Method):
    name = "dfsph_iv"

    def make_step(self, setup: Setup):
        sv, lay = setup.solver, setup.layout

        def implicit(state, pairs, v, mu, rho, dt):
            vb, Vb = walls_of(setup, state)
            v, cg = implicit_viscosity_solve(pairs.ff, pairs.fb, v, vb, lay.V0, Vb, mu, rho, dt, lay.dim, pairs.scene,
                                             lay.num_scenes, tol=sv.cg_tolerance, max_iter=sv.cg_max_iterations,
                                             wall_bc=sv.wall_bc, operator=sv.visc_operator)
            return v, cg.iterations
        return single_phase_step(setup, implicit, fusable=False)
