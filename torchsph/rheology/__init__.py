"""The non-Newtonian mechanism of [ZLS24] §4.2: thinning factor, concentration scaling, Cross blend.

The solution-viscosity law of eq. 31 comes in registered variants (``material.rheology_variant``,
:data:`VARIANTS`), one module each: :mod:`.zhang2024` (``paper``, eq. 31 literally, the default)
and :mod:`.vtphysics` (``vtphysics``, VT-code's reading, physics.md A5). The classical Cross model
of eq. 28 (the baselines' non-Newtonian law) is :mod:`.cross1965`.

All functions are pure, element-wise tensor functions. Per-scene parameters are passed either as
Python floats or as tensors broadcastable against the per-particle inputs (typically ``(N,)``,
gathered from ``(S,)`` with the particle's scene id). Nothing is modified in place.

Conventions: phase 0 = water, phase 1 = polymer, so the paper's α_2 is ``alpha[:, 1]``.
Viscosities are dynamic, in Pa·s (physics.md A6).

References:
    [ZLS24] Y. Zhang, L. Shen et al., "Multiphase Viscoelastic Non-Newtonian Fluid Simulation",
        Computer Graphics Forum (SCA 2024), eqs. 27–31.
    [Cro65] M. M. Cross, "Rheology of non-Newtonian fluids: a new flow equation for
        pseudoplastic systems", J. Colloid Sci. (1965).
"""
from __future__ import annotations

from typing import Optional, Union

import torch

__all__ = [
    "shear_rate",
    "thinning_factor",
    "concentration_scaling",
    "cross_viscosity",
    "effective_viscosity",
    "thickening_warning",
]

Scalar = Union[float, torch.Tensor]

from .cross1965 import CROSS_L, CROSS_N, cross_viscosity  # noqa: E402,F401  (defaults l [s], N: physics.md §6)
#: default κ exponent n and clamp δ_κ (eq. 29, physics.md A13).
KAPPA_N = 1.2
DELTA_KAPPA = 0.05
#: default regulariser ε of eqs. 27, 31.
EPSILON = 1e-6


def _as(x: Scalar, like: torch.Tensor) -> torch.Tensor:
    """A tensor with the dtype and device of ``like`` (no copy if it already is one)."""
    return torch.as_tensor(x, dtype=like.dtype, device=like.device)


#: the regulariser of γ̇ = sqrt(2 D:D + ε_γ²) in differentiable rollouts (``torchsph.diff``, 1/s): the
#: gradient of sqrt at 0 (a particle at rest) is infinite; with ε_γ it is 0 there.
DIFF_SHEAR_EPS = 1e-4


def shear_rate(L: torch.Tensor, eps: float = 0.0) -> torch.Tensor:
    """Shear rate γ = sqrt(½ tr((L + Lᵀ)²)) = sqrt(2 D:D) of the Cross model (eq. 28).

    The paper writes sqrt(½ tr(∇v̄ + ∇v̄ᵀ)²); the square is of the tensor, not of its trace
    (physics.md A7, deviation from VT-code, which computes |∇·v|/√2). Simple shear L_xy = γ̇ gives
    γ̇, planar extension diag(ε̇, −ε̇) gives 2ε̇, rigid rotation gives 0.

    Args:
        L: (..., D, D) velocity gradient, ``L[..., a, b] = ∂v_a/∂x_b``.

        eps: ε_γ of the differentiable rollouts (:data:`DIFF_SHEAR_EPS`): sqrt(2 D:D + ε²); 0 (the
            default) is the plain formula, bit for bit.

    Returns:
        (...) shear rate [1/s], ≥ 0.
    """
    S = L + L.transpose(-1, -2)
    # tr(S²) = Σ_ab S_ab S_ba = Σ_ab S_ab² for symmetric S.
    g2 = 0.5 * (S * S).sum(dim=(-1, -2))
    return torch.sqrt(g2 + eps * eps) if eps else torch.sqrt(g2)


def thinning_factor(alpha2: torch.Tensor, beta0: Scalar, alpha0: Scalar,
                    epsilon: Scalar = EPSILON) -> torch.Tensor:
    """Thinning factor β = β0 · max(0, α0 − α_2)/(α0 + ε) (eq. 27; physics.md Step 1.4).

    β falls linearly from β0 at α_2 = 0 to 0 at α_2 ≥ α0 (physics.md A10). With α0 = 0 the model
    is the basic viscoelastic one and β = 0. β is a rate in 1/s with ``beta_scaling="rate"``
    (physics.md A4); the scaling itself is applied in :func:`torchsph.viscoelastic.conformation_rate`.

    Args:
        alpha2: (N,) polymer volume fraction α_2.
        beta0: basic thinning factor β0, float or tensor broadcastable to (N,).
        alpha0: volume-fraction threshold α0, float or broadcastable tensor.
        epsilon: regulariser ε.

    Returns:
        (N,) β ≥ 0.
    """
    a0 = _as(alpha0, alpha2)
    b0 = _as(beta0, alpha2)
    beta = b0 * torch.clamp(a0 - alpha2, min=0.0) / (a0 + _as(epsilon, alpha2))
    return torch.where(a0 > 0, beta, torch.zeros_like(beta))


def concentration_scaling(alpha2: torch.Tensor, kappa_n: Scalar = KAPPA_N,
                          delta_kappa: Scalar = DELTA_KAPPA) -> torch.Tensor:
    """Viscosity scaling κ = max(1 − α_2, δ_κ)^(−n) (eq. 29 with the clamp of physics.md A13).

    Deviation: the paper's κ = (1 − α_2)^(−n) is infinite for pure polymer; the clamp δ_κ = 0.05
    bounds it by 0.05^(−1.2) = 36.41.

    Args:
        alpha2: (N,) polymer volume fraction.
        kappa_n: exponent n (paper: 1.2).
        delta_kappa: lower clamp of 1 − α_2.

    Returns:
        (N,) κ ≥ 1 (for α_2 ∈ [0, 1]).
    """
    base = torch.maximum(1.0 - alpha2, _as(delta_kappa, alpha2))
    return base ** (-_as(kappa_n, alpha2))


def effective_viscosity(alpha2: torch.Tensor, shear_rate: torch.Tensor, eta0: Scalar,
                        eta_max: Scalar, alpha0: Scalar, cross_l: Scalar = CROSS_L,
                        cross_N: Scalar = CROSS_N, kappa_n: Scalar = KAPPA_N,
                        epsilon: Scalar = EPSILON, *, delta_kappa: Scalar = DELTA_KAPPA,
                        variant: str = "paper") -> torch.Tensor:
    """Effective solution viscosity η_s (eqs. 29–31; physics.md Step 4.2).

    ``variant="paper"`` (default, ``rheology_variant``), eq. 31 taken literally:
        η_s0 = κ η0 (eq. 30, κ of eq. 29 with the A13 clamp),
        r    = max(0, α_2 − α0)/(1 − α0 + ε),
        η_s  = η_s0 + (η_max − η_s0) · r/(1 + (lγ)^N).
    This thickens iff η_max < κη0 (physics.md A5; see :func:`thickening_warning`).

    ``variant="vtphysics"`` (physics.md A5, VT-code's always-thinning reading):
        η_s = η0 + (min(κη0, η_max) − η0) · min(1, α_2/α0)/(1 + (lγ)^N).

    In both variants α0 = 0 gives η_s = η0 ("we simply set η_s = η0", [ZLS24] §4.2).

    Args:
        alpha2: (N,) polymer volume fraction α_2.
        shear_rate: (N,) shear rate γ [1/s] (see :func:`shear_rate`).
        eta0: basic solution viscosity η0 [Pa·s].
        eta_max: η_max [Pa·s], the γ → 0 end of the Cross blend.
        alpha0: threshold α0.
        cross_l: Cross time scale l [s] (default 0.5, docs/physics_decisions.md).
        cross_N: Cross exponent N (default 1).
        kappa_n: κ exponent n (default 1.2).
        epsilon: regulariser ε.
        delta_kappa: κ clamp δ_κ (A13).
        variant: ``"paper"`` or ``"vtphysics"``.

    Returns:
        (N,) η_s [Pa·s].
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
    a0 = _as(alpha0, alpha2)
    e0 = _as(eta0, alpha2)
    kappa = concentration_scaling(alpha2, kappa_n, delta_kappa)
    blend = 1.0 / (1.0 + (_as(cross_l, alpha2) * shear_rate) ** _as(cross_N, alpha2))
    eta = VARIANTS[variant].solution_viscosity(alpha2, kappa, blend, e0, _as(eta_max, alpha2), a0,
                                               _as(epsilon, alpha2))
    return torch.where(a0 > 0, eta, e0.expand_as(eta))


def thickening_warning(eta0: Scalar, eta_max: Scalar, alpha0: Scalar,
                       kappa_n: Scalar = KAPPA_N, delta_kappa: Scalar = DELTA_KAPPA,
                       alpha2: Optional[torch.Tensor] = None) -> Optional[str]:
    """Config check for eq. 31: does the "thickening" interval actually thin? (physics.md A5, U19).

    In the thickening interval α_2 > α0, eq. 31 blends from η_max (γ → 0) to κη0 (γ → ∞), so it
    thickens only where η_max < κ(α_2) η0. κ increases with α_2, so the interval thins for
    α_2 ∈ (α0, α*) with κ(α*) η0 = η_max, i.e. α* = 1 − (η0/η_max)^(1/n). With α0 = 0 there is no
    Cross term and no warning.

    Args:
        eta0, eta_max, alpha0, kappa_n, delta_kappa: as in :func:`effective_viscosity`; floats or
            (S,) tensors (one entry per scene).
        alpha2: optional tensor of the α_2 values that actually occur (any shape, broadcast
            against the parameters); then only those values are checked. Without it the whole
            interval (α0, 1] is checked.

    Returns:
        A one-line message containing "thins" if some α_2 in the thickening interval gives
        η_max > κη0, else None. (The check syncs with the device; call it at configuration time.)
    """
    ref = alpha2 if isinstance(alpha2, torch.Tensor) else torch.zeros((), dtype=torch.float64)
    e0, emax, a0 = _as(eta0, ref), _as(eta_max, ref), _as(alpha0, ref)
    if alpha2 is None:
        a2 = a0  # κ increases with α_2: the worst case is α_2 → α0⁺
        in_interval = (a0 > 0) & (a0 < 1)
    else:
        a2 = alpha2
        in_interval = (a0 > 0) & (alpha2 > a0)
    kappa_eta0 = concentration_scaling(a2, kappa_n, delta_kappa) * e0
    bad = in_interval & (emax > kappa_eta0)
    if not bool(bad.any()):
        return None
    a_star = torch.clamp(1.0 - (e0 / emax) ** (1.0 / _as(kappa_n, ref)), max=1.0)
    lo = torch.broadcast_to(a0, bad.shape)[bad].min().item()
    hi = torch.broadcast_to(a_star, bad.shape)[bad].max().item()
    worst = torch.broadcast_to(emax - kappa_eta0, bad.shape)[bad].max().item()
    return (f"eq. 31 thins instead of thickening where eta_max > kappa*eta0: alpha2 in "
            f"({lo:.4g}, {hi:.4g}), eta_max exceeds kappa*eta0 by up to {worst:.4g} Pa s "
            f"(physics.md A5)")


from . import vtphysics, zhang2024  # noqa: E402

#: The registered variants of eq. 31 (``material.rheology_variant``).
VARIANTS = {m.NAME: m for m in (zhang2024, vtphysics)}
