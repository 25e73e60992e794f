"""Explicit Laplacian viscosity for the DFSPH_ev baseline, and the viscosity law of the baselines.

The operator (Monaghan or Morris) comes from the registry (:func:`torchsph.viscosity.get_operator`).

References:
    [Mon92] J. J. Monaghan, Annu. Rev. Astron. Astrophys. 30 (1992). doi:10.1146/annurev.aa.30.090192.002551
    [MFZ97] J. P. Morris, P. J. Fox, Y. Zhu, J. Comput. Phys. 136 (1997). doi:10.1006/jcph.1997.5776
    [Cro65] M. M. Cross, J. Colloid Sci. 20 (1965). doi:10.1016/0095-8522(65)90022-X (eq. 28 of the paper)
"""
from __future__ import annotations

import torch

from ..sph import Pairs
from .operators import get_operator

__all__ = ["particle_viscosity", "pair_viscosity", "explicit_viscosity_accel"]


def particle_viscosity(model: str, eta: torch.Tensor, shear_rate: torch.Tensor | None = None,
                       eta_zero=None, eta_inf=None, cross_l=None, cross_N=None) -> torch.Tensor:
    """Dynamic viscosity μ_i (Pa s) of a baseline fluid: Newtonian ``eta`` or the Cross model (eq. 28).

    The Cross model μ = μ_∞ + (μ_0 − μ_∞)/(1 + (l γ)^N) thins for μ_0 > μ_∞ and thickens for
    μ_0 < μ_∞; γ is the shear rate sqrt(½ tr((L + Lᵀ)²)) of the deviatoric strain rate (physics.md A7).
    """
    if model == "newtonian":
        return eta
    if model == "cross":
        from ..rheology import cross_viscosity

        return cross_viscosity(shear_rate, eta_inf, eta_zero, cross_l, cross_N)
    raise ValueError(f"viscosity model {model!r}: allowed newtonian, cross")


def pair_viscosity(p: Pairs, mu_i: torch.Tensor, mu_j: torch.Tensor) -> torch.Tensor:
    """μ_ij = (μ_i + μ_j)/2 per edge (symmetric, so pair forces stay antisymmetric)."""
    return 0.5 * (p.at_i(mu_i) + p.at_j(mu_j))


def explicit_viscosity_accel(ff: Pairs, fb: Pairs | None, v: torch.Tensor, vb: torch.Tensor | None,
                             V0: float, Vb: torch.Tensor | None, mu: torch.Tensor, rho: torch.Tensor, dim: int,
                             operator: str = "monaghan", wall_bc: str = "noslip") -> torch.Tensor:
    """a_i = (1/ρ_i) Σ_j V_j μ_ij Δ_ij v, the explicit viscous acceleration (m/s²), (N, D).

    ``operator="monaghan"`` [Mon92]: Δ_ij v = 2(d+2) (v_ij·x_ij)/(r² + 0.01h²) ∇W_ij (central forces);
    ``"morris"`` [MFZ97]: Δ_ij v = 2 v_ij (x_ij·∇W_ij)/(r² + 0.01h²). With constant μ this is ν∇²v.
    Walls (``wall_bc="noslip"``) enter with their prescribed velocity and μ_ib = μ_i.
    """
    if getattr(ff, "fused", False):  # the C++ pair pass (torchsph._ext)
        return ff.passes.explicit_viscosity_accel(ff, fb, v, vb, V0, Vb, mu, rho, dim, operator, wall_bc)
    lap_op = get_operator(operator).laplacian
    lap = lap_op(ff, v, v, V0, dim, edge_weight=pair_viscosity(ff, mu, mu))
    if fb is not None and fb.num_edges and wall_bc == "noslip":
        lap = lap + lap_op(fb, v, vb, Vb, dim, edge_weight=fb.at_i(mu))
    return lap / rho.unsqueeze(1)
