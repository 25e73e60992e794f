"""Edge-level SPH operators: gather over pairs, ``index_add_`` over targets.

Conventions (PyG-like, DESIGN §2): a :class:`Pairs` holds ordered pairs ``(i, j)`` — ``i`` the
target (the particle whose quantity is being computed), ``j`` the source — with cached
``x_ij = x_i − x_j`` (minimum image on periodic axes), ``r = |x_ij|``, ``W = W(r, h)`` and
``gradW = ∇_{x_i} W(x_ij, h)``. Fluid–fluid pairs index fluid particles on both sides;
fluid–boundary pairs index fluid particles with ``i`` and boundary particles with ``j``.

Every operator scatters with an explicit ``dim_size`` (``Pairs.n``) so no device sync is needed.
Operators take tensors and return new tensors; inputs are never modified.

References:
    [Mon92] Monaghan 1992, doi:10.1146/annurev.aa.30.090192.002551 (viscosity operator).
    [MFZ97] Morris, Fox, Zhu 1997, doi:10.1006/jcph.1997.5776 (Laplacian).
    [ZLS24] Zhang, Shen et al. 2024 (eq. 2: SPH gradient; eq. 15: volume ratio).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .kernels import cubic_spline_and_grad

__all__ = [
    "Pairs",
    "make_pairs",
    "scatter_sum",
    "interpolate",
    "gradient_diff",
    "divergence_rel",
    "laplacian_morris",
    "laplacian_monaghan",
    "divergence_symmetric",
    "rowdot",
]

#: regulariser of the Laplacian denominators, r² + ETA2·h² (PHYSICS.md §1.2).
ETA2 = 0.01


@dataclass
class Pairs:
    """Ordered pairs with cached geometry. Shapes: (E,) and (E, D)."""

    i: torch.Tensor
    j: torch.Tensor
    x_ij: torch.Tensor
    r: torch.Tensor
    W: torch.Tensor
    gradW: torch.Tensor
    n: int  # number of target particles (dim_size of every scatter)
    h: float

    @property
    def num_edges(self) -> int:
        return int(self.i.shape[0])


def make_pairs(i: torch.Tensor, j: torch.Tensor, x_i: torch.Tensor, x_j: torch.Tensor, n: int,
               h: float, dim: int, wrap=None, cutoff: float | None = None) -> Pairs:
    """Build :class:`Pairs` from index tensors and the two position sets.

    Args:
        i, j: (E,) target and source indices into ``x_i`` and ``x_j``.
        x_i: (N_i, D) target positions; x_j: (N_j, D) source positions.
        n: number of targets (``N_i``).
        h: kernel support radius.
        dim: spatial dimension.
        wrap: optional callable applied to ``x_i[i] − x_j[j]`` (minimum image for periodic axes).
        cutoff: keep only pairs with |x_ij| < cutoff (candidate lists of a Verlet skin).
    """
    x_ij = x_i.index_select(0, i) - x_j.index_select(0, j)
    if wrap is not None:
        x_ij = wrap(x_ij)
    r2 = rowdot(x_ij, x_ij)
    if cutoff is not None:
        keep = torch.nonzero(r2 < cutoff * cutoff).squeeze(1)  # index_select beats boolean masks (×2–4 on CPU)
        i, j, x_ij, r2 = i.index_select(0, keep), j.index_select(0, keep), x_ij.index_select(0, keep), \
            r2.index_select(0, keep)
    r = r2.sqrt()
    W, gradW = cubic_spline_and_grad(x_ij, r, h, dim)
    return Pairs(i=i, j=j, x_ij=x_ij, r=r, W=W, gradW=gradW, n=n, h=h)


def rowdot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Σ over the last (small, D ≤ 3) axis of a·b: component adds beat a generic reduction (×2 on CPU)."""
    out = a[..., 0] * b[..., 0]
    for d in range(1, a.shape[-1]):
        out = out + a[..., d] * b[..., d]
    return out


def scatter_sum(values: torch.Tensor, index: torch.Tensor, n: int) -> torch.Tensor:
    """Σ over edges grouped by ``index``: (E, ...) → (n, ...)."""
    out = values.new_zeros((n,) + tuple(values.shape[1:]))
    return out.index_add_(0, index, values)


def _edge_weight(V, p: Pairs):
    """Per-edge source volume from a Python/0-d scalar or a per-source (N_j,) tensor."""
    if isinstance(V, torch.Tensor) and V.dim() > 0:
        return V.index_select(0, p.j)
    return V


def _col(w, like: torch.Tensor):
    """Broadcast a per-edge weight (E,) or scalar against an (E, ...) tensor."""
    if isinstance(w, torch.Tensor) and w.dim() > 0:
        return w.view(-1, *([1] * (like.dim() - 1)))
    return w


def interpolate(p: Pairs, f_j: torch.Tensor, V_j) -> torch.Tensor:
    """Σ_j V_j f_j W_ij (eq. 2 for values; eq. 15 with f ≡ 1). ``f_j`` is per source (N_j, ...)."""
    w = p.W * _edge_weight(V_j, p)
    fj = f_j.index_select(0, p.j)
    return scatter_sum(fj * _col(w, fj), p.i, p.n)


def gradient_diff(p: Pairs, f_i: torch.Tensor, f_j: torch.Tensor, V_j) -> torch.Tensor:
    """Difference-form gradient Σ_j V_j (f_j − f_i) ⊗ ∇W_ij (eq. 2, exact for constants).

    Args:
        f_i: (N_i, F) target values; f_j: (N_j, F) source values (F may be D for a vector field).

    Returns:
        (N_i, F, D): ``out[n, a, b] = ∂f_a/∂x_b`` (for a velocity field this is L of PHYSICS §0).
    """
    dv = f_j.index_select(0, p.j) - f_i.index_select(0, p.i)
    g = p.gradW * _col(_edge_weight(V_j, p), p.gradW)
    return scatter_sum(dv.unsqueeze(-1) * g.unsqueeze(-2), p.i, p.n)


def divergence_rel(p: Pairs, u_i: torch.Tensor, u_j: torch.Tensor, V_j) -> torch.Tensor:
    """Σ_j V_j (u_i − u_j)·∇W_ij  — the rate Dφ_i/Dt of the volume ratio (= −∇·u). (N_i,)."""
    w = _edge_weight(V_j, p)
    s = rowdot(u_i.index_select(0, p.i) - u_j.index_select(0, p.j), p.gradW)
    return scatter_sum(s * w, p.i, p.n)


def laplacian_morris(p: Pairs, v_i: torch.Tensor, v_j: torch.Tensor, V_j, edge_weight=None) -> torch.Tensor:
    """Morris/Brookshaw Laplacian 2 Σ_j V_j (v_i − v_j)(x_ij·∇W_ij)/(r² + 0.01h²) [MFZ97].

    Works for scalar (N,) or vector (N, F) fields. ``edge_weight`` (E,) multiplies each pair term
    (e.g. a pair viscosity μ_ij for non-Newtonian flow).
    """
    w = _edge_weight(V_j, p)
    if edge_weight is not None:
        w = w * edge_weight
    c = 2.0 * w * rowdot(p.x_ij, p.gradW) / (p.r * p.r + ETA2 * p.h * p.h)
    dv = v_i.index_select(0, p.i) - v_j.index_select(0, p.j)
    return scatter_sum(dv * _col(c, dv), p.i, p.n)


def laplacian_monaghan(p: Pairs, v_i: torch.Tensor, v_j: torch.Tensor, V_j, dim: int,
                       edge_weight=None) -> torch.Tensor:
    """Monaghan's vector Laplacian 2(d+2) Σ_j V_j (v_ij·x_ij)/(r² + 0.01h²) ∇W_ij [Mon92].

    Central pair force (conserves angular momentum); ~35 % low for shear on 2D lattices
    (PHYSICS.md §1.2). ``edge_weight`` (E,) multiplies each pair term.
    """
    w = _edge_weight(V_j, p)
    if edge_weight is not None:
        w = w * edge_weight
    vx = rowdot(v_i.index_select(0, p.i) - v_j.index_select(0, p.j), p.x_ij)
    c = 2.0 * (dim + 2) * w * vx / (p.r * p.r + ETA2 * p.h * p.h)
    return scatter_sum(c.unsqueeze(-1) * p.gradW, p.i, p.n)


def divergence_symmetric(p: Pairs, s_i: torch.Tensor, s_j: torch.Tensor, V_j) -> torch.Tensor:
    """Σ_j V_j (s_i + s_j)·∇W_ij for a tensor field s (N, D, D): (s·∇W)_a = s_ab ∂_b W.

    The momentum-conserving symmetric divergence of eqs. 20/25 (PHYSICS.md §1.2). Pass
    ``s_j = s_i`` gathered on the boundary side for stress mirroring.
    """
    ssum = s_i.index_select(0, p.i) + s_j.index_select(0, p.j)
    g = p.gradW * _col(_edge_weight(V_j, p), p.gradW)
    return scatter_sum(torch.einsum("eab,eb->ea", ssum, g), p.i, p.n)
