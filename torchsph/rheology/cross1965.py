"""The classical Cross model [Cro65] (eq. 28 of [ZLS24]): the non-Newtonian law of the baselines.

References:
    [Cro65] M. M. Cross, "Rheology of non-Newtonian fluids: a new flow equation for pseudoplastic
        systems", J. Colloid Sci. 20 (1965) 417–437. doi:10.1016/0095-8522(65)90022-X
"""
from __future__ import annotations

from typing import Union

import torch

Scalar = Union[float, torch.Tensor]

__all__ = ["cross_viscosity"]

#: default l [s] and N (PHYSICS.md §6, Step 4.2; provisional, see docs/physics_decisions.md).
CROSS_L = 10.0
CROSS_N = 5.0


def _as(x, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(x, dtype=like.dtype, device=like.device)


def cross_viscosity(shear_rate: torch.Tensor, eta_inf: Scalar, eta_zero: Scalar,
                    cross_l: Scalar = CROSS_L, cross_N: Scalar = CROSS_N) -> torch.Tensor:
    """Classical Cross model μ(γ) = μ∞ + (μ0 − μ∞)/(1 + (lγ)^N) (eq. 28, [Cro65]).

    Used by single-phase non-Newtonian baselines.

    Args:
        shear_rate: (N,) γ [1/s].
        eta_inf: μ∞, the γ → ∞ viscosity [Pa·s].
        eta_zero: μ0, the γ → 0 viscosity [Pa·s].
        cross_l: time scale l [s].
        cross_N: exponent N.

    Returns:
        (N,) viscosity [Pa·s].
    """
    ei = _as(eta_inf, shear_rate)
    e0 = _as(eta_zero, shear_rate)
    blend = 1.0 / (1.0 + (_as(cross_l, shear_rate) * shear_rate) ** _as(cross_N, shear_rate))
    return ei + (e0 - ei) * blend
