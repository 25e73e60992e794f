"""Monaghan's viscosity operator [Mon92]: the explicit Laplacian of IMM-code, VT-code and SPlisHSPlasH.

    ∇²v_i ≈ 2(d+2) Σ_j V_j (v_ij·x_ij)/(r_ij² + 0.01h²) ∇W_ij      (physics.md §1.2)

Central pair forces (conserves angular momentum); about 35 % (2D) / 30 % (3D) low for shear on
lattices at h = 2s. Explicit-Euler stability (physics.md §B.2, spectral radius on periodic
lattices): dt ≤ 0.153 s²/ν (2D), 0.140 s²/ν (3D).

References:
    [Mon92] J. J. Monaghan, "Smoothed particle hydrodynamics", Annu. Rev. Astron. Astrophys. 30
        (1992) 543–574. doi:10.1146/annurev.aa.30.090192.002551
"""
from __future__ import annotations

import torch

from ..sph import Pairs, laplacian_monaghan, rowdot

NAME = "monaghan"
#: explicit-Euler limit dt ≤ coefficient · s²/ν, per dimension (physics.md §B.2).
EULER_DT = {2: 0.153, 3: 0.140}


def laplacian(p: Pairs, v_i: torch.Tensor, v_j: torch.Tensor, V_j, dim: int, edge_weight=None) -> torch.Tensor:
    """The operator on vector fields, (N, D) (see :func:`torchsph.sph.laplacian_monaghan`)."""
    return laplacian_monaghan(p, v_i, v_j, V_j, dim, edge_weight=edge_weight)


def factor(dim: int) -> float:
    """The prefactor 2(d+2) of the pair term."""
    return 2.0 * (dim + 2)


def apply_pair(p: Pairs, k: torch.Tensor, dv: torch.Tensor) -> torch.Tensor:
    """k_e B_e dv per edge with B = ∇W xᵀ/(r² + 0.01h²) absorbed in k (the implicit solve's matrix)."""
    return (rowdot(dv, p.x_ij) * k).unsqueeze(-1) * p.gradW


def pair_block(p: Pairs, k: torch.Tensor, dim: int) -> torch.Tensor:
    """k_e B_e as (E, D, D) (block-Jacobi preconditioner of the implicit solve)."""
    return k[..., None, None] * p.gradW.unsqueeze(-1) * p.x_ij.unsqueeze(-2)
