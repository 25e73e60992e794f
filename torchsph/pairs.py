"""The pairs of one step: neighbours at x^n with their kernel values, and what every method needs of them.

:class:`StepPairs` is computed once per step from the positions at the start of the step and shared
by all sub-steps (PHYSICS §3: "neighbour lists and all kernel values and gradients are computed
once per step at x^n"). :class:`PairBuilder` owns the Verlet neighbour list that produces them.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .kernels import cubic_spline, cubic_spline_grad
from .neighbors import NeighborList, minimum_image
from .pressure import PairOperator, volume_ratio
from .schema import lattice_offsets
from .sph import Pairs, make_pairs
from .state import Layout, State

__all__ = ["StepPairs", "PairBuilder", "lattice_factor"]


@dataclass
class StepPairs:
    """Pair data at x^n (PHYSICS Step 1 items 2 and 6, geometric part).

    Attributes:
        ff: fluid–fluid pairs.  fb: fluid–boundary pairs (None without walls).
        op: the CSR pair operator of the pressure solves.
        phi: (N,) volume ratio φ (eq. 15).  n_neighbors: (N,) neighbours (fluid + wall, self excluded).
        scene: (N,) scene ids.  counts: (S,) fluid particles per scene (float, ≥ 1).
        A_ref: Σ_j V0²|∇W_ij|² of a full interior lattice particle (the geometric part of A_ref,
            PHYSICS Step 1.6: particles with A_i < 1e-6 A_ref get no pressure).
    """

    ff: Pairs
    fb: Pairs | None
    op: PairOperator
    phi: torch.Tensor
    n_neighbors: torch.Tensor
    scene: torch.Tensor
    counts: torch.Tensor
    A_ref: float

    def factor_floor(self, rho: torch.Tensor, V0: float) -> torch.Tensor:
        """A_min = 1e-6 A_ref with A_ref = (Σ V0²|∇W|²)/m for m = ρ̄ V0 (PHYSICS Step 1.6)."""
        return 1e-6 * self.A_ref / (rho * V0)


def lattice_factor(s: float, h: float, dim: int, V0: float) -> float:
    """Σ_j V0² |∇W_ij|² for an interior lattice particle (|g_i| = 0 there)."""
    x = lattice_offsets(s, h, dim)
    gw = cubic_spline_grad(x, torch.linalg.vector_norm(x, dim=1), h, dim)
    return float((V0 * V0 * (gw * gw).sum(1)).sum())


class PairBuilder:
    """Builds :class:`StepPairs` from a :class:`State`, reusing a Verlet candidate list.

    Args:
        layout: the batch layout (h, V0, periodic box).
        wall_volume: (M,) V_b.  wall_scene: (M,) scene ids of the walls.
        backend: neighbour backend (``cell`` or ``torch_cluster``).  skin: Verlet skin (m).
    """

    def __init__(self, layout: Layout, wall_volume: torch.Tensor, wall_scene: torch.Tensor, backend: str,
                 skin: float):
        self.layout = layout
        self.wall_volume, self.wall_scene = wall_volume, wall_scene
        periodic = layout.periodic if any(layout.periodic) else None
        self.skin = skin
        self.nlist = NeighborList(layout.h, skin=skin, backend=backend, periodic=periodic,
                                  box_min=layout.box_min if periodic else None,
                                  box_max=layout.box_max if periodic else None)
        self._wrap = (lambda dx: minimum_image(dx, layout.periodic, layout.box_min, layout.box_max)) \
            if periodic else None
        self.W0 = float(cubic_spline(torch.zeros((), dtype=torch.float64), layout.h, layout.dim))
        self.A_ref = lattice_factor(layout.s, layout.h, layout.dim, layout.V0)
        self._cand = None

    def _candidates(self, x_all: torch.Tensor, s_all: torch.Tensor, N: int):
        """Fluid–fluid and fluid–boundary candidate pairs within h + skin (Verlet list, DESIGN §3).

        :class:`~torchsph.neighbors.NeighborList` decides when to rebuild (a particle — fluid or
        moving wall — moved more than skin/2; one host sync per step); at a rebuild the candidates
        are split once into fluid–fluid and fluid–wall lists and boundary rows are dropped.
        """
        ci, cj, rebuilt = self.nlist.candidates(x_all, s_all)
        if rebuilt or self._cand is None:
            keep = torch.nonzero(ci < N).squeeze(1)
            i, j = ci.index_select(0, keep), cj.index_select(0, keep)
            isf = j < N
            self._cand = ((i[isf], j[isf]), (i[~isf], j[~isf] - N))
        return self._cand

    def __call__(self, state: State) -> StepPairs:
        lay = self.layout
        f, bx = state.fluid, state.boundary.x
        walls = bx.shape[0] > 0
        N = f.x.shape[0]
        x_all = torch.cat([f.x, bx]) if walls else f.x
        s_all = torch.cat([f.scene, self.wall_scene]) if walls else f.scene
        cand_ff, cand_fb = self._candidates(x_all, s_all, N)
        cut = lay.h if self.skin > 0 else None  # candidates within h + skin: keep the pairs within h
        ff = make_pairs(*cand_ff, f.x, f.x, N, lay.h, lay.dim, self._wrap, cut)
        fb = make_pairs(*cand_fb, f.x, bx, N, lay.h, lay.dim, self._wrap, cut) if walls else None
        Vb = self.wall_volume if walls else None
        op = PairOperator(ff, fb, lay.V0, Vb)
        phi = volume_ratio(ff, fb, lay.V0, Vb, self.W0)
        nn = torch.bincount(ff.i, minlength=N)
        if fb is not None:
            nn = nn + torch.bincount(fb.i, minlength=N)
        return StepPairs(ff=ff, fb=fb, op=op, phi=phi, n_neighbors=nn, scene=f.scene, counts=lay.counts,
                         A_ref=self.A_ref)
