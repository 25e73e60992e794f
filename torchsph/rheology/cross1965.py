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

#: default l [s] and N of eq. 31: l = 0.5 s, N = 1, chosen from the shear rates measured in the Fig. 7 and
#: Fig. 1 scenes (docs/physics_decisions.md, "Cross parameters l and N"; physics.md §6's l = 10 s, N = 5
#: saturated the blend at γ̇ ≈ 0.2 1/s, so thickening acted as a constant viscosity).
CROSS_L = 0.5
CROSS_N = 1.0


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
