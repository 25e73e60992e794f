"""The pairs of one step: neighbours at x^n with their kernel values, and what every method needs of them.

:class:`StepPairs` is computed once per step from the positions at the start of the step and shared
by all sub-steps (physics.md §3: "neighbour lists and all kernel values and gradients are computed
once per step at x^n"). :class:`PairBuilder` owns the Verlet neighbour list that produces them.
"""
from __future__ import annotations

import math
import dataclasses
from dataclasses import dataclass
from typing import NamedTuple, Optional

import torch

from .fuse import EAGER
from .kernels import cubic_spline, cubic_spline_grad
from .lattice import lattice_offsets
from .neighbors import NeighborList, box_lengths, periodic_wrap
from .pressure import PairOperator, volume_ratio
from .sph import Pairs, compact_neighbors, dense_pairs, make_pairs
from .state import Layout, State

__all__ = ["StepPairs", "PairBuilder", "active_counts", "PairGeometry", "lattice_factor", "dense_neighbors", "assemble", "evaluate",
           "LAYOUTS"]

#: pair layouts: ``dense`` (N, K) padded neighbour matrices (default), ``edges`` (E,) lists + CSR.
LAYOUTS = ("dense", "edges")
#: headroom of a dense neighbour matrix when it is allocated: K = ceil(HEADROOM · K_needed), rounded up to
#: a multiple of ALIGN; a matrix that overflows grows to at least GROWTH × its width, so that a run
#: reallocates (and the compiled step recompiles) rarely: once or twice instead of at every small rise of
#: the neighbour count (a 2D dam break at 5k particles reallocated three times in its first 60 steps).
HEADROOM = 1.2
GROWTH = 1.5
ALIGN = 8


@dataclass
class StepPairs:
    """Pair data at x^n (physics.md Step 1 items 2 and 6, geometric part).

    Attributes:
        ff: fluid–fluid pairs.  fb: fluid–boundary pairs (None without walls).
        op: the CSR pair operator of the pressure solves.
        phi: (N,) volume ratio φ (eq. 15).  n_neighbors: (N,) neighbours (fluid + wall, self excluded).
        scene: (N,) scene ids.  counts: (S,) fluid particles per scene (float, ≥ 1).
        A_ref: Σ_j V0²|∇W_ij|² of a full interior lattice particle (the geometric part of A_ref,
            physics.md Step 1.6: particles with A_i < 1e-6 A_ref get no pressure).
        active: (N,) bool, the rows that hold fluid in a batch with emitters (None: all): the one mask of the
            step's per-scene reductions. Inactive rows are in no pair, and ``counts`` counts active rows
            (:mod:`torchsph.emitter`).
    """

    ff: Pairs
    fb: Pairs | None
    op: PairOperator
    phi: torch.Tensor
    n_neighbors: torch.Tensor
    scene: torch.Tensor
    counts: torch.Tensor
    A_ref: float
    active: Optional[torch.Tensor] = None


class PairGeometry(NamedTuple):
    """The fixed pair geometry of a batch, as plain numbers (a compiled phase holds no tensor constants):
    kernel support ``h``, dimension, rest volume ``V0``, self weight ``W0`` = W(0), the lattice ``A_ref``
    (:func:`lattice_factor`), and the periodic axes with the box lengths (both None without periodic axes)."""

    h: float
    dim: int
    V0: float
    W0: float
    A_ref: float
    periodic: Optional[tuple]
    lengths: Optional[tuple]


def dense_neighbors(ci: torch.Tensor, cj: torch.Tensor, n: int, k: int, pad):
    """(n, k) neighbour matrix of the pairs (ci, cj) sorted by ci, and its padding mask.

    Args:
        ci, cj: (E,) target and source indices, ``ci`` non-decreasing.
        n: targets.  k: columns (≥ the largest row count; the caller checks).
        pad: padding index, an int or an (n,) tensor (a target's own index for fluid–fluid).

    Returns:
        ``(J, padded)``: (n, k) long and bool tensors on ``ci``'s device.
    """
    dev = ci.device
    counts = torch.bincount(ci, minlength=n)
    start = torch.cumsum(counts, 0) - counts
    slot = torch.arange(ci.numel(), device=dev) - start.index_select(0, ci)
    if isinstance(pad, torch.Tensor):
        J = pad.view(n, 1).expand(n, k).clone()
    else:
        J = torch.full((n, k), int(pad), dtype=torch.long, device=dev)
    J[ci, slot] = cj
    padded = torch.arange(k, device=dev).unsqueeze(0) >= counts.unsqueeze(1)
    return J, padded


def lattice_factor(s: float, h: float, dim: int, V0: float) -> float:
    """Σ_j V0² |∇W_ij|² for an interior lattice particle (|g_i| = 0 there)."""
    x = lattice_offsets(s, h, dim)
    gw = cubic_spline_grad(x, torch.linalg.vector_norm(x, dim=1), h, dim)
    return float((V0 * V0 * (gw * gw).sum(1)).sum())


def active_counts(active: torch.Tensor, scene: torch.Tensor, num_scenes: int, dtype) -> torch.Tensor:
    """(S,) active fluid particles per scene, at least 1 (the divisor of the per-scene means with emitters)."""
    return torch.zeros(num_scenes, dtype=dtype, device=active.device).index_add(0, scene, active.to(dtype)).clamp_min(1)


class PairBuilder:
    """Builds :class:`StepPairs` from a :class:`State`, reusing a Verlet candidate list.

    Args:
        layout: the batch layout (h, V0, periodic box).
        wall_volume: (M,) V_b.  wall_scene: (M,) scene ids of the walls.
        backend: neighbour backend (``cell`` or ``torch_cluster``).  skin: Verlet skin (m).
        pair_layout: ``dense`` (fixed-shape (N, K) neighbour matrices, in the style of jax-md's
            ``allocate``/``update``) or ``edges`` (pair lists compacted to r < h every step).

    Dense layout: at a rebuild the candidates (within h + skin) fill (N, Kc) matrices; every step
    packs those within h into (N, K) matrices (:func:`~torchsph.sph.compact_neighbors`, on the device)
    that the step's pair passes use. Both widths are allocated with :data:`HEADROOM` and only grow:
    a rebuild with more candidates, or a step with more pairs than K (the packing's overflow flag,
    checked once per step), reallocates and redoes the packing — never truncates
    (:attr:`reallocations` counts the growths). Between growths the shapes do not change, so the
    compiled step does not recompile.
    """

    def __init__(self, layout: Layout, wall_volume: torch.Tensor, wall_scene: torch.Tensor, backend: str,
                 skin: float, pair_layout: str = "dense", fuse=None):
        if pair_layout not in LAYOUTS:
            raise ValueError(f"pair layout must be one of {', '.join(LAYOUTS)}, got {pair_layout!r}")
        self.layout = layout
        self.pair_layout = pair_layout
        self.wall_volume, self.wall_scene = wall_volume, wall_scene
        periodic = layout.periodic if any(layout.periodic) else None
        self.skin = skin
        self.nlist = NeighborList(layout.h, skin=skin, backend=backend, periodic=periodic,
                                  box_min=layout.box_min if periodic else None,
                                  box_max=layout.box_max if periodic else None)
        self.W0 = float(cubic_spline(torch.zeros((), dtype=torch.float64), layout.h, layout.dim))
        self.A_ref = lattice_factor(layout.s, layout.h, layout.dim, layout.V0)
        self.geometry = PairGeometry(layout.h, layout.dim, layout.V0, self.W0, self.A_ref,
                                     tuple(periodic) if periodic else None,
                                     box_lengths(layout.box_min, layout.box_max) if periodic else None)
        self._wrap = periodic_wrap(self.geometry.periodic, self.geometry.lengths)
        self._cand = None
        self.capacity = [0, 0]  # allocated Kc of the fluid–fluid and fluid–boundary candidate matrices
        self.pair_capacity = [0, 0]  # allocated K of the packed pair matrices
        self.reallocations = 0
        self.pack = True
        self._active = None  # the active mask the search index below belongs to (emitters; by identity)
        self._search = self._counts = None
        # the dense layout's shapes are static between reallocations: its evaluation is a compiled phase
        self._evaluate = (fuse or EAGER)(evaluate) if pair_layout == "dense" else evaluate

    def _split(self, ci, cj, N):
        """Candidates → fluid–fluid and fluid–wall lists (boundary rows dropped), sorted by i."""
        keep = torch.nonzero(ci < N).squeeze(1)
        i, j = ci.index_select(0, keep), cj.index_select(0, keep)
        isf = j < N
        return (i[isf], j[isf]), (i[~isf], j[~isf] - N)

    def _grow(self, caps: list, which: int, need: int) -> None:
        if need > caps[which]:
            k = math.ceil(HEADROOM * need)
            if caps[which]:
                self.reallocations += 1
                k = max(k, math.ceil(GROWTH * caps[which]))
            caps[which] = max(ALIGN, -(-k // ALIGN) * ALIGN)

    def _dense(self, cand_ff, cand_fb, N: int, walls: bool, x, bx):
        """(N, Kc) matrices of both candidate lists, growing a matrix that overflows; the packed widths K
        start at the pair counts within h at this rebuild."""
        out = []
        pads = (torch.arange(N, device=cand_ff[0].device), 0)
        src = (x, bx)
        for which, (i, j) in enumerate((cand_ff, cand_fb)):
            if which == 1 and not walls:
                out.append(None)
                continue
            d = x.index_select(0, i) - src[which].index_select(0, j)
            if self._wrap is not None:
                d = self._wrap(d)
            within = (d * d).sum(1) < self.layout.h ** 2
            counts = torch.stack([torch.bincount(i, minlength=N), torch.bincount(i[within], minlength=N)])
            need_c, need_k = counts.amax(1).tolist() if N else (0, 0)  # the rebuild's one sync
            self._grow(self.capacity, which, need_c)
            self._grow(self.pair_capacity, which, need_k)
            out.append(dense_neighbors(i, j, N, self.capacity[which], pads[which]))
        return tuple(out)

    def _candidates(self, x_all: torch.Tensor, s_all: torch.Tensor, N: int, walls: bool, x, bx):
        """Fluid–fluid and fluid–boundary candidate pairs within h + skin (Verlet list, architecture.md §3).

        :class:`~torchsph.neighbors.NeighborList` decides when to rebuild (a particle — fluid or
        moving wall — moved more than skin/2; one host sync per step); at a rebuild the candidates
        are split once into fluid–fluid and fluid–wall lists (dense: matrices) and boundary rows
        are dropped.
        """
        if self._search is not None:  # emitters: search the active particles only, pairs mapped back
            ci, cj, rebuilt = self.nlist.candidates(x_all.index_select(0, self._search),
                                                    s_all.index_select(0, self._search))
            if rebuilt or self._cand is None:
                ci, cj = self._search.index_select(0, ci), self._search.index_select(0, cj)
        else:
            ci, cj, rebuilt = self.nlist.candidates(x_all, s_all)
        if rebuilt or self._cand is None:
            cand = self._split(ci, cj, N)
            self._cand = self._dense(*cand, N, walls, x, bx) if self.pair_layout == "dense" else cand
        return self._cand

    def __call__(self, state: State) -> StepPairs:
        lay = self.layout
        f, bx = state.fluid, state.boundary.x
        walls = bx.shape[0] > 0
        N = f.x.shape[0]
        x_all = torch.cat([f.x, bx]) if walls else f.x
        s_all = torch.cat([f.scene, self.wall_scene]) if walls else f.scene
        counts = lay.counts
        if f.active is not None:
            counts = self._track_active(f.active, f.scene, bx.shape[0], lay.num_scenes)
        cand_ff, cand_fb = self._candidates(x_all, s_all, N, walls, f.x, bx)
        Vb = self.wall_volume if walls else None
        if self.pair_layout == "edges":
            cut = lay.h if self.skin > 0 else None  # candidates within h + skin: keep the pairs within h
            return self._with_active(self._evaluate(f.x, bx, cand_ff, cand_fb if walls else None, f.scene, counts, Vb,
                                                    self.geometry, "edges", cut=cut)[0], f.active)
        while True:
            pairs, overflow = self._evaluate(f.x, bx, cand_ff, cand_fb, f.scene, counts, Vb, self.geometry,
                                             "dense", k=tuple(self.pair_capacity) if self.pack else None)
            over = overflow.tolist()  # one sync per step: more pairs than packed columns?
            if not any(over):
                return self._with_active(pairs, f.active)
            for which in (0, 1):
                if over[which]:
                    self._grow(self.pair_capacity, which, self.pair_capacity[which] + 1)


    def _track_active(self, active, scene, num_walls: int, num_scenes: int):
        """A new active mask (emitters placed a layer; masks are never changed in place, so identity tells):
        the index of the particles to search (active fluid, then every wall) and the active counts per scene,
        (S,) float ≥ 1; a new index forces a rebuild of the candidates."""
        if active is not self._active:
            self._active = active
            keep = torch.cat([active, torch.ones(num_walls, dtype=torch.bool, device=active.device)])
            self._search = torch.nonzero(keep).squeeze(1)
            self._counts = active_counts(active, scene, num_scenes, self.layout.counts.dtype)
            self.nlist.reset()
            self._cand = None
        return self._counts

    @staticmethod
    def _with_active(pairs: StepPairs, active) -> StepPairs:
        return pairs if active is None else dataclasses.replace(pairs, active=active)


def assemble(ff: Pairs, fb: Pairs | None, scene, counts, Vb, V0: float, W0: float, A_ref: float) -> StepPairs:
    """StepPairs of given pair sets: the pressure operator, φ (eq. 15) and the neighbour counts."""
    op = PairOperator(ff, fb, V0, Vb)
    phi = volume_ratio(ff, fb, V0, Vb, W0)
    nn = ff.count()
    if fb is not None:
        nn = nn + fb.count()
    return StepPairs(ff=ff, fb=fb, op=op, phi=phi, n_neighbors=nn, scene=scene, counts=counts, A_ref=A_ref)


def evaluate(x, bx, cand_ff, cand_fb, scene, counts, Vb, geo: PairGeometry, layout: str = "dense", k=None,
             cut: float | None = None):
    """The step's :class:`StepPairs` from the candidates (a pure function, the one place they are built; the
    compiled phase ``neighbours`` in the dense layout). Returns (StepPairs, overflow).

    ``layout="dense"``: ``cand_ff``/``cand_fb`` are (J, padded) candidate matrices (``cand_fb`` None without
    walls); the candidates within h are packed into ``k = (K_ff, K_fb)`` columns (None: every candidate slot,
    W = ∇W = 0 beyond h); overflow (2,) bool says a packed matrix was too narrow (then the pairs are not
    valid). ``layout="edges"``: (i, j) candidate lists, kept within ``cut`` (None: all); overflow is None.
    """
    wrap = periodic_wrap(geo.periodic, geo.lengths)
    if layout == "dense":
        ff, fb, overflow = _dense_pair_sets(x, bx, cand_ff, cand_fb, geo, k, wrap)
    else:
        N = x.shape[0]
        ff = make_pairs(*cand_ff, x, x, N, geo.h, geo.dim, wrap, cut)
        fb = make_pairs(*cand_fb, x, bx, N, geo.h, geo.dim, wrap, cut) if cand_fb is not None else None
        overflow = None
    return assemble(ff, fb, scene, counts, Vb, geo.V0, geo.W0, geo.A_ref), overflow


def _dense_pair_sets(x, bx, cand_ff, cand_fb, geo: PairGeometry, k, wrap):
    """Fluid–fluid and fluid–wall :class:`~torchsph.sph.Pairs` of the dense layout (:func:`evaluate`), and
    the (2,) overflow flags of the packing."""
    N, h, dim = x.shape[0], geo.h, geo.dim
    no = torch.zeros((), dtype=torch.bool, device=x.device)
    if k is None:  # every candidate slot (W = ∇W = 0 beyond h)
        (Jf, padf), over_f = cand_ff, no
    else:
        Jf, padf, over_f = compact_neighbors(*cand_ff, x, x, h, k[0], torch.arange(N, device=x.device).unsqueeze(1),
                                             wrap)
    ff = dense_pairs(Jf, padf, x, x, h, dim, wrap)
    fb, over_b = None, no
    if cand_fb is not None:
        if k is None:
            Jb, padb = cand_fb
        else:
            Jb, padb, over_b = compact_neighbors(*cand_fb, x, bx, h, k[1], 0, wrap)
        fb = dense_pairs(Jb, padb, x, bx, h, dim, wrap)
    return ff, fb, torch.stack([over_f, over_b])
