"""Bonding-effects network of [ZLS24] §4.3: a per-particle drag coefficient C_d (eq. 32).

References:
    [ZLS24] Y. Zhang, L. Shen et al., "Multiphase Viscoelastic Non-Newtonian Fluid Simulation",
        Computer Graphics Forum (SCA 2024), eq. 32 and Fig. 5.
    [XWW23] Y. Xu, X. Wang, J. Wang et al., "An Implicitly Stable Mixture Model for Dynamic
        Multi-fluid Simulations", SIGGRAPH Asia 2023 (constant C_d, ``dynamic=False``).
"""
from __future__ import annotations

from typing import Union

import torch

from .sph import Pairs

__all__ = ["blocking_factor", "drag_coefficient"]

Scalar = Union[float, torch.Tensor]


def _edge(V: Scalar, idx: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    t = torch.as_tensor(V, dtype=like.dtype, device=like.device)
    return t[idx] if t.dim() > 0 else t


def blocking_factor(pairs_ff: Pairs, alpha2: torch.Tensor, V0: Scalar,
                    normalise: bool = True) -> torch.Tensor:
    """Blocking factor B_i of eq. 32 (physics.md Step 1.3, A12).

    Literal (``normalise=False``, VT-code): B_i = Σ_{j∈F, j≠i} V0 α_2^j W_ij. On an interior
    lattice with pure-polymer neighbours it is only 0.546 (2D) / 0.682 (3D) at h = 2s, and it
    exceeds 1 under compression.
    Normalised (default, deviation from the paper's formula to meet its Fig. 5 statement that
    pure-polymer neighbours give C_d = 1): the Shepard average
    B_i = Σ_{j≠i} V0 α_2^j W_ij / Σ_{j≠i} V0 W_ij ∈ [0, 1], and 0 where the denominator is 0.
    Self pairs (i = j), if present in ``pairs_ff``, are ignored. Boundary particles are excluded.

    Args:
        pairs_ff: fluid–fluid pairs.
        alpha2: (N,) polymer fractions α_2.
        V0: rest volume, float or (N,) (per source).
        normalise: Shepard normalisation.

    Returns:
        (N,) B.
    """
    if getattr(pairs_ff, "fused", False):  # the C++ pair pass (torchsph._ext)
        return pairs_ff.passes.blocking_factor(pairs_ff, alpha2, V0, normalise)
    w = pairs_ff.W * _edge(V0, pairs_ff.j, alpha2) * (pairs_ff.i != pairs_ff.j).to(alpha2.dtype)
    num = pairs_ff.sum(w * pairs_ff.at_j(alpha2))
    if not normalise:
        return num
    den = pairs_ff.sum(w)
    pos = den > 0
    return torch.where(pos, num / torch.where(pos, den, torch.ones_like(den)), torch.zeros_like(num))


def drag_coefficient(pairs_ff: Pairs, alpha2: torch.Tensor, V0: Scalar, C_d0: Scalar,
                     normalise: bool = True, dynamic: bool = True) -> torch.Tensor:
    """Drag coefficient C_d^i = clamp(C_d^0 + (1 − C_d^0) B_i, C_d^0, 1) (eq. 32; physics.md Step 1.3).

    B_i is :func:`blocking_factor` (``bond_normalise``). The clamp (not in the paper) keeps C_d in
    [C_d^0, 1] for the literal variant under compression. The blend is evaluated with
    ``torch.lerp`` so that B = 0 gives exactly C_d^0 and B = 1 gives exactly 1.
    ``dynamic=False`` (IMM, ``material.dynamic_drag: false``) returns the constant C_d^0.

    Args:
        pairs_ff: fluid–fluid pairs.
        alpha2: (N,) polymer fractions.
        V0: rest volume, float or (N,).
        C_d0: basic drag C_d^0 ∈ [0, 1], float or (N,).
        normalise: normalised blocking factor (default) or the literal sum.
        dynamic: bonding network on (default) or constant C_d^0.

    Returns:
        (N,) C_d ∈ [C_d^0, 1].
    """
    c0 = torch.as_tensor(C_d0, dtype=alpha2.dtype, device=alpha2.device).expand_as(alpha2)
    if not dynamic:
        return c0.clone()
    B = blocking_factor(pairs_ff, alpha2, V0, normalise)
    Cd = torch.lerp(c0, torch.ones_like(c0), B)
    return torch.minimum(torch.maximum(Cd, c0), torch.ones_like(Cd))
