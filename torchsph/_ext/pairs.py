"""The step's pairs on the fused path: a cell list rebuilt every step and two int32 CSR matrices (issue 23).

:class:`FusedPairBuilder` is the fused path's :class:`~torchsph.pairs.PairBuilder`: one call of
``torchsph_ext::cell_pairs`` per step sorts the particles by (scene, cell) and finds the pairs within h; no
Verlet list, no per-pair W, x_ij or r is kept. What it returns is an ordinary :class:`~torchsph.pairs.StepPairs`
whose ``ff`` and ``fb`` are :class:`FusedPairSet` handles (the CSR, ``val_ij = V_j ∇W_ij``) and whose ``op`` is a
:class:`FusedOperator`. The physics functions that have a fused pass (:mod:`torchsph._ext.passes`) see the handle's
``fused`` flag and call it; any other use of a handle (``p.W``, ``p.at_j(f)``, ``p.sum(v)``, …) builds the
reference :class:`~torchsph.sph.Pairs` from the CSR once and delegates to it, so every operator of the reference
path still works on the fused pairs (slower, same numbers).
"""
from __future__ import annotations

from typing import Optional

import torch

from ..kernels import cubic_spline
from ..neighbors import box_lengths, periodic_wrap
from ..pairs import PairBuilder, StepPairs, active_counts, lattice_factor
from ..sph import Pairs, make_pairs, rowdot
from ..state import Layout, State
from . import passes
from .ops import OPS

__all__ = ["FusedPairSet", "FusedOperator", "FusedPairBuilder", "CELLS_PER_H"]

#: cells per support radius of the cell list, by dimension (cells of h/k; a particle scans (2k + 1)^(D-1) rows of
#: 2k + 1 cells): measured fastest at 1 thread on the 2D and 3D dam breaks (docs/performance.md)
CELLS_PER_H = {2: 2, 3: 1}


class FusedPairSet:
    """One pair set of a step (fluid–fluid or fluid–wall) as an int32 CSR over the fluid targets.

    Attributes:
        ptr: (N + 1,) int32 row offsets.  col: (E,) int32 sources.  val: (E, D) V_j ∇W_ij.
        xi: (N, D) target positions.  xj: source positions.  V: V0 (fluid–fluid, a float) or the (M,) wall
        volumes that ``val`` holds.  n: targets.  h: support.  periodic: axis bit mask.  box_len: periodic lengths.
        g: (N, D) Σ_j V_j ∇W_ij (the row sums of ``val``).
        fused: true (the physics functions dispatch on it).  passes: :mod:`torchsph._ext.passes`.
    """

    fused = True
    dense = False
    passes = passes

    def __init__(self, ptr, col, val, xi, xj, V, g, h: float, dim: int, periodic: int, box_len: list, wrap):
        self.ptr, self.col, self.val, self.xi, self.xj, self.V, self.g = ptr, col, val, xi, xj, V, g
        self.n = xi.shape[0]
        self.h, self.dim, self.periodic, self.box_len = h, dim, periodic, box_len
        self._wrap = wrap
        self._pairs: Optional[Pairs] = None

    @property
    def num_edges(self) -> int:
        return int(self.col.numel())

    def count(self) -> torch.Tensor:
        """(n,) pairs of each target."""
        return (self.ptr[1:] - self.ptr[:-1]).long()

    def same_volume(self, V) -> bool:
        """Whether ``V`` is the source volume folded into ``val`` (else a pass must not use ``val``)."""
        if isinstance(self.V, torch.Tensor):
            return isinstance(V, torch.Tensor) and (V is self.V or (V.shape == self.V.shape
                                                                     and V.data_ptr() == self.V.data_ptr()))
        if isinstance(V, torch.Tensor):
            return V.dim() == 0 and float(V) == self.V
        return isinstance(V, (int, float)) and float(V) == self.V

    def pairs(self) -> Pairs:
        """The reference :class:`~torchsph.sph.Pairs` of this set (edge layout, sorted by target; built once)."""
        if self._pairs is None:
            i = torch.repeat_interleave(torch.arange(self.n, device=self.col.device), self.count(),
                                        output_size=self.num_edges)
            self._pairs = make_pairs(i, self.col.long(), self.xi, self.xj, self.n, self.h, self.dim, self._wrap)
        return self._pairs

    def __getattr__(self, name):  # i, j, x_ij, r, W, gradW, at_i, at_j, sum, valid: the reference pairs'
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.pairs(), name)


class FusedOperator:
    """The pressure solves' sums on the fused path (the interface of :class:`torchsph.pressure.PairOperator`).

    ``G p`` and ``Σ_d G_d u_d`` are passes over the fluid–fluid CSR; a whole Jacobi solve is one op
    (:meth:`jacobi`, called by :func:`torchsph.pressure._jacobi`).
    """

    fused = True
    dense = False

    def __init__(self, ff: FusedPairSet, fb: FusedPairSet | None, V0: float, Vb):
        self.ff, self.fb, self.V0, self.Vb = ff, fb, V0, Vb
        self.N, self.D = ff.n, ff.dim
        self.gF = ff.g
        self.gB = fb.g if fb is not None else torch.zeros_like(ff.g)
        self.g = self.gF + self.gB
        self.empty = ff.num_edges == 0

    def pressure_sum(self, p: torch.Tensor) -> torch.Tensor:
        """Σ_j V0 (p_i + p_j) ∇W_ij + Σ_b V_b p_i ∇W_ib. (N, D)."""
        ff = self.ff
        return p.unsqueeze(1) * self.g + OPS.csr_matvec(ff.ptr, ff.col, ff.val, p)

    def divergence(self, u: torch.Tensor, ub_term: torch.Tensor | None) -> torch.Tensor:
        """Σ_j V0 (u_i − u_j)·∇W_ij + Σ_b V_b (u_i − v_b)·∇W_ib, with ``ub_term`` = Σ_b V_b v_b·∇W_ib. (N,)."""
        ff = self.ff
        out = rowdot(u, self.g) - OPS.csr_vdot(ff.ptr, ff.col, ff.val, u)
        return out if ub_term is None else out - ub_term

    def boundary_velocity_term(self, vb: torch.Tensor) -> torch.Tensor | None:
        """Σ_b V_b v_b·∇W_ib (None without wall pairs)."""
        fb = self.fb
        if fb is None or fb.num_edges == 0:
            return None
        return OPS.csr_vdot(fb.ptr, fb.col, fb.val, vb)

    def factor(self, rho: torch.Tensor, zeta: torch.Tensor) -> torch.Tensor:
        """The VFSPH factor A_i = ζ_i |g_i|²/m_i + Σ_j ζ_j V0² |∇W_ij|²/m_j, m = ρ̄ V0
        (:func:`torchsph.pressure.dfsph_factor`)."""
        ff = self.ff
        return OPS.csr_factor(ff.ptr, ff.col, ff.val, self.g, rho, zeta, float(self.V0))

    def jacobi(self, u, vb, phi, nn, n_min, dt, A, rho, zeta, scene, num_scenes, counts, tol, min_it, max_it,
               p_init, A_ref):
        """:func:`torchsph.pressure._jacobi` in one op: its start (:func:`~torchsph.pressure._jacobi_start`: the wall
        term, the A_min floor, the warm start) and every iteration with its convergence check.

        Returns (u, a_total, P, iterations (S,), error (S,)).
        """
        ff, fb = self.ff, self.fb
        walls = vb is not None and fb is not None and fb.num_edges > 0
        b = (fb.ptr, fb.col, fb.val, vb) if walls else (None, None, None, None)
        return OPS.jacobi(ff.ptr, ff.col, ff.val, self.g, *b, u, A, rho, zeta, p_init, phi, nn, int(n_min), float(dt),
                          float(self.V0), -1.0 if A_ref is None else float(A_ref), scene, counts, float(tol),
                          int(min_it), int(max_it))


def _geometry(layout: Layout):
    periodic = layout.periodic if any(layout.periodic) else None
    mask = sum(1 << d for d, p in enumerate(layout.periodic) if p)
    lengths = box_lengths(layout.box_min, layout.box_max) if periodic else None
    lo = [float(v) for v in layout.box_min.tolist()] if periodic else [0.0] * layout.dim
    box_len = list(lengths) if periodic else [0.0] * layout.dim
    return periodic, mask, lengths, lo, box_len


class FusedPairBuilder:
    """The fused path's pair builder: :class:`~torchsph.pairs.StepPairs` of a :class:`~torchsph.state.State` from
    one ``cell_pairs`` op (a counting sort into cells of h/k and one pass over the neighbour cells).

    Args:
        layout: the batch layout (h, V0, periodic box).  wall_volume: (M,) V_b.  wall_scene: (M,) scene ids.
        cells_per_h: k (default :data:`CELLS_PER_H` of the dimension).

    States whose positions require grad get the reference builder's pairs (edge layout): the passes are
    forward-only.
    """

    pair_layout = "fused"

    def __init__(self, layout: Layout, wall_volume: torch.Tensor, wall_scene: torch.Tensor,
                 cells_per_h: int | None = None):
        self.layout = layout
        self.wall_volume, self.wall_scene = wall_volume, wall_scene
        self.k = cells_per_h or CELLS_PER_H[layout.dim]
        periodic, self.mask, lengths, self.box_lo, self.box_len = _geometry(layout)
        self._wrap = periodic_wrap(tuple(periodic) if periodic else None, lengths)
        self.W0 = float(cubic_spline(torch.zeros((), dtype=torch.float64), layout.h, layout.dim))
        self.A_ref = lattice_factor(layout.s, layout.h, layout.dim, layout.V0)
        self.reallocations = 0
        self._reference = None
        self._active = self._counts = None  # the emitters' active mask the counts belong to (by identity)

    def reference(self) -> PairBuilder:
        """The reference builder (edge layout, skin 0: exact pairs at every call) for inputs that require grad."""
        if self._reference is None:
            self._reference = PairBuilder(self.layout, self.wall_volume, self.wall_scene, "cell", 0.0, "edges")
        return self._reference

    def __call__(self, state: State) -> StepPairs:
        lay = self.layout
        f, bx = state.fluid, state.boundary.x
        if torch.is_grad_enabled() and (f.x.requires_grad or bx.requires_grad):
            return self.reference()(state)
        active = f.active  # emitters: inactive slots are in no pair (the op skips them), and the counts are active
        walls = bx.shape[0] > 0
        Vb = self.wall_volume.to(f.x.dtype) if walls else f.x.new_zeros((0,))
        ws = self.wall_scene if walls else f.scene.new_zeros((0,))
        bxx = bx if walls else f.x.new_zeros((0, lay.dim))
        fp, fc, fv, bp, bc, bv, phi, nn, gF, gB = OPS.cell_pairs(
            f.x, f.scene, bxx, ws, Vb, active, lay.h, lay.V0, lay.num_scenes, self.box_lo, self.box_len, self.mask,
            self.k)
        geo = (lay.h, lay.dim, self.mask, self.box_len, self._wrap)
        ff = FusedPairSet(fp, fc, fv, f.x, f.x, lay.V0, gF, *geo)
        fb = FusedPairSet(bp, bc, bv, f.x, bx, self.wall_volume, gB, *geo) if walls else None
        op = FusedOperator(ff, fb, lay.V0, self.wall_volume if walls else None)
        return StepPairs(ff=ff, fb=fb, op=op, phi=phi, n_neighbors=nn, scene=f.scene,
                         counts=lay.counts if active is None else self._active_counts(active, f.scene),
                         A_ref=self.A_ref, active=active)

    def _active_counts(self, active: torch.Tensor, scene: torch.Tensor) -> torch.Tensor:
        """:func:`~torchsph.pairs.active_counts`, recomputed only for a new mask (emitters never change one in place,
        so identity tells, as in the reference builder)."""
        if active is not self._active:
            self._active = active
            self._counts = active_counts(active, scene, self.layout.num_scenes, self.layout.counts.dtype)
        return self._counts
