"""Rollout metrics: position MSE, α MAE, Sinkhorn divergence, kinetic energy, volume error.

All functions take torch tensors of one trajectory, frames first: ``(T, N, D)`` positions of
the fluid particles unless stated otherwise.

References:
    [Cut13] M. Cuturi, "Sinkhorn Distances: Lightspeed Computation of Optimal Transport",
        NeurIPS 2013, arXiv:1306.0895.
    [FSV19] J. Feydy, T. Séjourné, F.-X. Vialard, S. Amari, A. Trouvé, G. Peyré,
        "Interpolating between Optimal Transport and MMD using Sinkhorn Divergences",
        AISTATS 2019, arXiv:1810.08278 (debiased divergence, log-domain iterations).
"""
from __future__ import annotations

import math
from typing import Optional

import torch

__all__ = ["position_mse", "alpha_mae", "entropic_ot", "sinkhorn_divergence",
           "kinetic_energy", "volume_ratio"]


def position_mse(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """(T,) mean over particles of |x_pred − x_true|² (LagrangeBench MSE: summed over axes)."""
    return ((pred - true) ** 2).sum(-1).mean(-1)


def alpha_mae(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """(T,) mean over particles and phases of |α_pred − α_true|."""
    return (pred - true).abs().mean(dim=(-1, -2))


def entropic_ot(x: torch.Tensor, y: torch.Tensor, eps: float, max_iter: int = 500,
                tol: float = 1e-6) -> torch.Tensor:
    r"""Entropic OT cost OT_ε(μ, ν) between uniform clouds, squared-Euclidean ground cost.

    Log-domain Sinkhorn [Cut13, FSV19]: the dual potentials are updated by
    ``f_i = −ε log Σ_j b_j exp((g_j − C_ij)/ε)`` and symmetrically for ``g``, which stays
    finite for any ε; the cost is the dual value ⟨a, f⟩ + ⟨b, g⟩ at convergence.

    Args:
        x: (n, D), y: (m, D) points. eps: entropic regularisation (units of squared length).
    """
    c = torch.cdist(x.double(), y.double()) ** 2
    log_a = torch.full((x.shape[0],), -math.log(x.shape[0]), dtype=c.dtype, device=c.device)
    log_b = torch.full((y.shape[0],), -math.log(y.shape[0]), dtype=c.dtype, device=c.device)
    f = torch.zeros_like(log_a)
    g = torch.zeros_like(log_b)
    for it in range(max_iter):
        f_new = -eps * torch.logsumexp((g[None, :] - c) / eps + log_b[None, :], dim=1)
        g = -eps * torch.logsumexp((f_new[:, None] - c) / eps + log_a[:, None], dim=0)
        if it % 10 == 9 and float((f_new - f).abs().max()) < tol * max(eps, 1e-30):
            f = f_new
            break
        f = f_new
    return ((log_a.exp() * f).sum() + (log_b.exp() * g).sum()).float()


def sinkhorn_divergence(x: torch.Tensor, y: torch.Tensor, eps: Optional[float] = None,
                        max_points: int = 1024, **kw) -> torch.Tensor:
    r"""Debiased Sinkhorn divergence S_ε = OT_ε(x,y) − ½OT_ε(x,x) − ½OT_ε(y,y) [FSV19].

    ``eps=None`` uses 0.05 × the mean ground cost between the clouds (ott-jax's default
    relative ε, which LagrangeBench's Sinkhorn metric uses). Clouds larger than
    ``max_points`` are subsampled with the same (evenly spaced) indices in both clouds —
    the particles correspond one to one.
    """
    if x.shape[0] > max_points:
        idx = torch.linspace(0, x.shape[0] - 1, max_points, device=x.device).round().long()
        x, y = x[idx], y[idx]
    if eps is None:
        eps = float(0.05 * (torch.cdist(x.double(), y.double()) ** 2).mean().clamp(min=1e-12))
    return (entropic_ot(x, y, eps, **kw) - 0.5 * entropic_ot(x, x, eps, **kw)
            - 0.5 * entropic_ot(y, y, eps, **kw))


def kinetic_energy(position: torch.Tensor, frame_dt: float) -> torch.Tensor:
    """(T−1,) specific kinetic energy ½ mean_i |v_i|², v = backward difference / frame_dt."""
    v = (position[1:] - position[:-1]) / frame_dt
    return 0.5 * (v ** 2).sum(-1).mean(-1)


def volume_ratio(x_fluid: torch.Tensor, x_boundary: torch.Tensor, particle_radius: float,
                 dim: int, V0: float | None = None) -> torch.Tensor:
    r"""φ_i = Σ_j V0 W(|x_i − x_j|, h) for fluid particles (PHYSICS eq. 15 with V_b = V0).

    Support h and rest volume V0 are the solver's (:mod:`torchsph.schema`: h = 4r; V0 as the data
    records it, else the solver's rule for the dimension); the sum runs over fluid and boundary
    particles including i itself. Returns (N_fluid,).
    """
    from torchsph.kernels import cubic_spline
    from torchsph.schema import rest_volume, support_radius

    from .model import build_radius_graph

    h = support_radius(particle_radius)
    v0 = V0 if V0 is not None else rest_volume(particle_radius, dim, calibrate=dim == 2)
    nf = x_fluid.shape[0]
    x = torch.cat([x_fluid, x_boundary]).float()
    src, dst, _ = build_radius_graph(x, h, None, 64, loop=True)
    keep = dst < nf
    src, dst = src[keep], dst[keep]
    w = cubic_spline((x[dst] - x[src]).norm(dim=-1), h, dim)
    return torch.zeros(nf, dtype=w.dtype, device=w.device).index_add_(0, dst, v0 * w)
