"""Morris' (Brookshaw-type) componentwise Laplacian [MFZ97]: accurate for shear on lattices.

    ∇²v_i ≈ 2 Σ_j V_j (v_i − v_j)(x_ij·∇W_ij)/(r_ij² + 0.01h²)      (physics.md §1.2)

Lattice value of ∇²(y², 0) = 2 at h = 2s: 1.961 (2D), 1.983 (3D); does not conserve angular
momentum. Explicit-Euler stability (physics.md §B.2): dt ≤ 0.381 s²/ν (2D), 0.344 s²/ν (3D).
The analytic flow tests use it.

References:
    [MFZ97] J. P. Morris, P. J. Fox, Y. Zhu, "Modeling low Reynolds number incompressible flows
        using SPH", J. Comput. Phys. 136 (1997) 214–226. doi:10.1006/jcph.1997.5776
"""
from __future__ import annotations

import torch

from ..sph import Pairs, laplacian_morris, rowdot

NAME = "morris"
#: explicit-Euler limit dt ≤ coefficient · s²/ν, per dimension (physics.md §B.2).
EULER_DT = {2: 0.381, 3: 0.344}


def laplacian(p: Pairs, v_i: torch.Tensor, v_j: torch.Tensor, V_j, dim: int, edge_weight=None) -> torch.Tensor:
    """The operator on scalar or vector fields (see :func:`torchsph.sph.laplacian_morris`)."""
    return laplacian_morris(p, v_i, v_j, V_j, edge_weight=edge_weight)


def factor(dim: int) -> float:
    """The prefactor 2 of the pair term."""
    return 2.0


def apply_pair(p: Pairs, k: torch.Tensor, dv: torch.Tensor) -> torch.Tensor:
    """k_e B_e dv per edge with B = (x·∇W)/(r² + 0.01h²) I absorbed in k."""
    return (k * rowdot(p.x_ij, p.gradW)).unsqueeze(-1) * dv


def pair_block(p: Pairs, k: torch.Tensor, dim: int) -> torch.Tensor:
    """k_e B_e as (E, D, D) (or (N, K, D, D))."""
    eye = torch.eye(dim, dtype=k.dtype, device=k.device)
    return (k * rowdot(p.x_ij, p.gradW))[..., None, None] * eye
