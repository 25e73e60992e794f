"""SPH smoothing kernels.

The cubic spline of the paper (eq. 1), written with the *support radius* ``h`` (the kernel is
zero for r >= h), as in SPlisHSPlasH, IMM and VT-Physics. With particle spacing ``s = 2 r`` the
default support is ``h = 2 s = 4 r`` (physics.md §0).

References:
    [Mon92] J. J. Monaghan, "Smoothed particle hydrodynamics", Annu. Rev. Astron. Astrophys.
        30 (1992) 543-574. doi:10.1146/annurev.aa.30.090192.002551
    [ZLS24] Y. Zhang, L. Shen et al., "Multiphase Viscoelastic Non-Newtonian Fluid Simulation",
        Computer Graphics Forum (SCA 2024), eq. 1.
"""
from __future__ import annotations

import math

import torch

__all__ = ["cubic_spline", "cubic_spline_grad", "cubic_spline_dw", "cubic_spline_and_grad", "kernel_norm"]


def kernel_norm(h: float, dim: int) -> float:
    """Normalisation Λ_d of the cubic spline of eq. 1 for support radius ``h``.

    Λ_1 = 4/(3h), Λ_2 = 40/(7π h²), Λ_3 = 8/(π h³) (physics.md §1.1).
    """
    if dim == 1:
        return 4.0 / (3.0 * h)
    if dim == 2:
        return 40.0 / (7.0 * math.pi * h * h)
    if dim == 3:
        return 8.0 / (math.pi * h ** 3)
    raise ValueError(f"dim must be 1, 2 or 3, got {dim}")


def cubic_spline(r: torch.Tensor, h: float, dim: int) -> torch.Tensor:
    """Cubic spline kernel W(r, h), eq. 1 of [ZLS24].

    Args:
        r: distances, any shape, >= 0.
        h: support radius (W = 0 for r >= h).
        dim: spatial dimension 1, 2 or 3.

    Returns:
        W with the shape of ``r``. ∫ W dV = 1.
    """
    q = r / h
    w_in = 6.0 * (q * q * q - q * q) + 1.0
    w_out = 2.0 * (1.0 - q).clamp(min=0.0) ** 3
    w = torch.where(q <= 0.5, w_in, w_out)
    return kernel_norm(h, dim) * w


def cubic_spline_dw(r: torch.Tensor, h: float, dim: int) -> torch.Tensor:
    """Radial derivative dW/dr of the cubic spline of eq. 1 (zero for r >= h)."""
    q = r / h
    d_in = 6.0 * (3.0 * q * q - 2.0 * q)
    d_out = -6.0 * (1.0 - q).clamp(min=0.0) ** 2
    d = torch.where(q <= 0.5, d_in, d_out)
    return (kernel_norm(h, dim) / h) * d


def cubic_spline_grad(x_ij: torch.Tensor, r: torch.Tensor, h: float, dim: int) -> torch.Tensor:
    """Kernel gradient ∇_{x_i} W(x_i − x_j, h) of eq. 1.

    Args:
        x_ij: (E, D) displacements x_i − x_j.
        r: (E,) their lengths |x_ij|.
        h: support radius.
        dim: spatial dimension (must equal D).

    Returns:
        (E, D) gradients; antisymmetric in (i, j) and exactly 0 where r = 0.
    """
    dw = cubic_spline_dw(r, h, dim)
    safe = torch.where(r > 0, r, torch.ones_like(r))
    scale = torch.where(r > 0, dw / safe, torch.zeros_like(r))
    return scale.unsqueeze(-1) * x_ij


def cubic_spline_and_grad(x_ij: torch.Tensor, r: torch.Tensor, h: float, dim: int):
    """W and ∇W of eq. 1 in one pass (shares q and the branch masks; the per-step hot path).

    Same values as :func:`cubic_spline` and :func:`cubic_spline_grad` (zero for r ≥ h).
    """
    lam = kernel_norm(h, dim)
    q = r * (1.0 / h)
    inner = q <= 0.5
    om = (1.0 - q).clamp(min=0.0)
    om2 = om * om
    q2 = q * q
    w = torch.where(inner, 6.0 * (q2 * q - q2) + 1.0, 2.0 * om2 * om) * lam
    dw = torch.where(inner, 6.0 * (3.0 * q2 - 2.0 * q), -6.0 * om2) * (lam / h)
    scale = torch.where(r > 0, dw / torch.where(r > 0, r, torch.ones_like(r)), torch.zeros_like(r))
    return w, scale.unsqueeze(-1) * x_ij
