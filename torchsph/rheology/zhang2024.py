"""Eq. 31 of [ZLS24] taken literally (``rheology_variant: paper``, the default; physics.md Step 4.2).

    η_s0 = κ η0 (eq. 30),   r = max(0, α_2 − α0)/(1 − α0 + ε),
    η_s  = η_s0 + (η_max − η_s0) · r/(1 + (lγ)^N).

This thickens iff η_max < κη0 (physics.md A5; :func:`torchsph.rheology.thickening_warning`).

References:
    [ZLS24] Y. Zhang, L. Shen et al., "Multiphase Viscoelastic Non-Newtonian Fluid Simulation",
        Computer Graphics Forum (SCA 2024), eqs. 29–31.
"""
from __future__ import annotations

import torch

NAME = "paper"


def solution_viscosity(alpha2, kappa, blend, eta0, eta_max, alpha0, epsilon) -> torch.Tensor:
    """η_s of eq. 31 from κ (eq. 29) and the Cross blend 1/(1 + (lγ)^N); all (N,) or broadcastable."""
    es0 = kappa * eta0
    r = torch.clamp(alpha2 - alpha0, min=0.0) / (1.0 - alpha0 + epsilon)
    return es0 + (eta_max - es0) * r * blend
