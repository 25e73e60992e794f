"""Edge-level SPH operators: gather over pairs, ``index_add_`` over targets.

Conventions (PyG-like, architecture.md §2): a :class:`Pairs` holds ordered pairs ``(i, j)`` — ``i`` the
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
    "dense_pairs",
    "compact_neighbors",
    "scatter_sum",
    "interpolate",
    "gradient_diff",
    "divergence_rel",
    "laplacian_morris",
    "laplacian_monaghan",
    "divergence_symmetric",
    "rowdot",
]

#: regulariser of the Laplacian denominators, r² + ETA2·h² (physics.md §1.2).
ETA2 = 0.01


@dataclass
class Pairs:
    """Ordered pairs with cached geometry, in one of two layouts.

    * **edges** (``dense=False``): ``i``, ``j`` are (E,) index tensors; per-pair values are (E, ...).
    * **dense** (``dense=True``, jax-md style): ``j`` is an (N, K) neighbour matrix padded with a
      padding index, ``i`` is ``arange(N)`` as an (N, 1) column; per-pair values are (N, K, ...).
      Padded slots have ``x_ij = 0``, ``r = 0``, ``W = 0`` and ``∇W = 0``, so every pair term
      built from W or ∇W vanishes there; candidates between h and h + skin have W = ∇W = 0 by the
      kernel's support. :attr:`valid` marks the real pairs (r < h).

    Operators use :meth:`at_i`, :meth:`at_j` and :meth:`sum` and so run unchanged on either layout;
    ``x[p.i]`` and ``x[p.j]`` (advanced indexing) broadcast correctly on both.
    """

    i: torch.Tensor
    j: torch.Tensor
    x_ij: torch.Tensor
    r: torch.Tensor
    W: torch.Tensor
    gradW: torch.Tensor
    n: int  # number of target particles (dim_size of every scatter)
    h: float
    dense: bool = False

    @property
    def num_edges(self) -> int:
        """Pair slots (E, or N·K in the dense layout: padding included)."""
        return int(self.j.numel())

    def at_i(self, f: torch.Tensor) -> torch.Tensor:
        """Target values per pair: (E, ...) or, dense, (N, 1, ...) broadcasting over the K slots."""
        if self.dense:
            return f.unsqueeze(1)
        return f.index_select(0, self.i)

    def at_j(self, f: torch.Tensor) -> torch.Tensor:
        """Source values per pair: (E, ...) or (N, K, ...)."""
        if self.dense:
            return f.index_select(0, self.j.reshape(-1)).view(self.j.shape + f.shape[1:])
        return f.index_select(0, self.j)

    def sum(self, v: torch.Tensor) -> torch.Tensor:
        """Σ over each target's pairs: (E, ...) or (N, K, ...) → (n, ...)."""
        if self.dense:
            return v.sum(1)
        return scatter_sum(v, self.i, self.n)

    @property
    def valid(self) -> torch.Tensor:
        """Real pairs (r < h, padding excluded): (E,) all true, or (N, K)."""
        if self.dense:
            return self.W > 0  # the cubic spline is positive on [0, h); padding has W = 0
        return torch.ones(self.i.shape, dtype=torch.bool, device=self.i.device)

    def count(self) -> torch.Tensor:
        """(n,) number of real pairs of each target."""
        if self.dense:
            return self.valid.sum(1)
        return torch.bincount(self.i, minlength=self.n)


def _displacements(J, x_i, x_j, wrap):
    N, K = J.shape
    x_ij = x_i.unsqueeze(1) - x_j.index_select(0, J.reshape(-1)).view(N, K, x_j.shape[-1])  # K may be 0
    return wrap(x_ij) if wrap is not None else x_ij


def compact_neighbors(J: torch.Tensor, pad: torch.Tensor, x_i: torch.Tensor, x_j: torch.Tensor, h: float, k: int,
                      pad_index, wrap=None):
    """The candidates of an (N, Kc) matrix that lie within h, packed into the first columns of an (N, k) one.

    Fixed shapes and no host sync (a per-row cumulative count places each pair), so it runs inside the
    compiled step. Pairs beyond column k would be dropped: ``overflow`` (0-d bool) says so, and the
    caller must then grow k and redo (:class:`torchsph.pairs.PairBuilder` does; nothing is truncated).

    Args:
        J, pad: (N, Kc) candidate indices and padding mask.  x_i, x_j: targets, sources.  h: cutoff.
        k: columns of the result.  pad_index: (N, 1) or int, the index padded slots get.

    Returns:
        ``(J_k, pad_k, overflow)``.
    """
    N = J.shape[0]
    x_ij = _displacements(J, x_i, x_j, wrap)
    within = (rowdot(x_ij, x_ij) < h * h) & ~pad
    count = within.sum(1)
    slot = torch.where(within, torch.cumsum(within.long(), 1) - 1, torch.full_like(J, k)).clamp_max(k)
    if isinstance(pad_index, torch.Tensor):
        out = pad_index.expand(N, k + 1).clone()
    else:
        out = torch.full((N, k + 1), int(pad_index), dtype=J.dtype, device=J.device)
    out = out.scatter(1, slot, J)[:, :k]  # column k collects the slots that are not pairs
    pad_k = torch.arange(k, device=J.device).unsqueeze(0) >= count.unsqueeze(1)
    out = torch.where(pad_k, pad_index if isinstance(pad_index, torch.Tensor) else torch.full_like(out, int(pad_index)),
                      out)
    return out, pad_k, (count > k).any()


def dense_pairs(J: torch.Tensor, pad: torch.Tensor, x_i: torch.Tensor, x_j: torch.Tensor, h: float, dim: int,
                wrap=None) -> Pairs:
    """Dense-layout :class:`Pairs` from an (N, K) neighbour matrix.

    Args:
        J: (N, K) source indices into ``x_j``; padded slots hold any valid index.
        pad: (N, K) bool, true on padded slots.
        x_i: (N, D) targets.  x_j: (M, D) sources.  h, dim: kernel.  wrap: as in :func:`make_pairs`.
    """
    N, K = J.shape
    x_ij = _displacements(J, x_i, x_j, wrap)
    x_ij = torch.where(pad.unsqueeze(-1), torch.zeros_like(x_ij), x_ij)
    r = rowdot(x_ij, x_ij).sqrt()
    W, gradW = cubic_spline_and_grad(x_ij, r, h, dim)
    W = torch.where(pad, torch.zeros_like(W), W)
    i = torch.arange(N, device=J.device).unsqueeze(1)
    return Pairs(i=i, j=J, x_ij=x_ij, r=r, W=W, gradW=gradW, n=N, h=h, dense=True)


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
    """Σ over edges grouped by ``index``: (E, ...) → (n, ...).

    Inside a compiled region this is the opaque op ``torchsph::scatter_sum`` (the same ``index_add_``):
    inductor's multi-threaded C++ code for an atomic scatter into a tiny output (the per-scene sums, S = 1)
    fails to generate (torch 2.13, 2+ threads), and an extern call costs nothing there.
    """
    if torch.compiler.is_compiling():
        return _scatter_sum_op(values, index, n)
    out = values.new_zeros((n,) + tuple(values.shape[1:]))
    return out.index_add_(0, index, values)


@torch.library.custom_op("torchsph::scatter_sum", mutates_args=())
def _scatter_sum_op(values: torch.Tensor, index: torch.Tensor, n: int) -> torch.Tensor:
    return values.new_zeros((n,) + tuple(values.shape[1:])).index_add_(0, index, values)


@_scatter_sum_op.register_fake
def _(values, index, n):
    return values.new_empty((n,) + tuple(values.shape[1:]))


def _edge_weight(V, p: Pairs):
    """Per-edge source volume from a Python/0-d scalar or a per-source (N_j,) tensor."""
    if isinstance(V, torch.Tensor) and V.dim() > 0:
        return p.at_j(V)
    return V


def _col(w, like: torch.Tensor):
    """Broadcast a per-edge weight ((E,) or (N, K)) or scalar against an (E, ...) / (N, K, ...) tensor."""
    if isinstance(w, torch.Tensor) and w.dim() > 0:
        return w.reshape(w.shape + (1,) * (like.dim() - w.dim()))
    return w


def interpolate(p: Pairs, f_j: torch.Tensor, V_j) -> torch.Tensor:
    """Σ_j V_j f_j W_ij (eq. 2 for values; eq. 15 with f ≡ 1). ``f_j`` is per source (N_j, ...)."""
    w = p.W * _edge_weight(V_j, p)
    fj = p.at_j(f_j)
    return p.sum(fj * _col(w, fj))


def gradient_diff(p: Pairs, f_i: torch.Tensor, f_j: torch.Tensor, V_j) -> torch.Tensor:
    """Difference-form gradient Σ_j V_j (f_j − f_i) ⊗ ∇W_ij (eq. 2, exact for constants).

    Args:
        f_i: (N_i, F) target values; f_j: (N_j, F) source values (F may be D for a vector field).

    Returns:
        (N_i, F, D): ``out[n, a, b] = ∂f_a/∂x_b`` (for a velocity field this is L of physics.md §0).
    """
    dv = p.at_j(f_j) - p.at_i(f_i)
    g = p.gradW * _col(_edge_weight(V_j, p), p.gradW)
    return p.sum(dv.unsqueeze(-1) * g.unsqueeze(-2))


def divergence_rel(p: Pairs, u_i: torch.Tensor, u_j: torch.Tensor, V_j) -> torch.Tensor:
    """Σ_j V_j (u_i − u_j)·∇W_ij  — the rate Dφ_i/Dt of the volume ratio (= −∇·u). (N_i,)."""
    w = _edge_weight(V_j, p)
    s = rowdot(p.at_i(u_i) - p.at_j(u_j), p.gradW)
    return p.sum(s * w)


def laplacian_morris(p: Pairs, v_i: torch.Tensor, v_j: torch.Tensor, V_j, edge_weight=None) -> torch.Tensor:
    """Morris/Brookshaw Laplacian 2 Σ_j V_j (v_i − v_j)(x_ij·∇W_ij)/(r² + 0.01h²) [MFZ97].

    Works for scalar (N,) or vector (N, F) fields. ``edge_weight`` (E,) multiplies each pair term
    (e.g. a pair viscosity μ_ij for non-Newtonian flow).
    """
    w = _edge_weight(V_j, p)
    if edge_weight is not None:
        w = w * edge_weight
    c = 2.0 * w * rowdot(p.x_ij, p.gradW) / (p.r * p.r + ETA2 * p.h * p.h)
    dv = p.at_i(v_i) - p.at_j(v_j)
    return p.sum(dv * _col(c, dv))


def laplacian_monaghan(p: Pairs, v_i: torch.Tensor, v_j: torch.Tensor, V_j, dim: int,
                       edge_weight=None) -> torch.Tensor:
    """Monaghan's vector Laplacian 2(d+2) Σ_j V_j (v_ij·x_ij)/(r² + 0.01h²) ∇W_ij [Mon92].

    Central pair force (conserves angular momentum); ~35 % low for shear on 2D lattices
    (physics.md §1.2). ``edge_weight`` (E,) multiplies each pair term.
    """
    w = _edge_weight(V_j, p)
    if edge_weight is not None:
        w = w * edge_weight
    vx = rowdot(p.at_i(v_i) - p.at_j(v_j), p.x_ij)
    c = 2.0 * (dim + 2) * w * vx / (p.r * p.r + ETA2 * p.h * p.h)
    return p.sum(c.unsqueeze(-1) * p.gradW)


def divergence_symmetric(p: Pairs, s_i: torch.Tensor, s_j: torch.Tensor, V_j) -> torch.Tensor:
    """Σ_j V_j (s_i + s_j)·∇W_ij for a tensor field s (N, D, D): (s·∇W)_a = s_ab ∂_b W.

    The momentum-conserving symmetric divergence of eqs. 20/25 (physics.md §1.2). Pass
    ``s_j = s_i`` gathered on the boundary side for stress mirroring.
    """
    ssum = p.at_i(s_i) + p.at_j(s_j)
    g = p.gradW * _col(_edge_weight(V_j, p), p.gradW)
    return p.sum(matvec(ssum, g))


def matvec(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(..., A, B) · (..., B) → (..., A) as B broadcast multiply-adds (no einsum dispatch; fuses when compiled)."""
    out = a[..., 0] * b[..., 0:1]
    for d in range(1, a.shape[-1]):
        out = out + a[..., d] * b[..., d:d + 1]
    return out
