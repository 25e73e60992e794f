"""VT-code's reading of eq. 31 (``rheology_variant: vtphysics``; physics.md A5), for fidelity comparisons.

    η_s = η0 + (min(κη0, η_max) − η0) · min(1, α_2/α0)/(1 + (lγ)^N)

which is always thinning or constant in γ. Read from the public VT-Physics code (kevlns/VT-Physics,
IMM-CT solver); not copied.
"""
from __future__ import annotations

import torch

NAME = "vtphysics"


def solution_viscosity(alpha2, kappa, blend, eta0, eta_max, alpha0, epsilon) -> torch.Tensor:
    """η_s of VT-code from κ (eq. 29) and the Cross blend; all (N,) or broadcastable."""
    safe_a0 = torch.where(alpha0 > 0, alpha0, torch.ones_like(alpha0))
    frac = torch.clamp(alpha2 / safe_a0, max=1.0)
    return eta0 + (torch.minimum(kappa * eta0, eta_max) - eta0) * frac * blend
