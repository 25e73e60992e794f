"""Fixed-radius neighbour search for flat batches of particles (architecture.md §2, §3).

All particles of all scenes of a batch live in one index space; ``scene (N,)`` says which
scene each particle belongs to. :func:`radius_pairs` returns *every ordered pair* ``(i, j)``
with ``|x_i - x_j| < r`` (strict), ``i != j`` and ``scene[i] == scene[j]``, sorted by ``i``
then ``j``, so both backends return identical tensors:

* ``"cell"`` — our uniform grid in pure torch (CPU and CUDA). Points are sorted once by a
  cell key that contains the scene id (scenes never connect). One axis (the *sweep* axis) has
  fine cells and is contiguous in key order, so for every point and every cell row of its
  neighbourhood one ``[start, end)`` range of the sorted array covers the exact interval
  ``[x - h, x + h]`` of that row, where ``h`` is the half-chord left after the distance to the
  row (per-point pruning). Ranges are expanded to candidates with cumsum/repeat tricks in
  chunks of bounded size, filtered by distance, mapped back and sorted per row.
* ``"torch_cluster"`` — ``torch_cluster.radius_graph`` (kd-tree on CPU, brute force per scene
  on CUDA), with scenes sorted for it, periodic axes through ghost images, its
  ``max_num_neighbors`` truncation detected and retried with a doubled cap.

Both backends end with the same exact test on the same expression
(``Σ_d dx_d² < r²`` with ``dx = minimum_image(x_i - x_j)``, summed axis by axis), so the
pair sets agree bit for bit, also for points exactly at distance ``r`` or on cell borders.

:class:`NeighborList` adds a Verlet skin: it reuses the candidate list built with radius
``r + skin`` while no particle moved more than ``skin / 2``.

Inputs are treated as constants (the search is not differentiable; positions are detached).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Union

import torch

__all__ = [
    "BACKENDS",
    "radius_pairs",
    "minimum_image",
    "box_lengths",
    "periodic_wrap",
    "wrap_positions",
    "default_backend",
    "NeighborList",
]

BACKENDS = ("cell", "torch_cluster")

BoxLike = Union[Sequence[float], torch.Tensor, None]

# Candidates expanded at once by the cell backend (bounds its memory: ~10 int64/float
# tensors of this length live at a time).
_CHUNK = 1 << 21
# Grid refinements tried by the cell backend, finest first: (cells per r on the sweep axis,
# cells per r on the other axes); the first whose dense cell table is small enough is used.
_GRID_LEVELS = {1: ((4, 1), (2, 1), (1, 1)), 2: ((3, 1), (2, 1), (1, 1)), 3: ((3, 1), (2, 1), (1, 1))}
# Initial max_num_neighbors of the torch_cluster backend when none is given.
_TC_START_CAP = 64
# Dense cell table allowed up to this many cells per point (else coarser grid or searchsorted).
_TABLE_PER_POINT = 8


# --------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------
def _as_float_list(v, name: str, dim: int) -> list[float]:
    if isinstance(v, torch.Tensor):
        v = v.detach().reshape(-1).tolist()
    try:
        out = [float(a) for a in v]
    except TypeError as exc:
        raise ValueError(f"{name} must be a sequence of {dim} numbers, got {v!r}") from exc
    if len(out) != dim:
        raise ValueError(f"{name} must have length {dim} (one value per axis), got {len(out)}")
    if not all(math.isfinite(a) for a in out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def _check_geometry(dim: int, r: Optional[float], periodic, box_min: BoxLike, box_max: BoxLike):
    """Validate periodic/box arguments; return (periodic tuple, lo list|None, length list|None)."""
    if periodic is None:
        per = (False,) * dim
    else:
        if isinstance(periodic, torch.Tensor):
            periodic = periodic.reshape(-1).tolist()
        if isinstance(periodic, (bool, int)) or len(periodic) != dim:
            raise ValueError(f"periodic must be a sequence of {dim} bools (one per axis), got {periodic!r}")
        per = tuple(bool(p) for p in periodic)
    lo = hi = None
    if box_min is not None or box_max is not None:
        if box_min is None or box_max is None:
            raise ValueError("box_min and box_max must be given together")
        lo = _as_float_list(box_min, "box_min", dim)
        hi = _as_float_list(box_max, "box_max", dim)
        if any(b <= a for a, b in zip(lo, hi)):
            raise ValueError(f"box_max must exceed box_min on every axis, got {lo} and {hi}")
    if any(per):
        if lo is None:
            raise ValueError("periodic axes need box_min and box_max (the period is box_max - box_min)")
        length = [b - a for a, b in zip(lo, hi)]
        if r is not None:
            for d in range(dim):
                if per[d] and length[d] < 2.0 * r:
                    raise ValueError(
                        f"periodic axis {d} has box length {length[d]} < 2 r = {2.0 * r}: "
                        "the minimum image would be ambiguous")
        return per, lo, length
    return per, lo, None if lo is None else [b - a for a, b in zip(lo, hi)]


def _check_r(r) -> float:
    if isinstance(r, torch.Tensor):
        if r.numel() != 1:
            raise ValueError(f"r must be a scalar, got a tensor of shape {tuple(r.shape)}")
        r = r.item()
    try:
        r = float(r)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"r must be a positive number, got {r!r}") from exc
    if not (r > 0.0 and math.isfinite(r)):
        raise ValueError(f"r must be positive and finite, got {r}")
    return r


def _check_x_scene(x, scene):
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"x must be a torch.Tensor of shape (N, D), got {type(x).__name__}")
    if x.dim() != 2 or x.shape[1] not in (1, 2, 3):
        raise ValueError(f"x must have shape (N, D) with D in 1, 2, 3; got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"x must be a floating-point tensor, got {x.dtype}")
    if scene is not None:
        if not isinstance(scene, torch.Tensor):
            raise ValueError(f"scene must be a LongTensor of shape (N,), got {type(scene).__name__}")
        if scene.shape != (x.shape[0],):
            raise ValueError(f"scene must have shape ({x.shape[0]},) like x's first axis, got {tuple(scene.shape)}")
        if scene.dtype.is_floating_point or scene.dtype == torch.bool or scene.is_complex():
            raise ValueError(f"scene must hold integer scene ids, got {scene.dtype}")
        if scene.device != x.device:
            raise ValueError(f"scene is on {scene.device} but x is on {x.device}")
        scene = scene.to(torch.long)
    return x.detach(), scene


# --------------------------------------------------------------------------------------
# shared exact distance test
# --------------------------------------------------------------------------------------
def _wrap(d: torch.Tensor, length: float) -> torch.Tensor:
    """Minimum image of 1-D displacements on an axis of period ``length``."""
    return d - length * torch.round(d / length)


def minimum_image(dx: torch.Tensor, periodic=None, box_min: BoxLike = None,
                  box_max: BoxLike = None) -> torch.Tensor:
    """Wrap displacement vectors to their minimum image on periodic axes.

    ``dx_d ← dx_d − L_d · round(dx_d / L_d)`` with ``L_d = box_max_d − box_min_d`` on every
    axis where ``periodic[d]`` is true; other axes are returned unchanged.

    Args:
        dx: displacements ``x_i − x_j``, shape ``(..., D)`` (pair lists (E, D) or matrices (N, K, D)).
        periodic: sequence of D bools, or None (no periodic axis: ``dx`` is returned as is).
        box_min: domain minimum, length D (needed where any axis is periodic).
        box_max: domain maximum, length D.

    Returns:
        Wrapped displacements, same shape, dtype and device (a new tensor unless no axis is
        periodic).
    """
    if dx.dim() < 2:
        raise ValueError(f"dx must have shape (..., D), got {tuple(dx.shape)}")
    per, _, length = _check_geometry(dx.shape[-1], None, periodic, box_min, box_max)
    if not any(per):
        return dx
    cols = [(_wrap(dx[..., d], length[d]) if per[d] else dx[..., d]) for d in range(dx.shape[-1])]
    return torch.stack(cols, dim=-1)


def box_lengths(box_min, box_max) -> tuple:
    """Per-axis box lengths ``box_max − box_min`` as host floats (from sequences or tensors)."""
    lo = box_min.tolist() if isinstance(box_min, torch.Tensor) else list(box_min)
    hi = box_max.tolist() if isinstance(box_max, torch.Tensor) else list(box_max)
    return tuple(float(b - a) for a, b in zip(lo, hi))


def periodic_wrap(periodic, lengths):
    """``wrap(dx)``: :func:`minimum_image` on the ``periodic`` axes of a box with sides ``lengths``, or None
    when no axis is periodic. ``lengths`` are plain floats (:func:`box_lengths`), so a compiled phase that
    wraps holds no tensor constants; the one wrap of the solver's pair geometry and stability monitor."""
    if periodic is None or not any(periodic):
        return None
    origin = (0.0,) * len(lengths)

    def wrap(dx):
        return minimum_image(dx, periodic, origin, lengths)
    return wrap


def wrap_positions(x: torch.Tensor, periodic, box_min: torch.Tensor, box_max: torch.Tensor) -> torch.Tensor:
    """Positions wrapped into ``[box_min, box_max)`` on the periodic axes (others unchanged).

    Args:
        x: (N, D) positions.  periodic: D bools.  box_min, box_max: (D,) tensors on ``x``'s device.
    """
    L = box_max - box_min
    wrapped = box_min + torch.remainder(x - box_min, L)
    mask = torch.tensor(list(periodic), device=x.device)
    return torch.where(mask, wrapped, x)


def _sq_dist(x: torch.Tensor, i: torch.Tensor, j: torch.Tensor, per, length) -> torch.Tensor:
    """|minimum_image(x_i − x_j)|², summed axis by axis (the one exact test of this module)."""
    s = None
    for d in range(x.shape[1]):
        xd = x[:, d]
        dd = xd[i] - xd[j]
        if per[d]:
            dd = _wrap(dd, length[d])
        s = dd * dd if s is None else s + dd * dd
    return s


# --------------------------------------------------------------------------------------
# sorting pairs by (i, j)
# --------------------------------------------------------------------------------------
def _sort_pairs(i: torch.Tensor, j: torch.Tensor, n: int, grouped: bool, dedupe: bool = False,
                local: Optional[torch.Tensor] = None, deg: Optional[torch.Tensor] = None):
    """Sort ordered pairs by i then j.

    Args:
        i, j: (E,) int64 indices in [0, n).
        n: number of points.
        grouped: whether equal ``i`` are already contiguous (any group order). Then the rows are
            placed by a scatter and only sorted within rows (a batched sort of a padded
            (n, max degree) matrix), much cheaper than a global sort of E keys.
        dedupe: drop repeated (i, j).
        local: optional (E,) position of each pair inside its group (saves recomputing it).
        deg: optional (n,) number of pairs per i (saves a bincount).
    """
    e = i.numel()
    dev = i.device
    if e == 0:
        return i, j
    if deg is None:
        deg = torch.bincount(i, minlength=n)
    kmax = int(deg.max()) if grouped else 0
    if not grouped or n * kmax > 4 * e + 4096:
        key = i * n + j
        key = torch.unique(key) if dedupe else torch.sort(key).values
        i_out = torch.div(key, n, rounding_mode="floor")
        return i_out, key - i_out * n
    if local is None:
        # position inside the group: index minus the index where the group starts
        ar = torch.arange(e, device=dev)
        new = torch.ones(e, dtype=torch.bool, device=dev)
        new[1:] = i[1:] != i[:-1]
        local = ar - torch.cummax(torch.where(new, ar, torch.zeros_like(ar)), 0).values
    vdt = torch.int32 if n < 2 ** 31 - 1 else torch.long  # int32 sorts faster
    pad = torch.full((n * kmax,), n, dtype=vdt, device=dev)
    pad.index_copy_(0, i * kmax + local, j.to(vdt))
    pad = pad.view(n, kmax)
    rows = max(1, _CHUNK // kmax)  # sort in row blocks: bounded temporary memory
    for a in range(0, n, rows):
        pad[a:a + rows] = torch.sort(pad[a:a + rows], dim=1).values
    valid = pad < n
    if dedupe:
        valid[:, 1:] &= pad[:, 1:] != pad[:, :-1]
        deg = valid.sum(1)
    j_out = pad.masked_select(valid).to(torch.long)
    i_out = torch.repeat_interleave(torch.arange(n, device=dev), deg, output_size=j_out.numel())
    return i_out, j_out


# --------------------------------------------------------------------------------------
# cell backend
# --------------------------------------------------------------------------------------
def _cell_pairs(x, r, scene, per, box_lo, length):
    """The cell backend (module docstring): grid, sorted cells, the cell ranges of each point, candidates."""
    xd = x.to(torch.float64)
    xmin, xmax, n_scenes = _extent(xd, scene)
    grid = _choose_grid(_search_radius(r, x.dtype, xmin, xmax, length), x.shape[0], n_scenes, xmin, xmax, per,
                        box_lo, length)
    cells = _sort_into_cells(x, xd, scene, grid)
    starts, counts = _sweep_ranges(cells, grid, *_neighbour_rows(cells, grid))
    return _expand_and_filter(cells.xs, cells.perm, starts, counts, r, per, length)


def _extent(xd, scene):
    """(xmin, xmax, number of scenes) of float64 points, with one host sync for everything the grid needs;
    non-finite points and negative scene ids are errors."""
    dim = xd.shape[1]
    stats = [xd.amin(0), xd.amax(0), torch.isfinite(xd).all().to(torch.float64).reshape(1)]
    if scene is not None:
        stats += [scene.amin().to(torch.float64).reshape(1), scene.amax().to(torch.float64).reshape(1)]
    stats = torch.cat(stats).tolist()
    xmin, xmax, finite = stats[:dim], stats[dim:2 * dim], stats[2 * dim]
    if finite != 1.0:
        raise ValueError("x contains non-finite values (nan or inf)")
    n_scenes = 1
    if scene is not None:
        if stats[2 * dim + 1] < 0:
            raise ValueError("scene ids must be >= 0")
        n_scenes = int(stats[2 * dim + 2]) + 1
    return xmin, xmax, n_scenes


def _search_radius(r, dtype, xmin, xmax, length) -> float:
    """Conservative search radius: covers every pair the exact test in ``dtype`` accepts."""
    eps = torch.finfo(dtype).eps
    scale = max(max(abs(a) for a in xmin + xmax), max(length) if length else 0.0)
    return r * (1.0 + 1e-5) + 16.0 * eps * scale


@dataclass
class _Grid:
    """The cell grid of one search. Per axis: origin ``lo``, cell size ``cs``, cell count ``nc``; the
    ``sweep`` axis (fine cells, contiguous in key order) and the ``others``; the search radius ``rs``;
    ``total`` keys (scenes × cells) in a dense cell table (``dense``) or a sparse (searchsorted) one."""

    lo: list
    cs: list
    nc: list
    sweep: int
    others: list
    rs: float
    total: int
    dense: bool
    per: tuple
    length: Optional[list]


def _choose_grid(rs, n, n_scenes, xmin, xmax, per, box_lo, length) -> _Grid:
    """The finest grid of :data:`_GRID_LEVELS` whose dense cell table stays small, else a sparse table."""
    dim = len(per)
    sweep = next((d for d in range(dim) if not per[d]), 0)
    others = [d for d in range(dim) if d != sweep]

    def grid(k_sweep, k_other):
        lo, cs, nc = [], [], []
        for d in range(dim):
            k = k_sweep if d == sweep else k_other
            if per[d]:
                m = max(1, int(math.floor(length[d] / (rs / k))))
                lo.append(box_lo[d]); cs.append(length[d] / m); nc.append(m)
            else:
                c = rs / k
                lo.append(xmin[d]); cs.append(c)
                nc.append(int(math.floor((xmax[d] - xmin[d]) / c)) + 1)
        return lo, cs, nc

    limit = max(_TABLE_PER_POINT * n, 1 << 16)
    for ks, ko in _GRID_LEVELS[dim]:
        lo, cs, nc = grid(ks, ko)
        total = n_scenes * math.prod(nc)
        if total <= limit:
            dense = True
            break
    else:
        dense = False
        f = 1.0
        while total >= 2 ** 60 and f < 1e30:  # huge sparse domain: cells larger than r are fine
            f *= 16.0
            lo, cs, nc = grid(1.0 / f, 1.0 / f)
            total = n_scenes * math.prod(nc)
        if total >= 2 ** 60:
            raise ValueError(f"too many scenes ({n_scenes}) for an int64 cell key")
    return _Grid(lo, cs, nc, sweep, others, rs, total, dense, per, length)


@dataclass
class _Cells:
    """Points sorted by cell key (key = scene · cells + linear cell, sweep axis fastest), in sorted order:
    ``u`` grid coordinates and ``c`` cell indices per axis, ``xs`` positions; ``perm`` sorted → original
    index; ``row_base`` the key of the first sweep cell of each point's row; ``stride`` per axis."""

    key_s: torch.Tensor
    perm: torch.Tensor
    u: list
    c: list
    xs: torch.Tensor
    stride: list
    row_base: torch.Tensor
    cstart: Optional[torch.Tensor]

    def lookup(self, grid: _Grid, klo, khi, ok):
        """[start, end) of the sorted points with key in [klo, khi]; empty where not ok."""
        if grid.dense:
            klo = klo.clamp(0, grid.total)
            st = self.cstart.index_select(0, klo.reshape(-1)).view(klo.shape)
            en = self.cstart.index_select(0, (khi + 1).clamp_(0, grid.total).reshape(-1)).view(klo.shape)
        else:
            st = torch.searchsorted(self.key_s, klo, right=False)
            en = torch.searchsorted(self.key_s, khi, right=True)
        return st, (en - st).clamp_(min=0).mul_(ok)


def _sort_into_cells(x, xd, scene, grid: _Grid) -> _Cells:
    """Cell coordinates (float64 grid math) and keys of the points, sorted by key."""
    dim, per, length = x.shape[1], grid.per, grid.length
    u, c = [], []
    for d in range(dim):
        ud = xd[:, d] - grid.lo[d]
        if per[d]:
            ud = torch.remainder(ud, length[d])
        u.append(ud)
        c.append(torch.floor(ud / grid.cs[d]).clamp_(0, grid.nc[d] - 1).to(torch.long))
    stride = [0] * dim
    s = 1
    for d in [grid.sweep] + grid.others:
        stride[d] = s
        s *= grid.nc[d]
    ncell = s
    key = c[grid.sweep].clone()
    for d in grid.others:
        key += c[d] * stride[d]
    if scene is not None:
        key += scene * ncell
    key_s, perm = torch.sort(key)  # order inside a cell does not matter: output is sorted
    # work in sorted order from here on (neighbours of a point are close in memory)
    u = [ud.index_select(0, perm) for ud in u]
    c = [cd.index_select(0, perm) for cd in c]
    xs = x.index_select(0, perm)
    row_base = key_s - c[grid.sweep]  # key of the first sweep cell of each point's row
    cstart = None
    if grid.dense:
        cstart = torch.zeros(grid.total + 1, dtype=torch.long, device=x.device)
        cstart[1:] = torch.cumsum(torch.bincount(key_s, minlength=grid.total), 0)
    return _Cells(key_s, perm, u, c, xs, stride, row_base, cstart)


def _neighbour_rows(cells: _Cells, grid: _Grid):
    """The neighbour rows (cells of the other axes) of every point, all at once as (n, R) tensors: squared
    gap from the point to the row's slab, whether the row exists (and is within the search radius), and
    the key of the row's sweep cell 0."""
    u, c, per, cs, nc = cells.u, cells.c, grid.per, grid.cs, grid.nc
    n, dev = cells.xs.shape[0], cells.xs.device
    gap2 = torch.zeros(n, 1, dtype=torch.float64, device=dev)
    ok = torch.ones(n, 1, dtype=torch.bool, device=dev)
    koff = torch.zeros(n, 1, dtype=torch.long, device=dev)
    for d in grid.others:
        kd = int(math.ceil(grid.rs / cs[d] - 1e-12))
        full = per[d] and 2 * kd + 1 > nc[d]  # every cell once, no pruning
        offs = torch.arange(0, nc[d]) if full else torch.arange(-kd, kd + 1)
        offs = offs.to(dev)
        cn = c[d][:, None] + offs                      # (n, L)
        if full:
            g2 = torch.zeros(cn.shape, dtype=torch.float64, device=dev)
        else:
            cnf = cn.to(torch.float64) * cs[d]
            ud = u[d][:, None]
            g = torch.where(offs > 0, cnf - ud, torch.where(offs < 0, ud - (cnf + cs[d]), 0.0))
            g2 = g.clamp_(min=0.0).square_()
        if per[d]:
            okd = torch.ones(cn.shape, dtype=torch.bool, device=dev)
            cn = torch.remainder(cn, nc[d])
        else:
            okd = (cn >= 0) & (cn < nc[d])
        kk = (cn - c[d][:, None]) * cells.stride[d]
        gap2 = (gap2[:, :, None] + g2[:, None, :]).reshape(n, -1)
        ok = (ok[:, :, None] & okd[:, None, :]).reshape(n, -1)
        koff = (koff[:, :, None] + kk[:, None, :]).reshape(n, -1)
    rs2 = grid.rs * grid.rs
    ok &= gap2 < rs2
    return gap2, ok, cells.row_base[:, None] + koff


def _sweep_ranges(cells: _Cells, grid: _Grid, gap2, ok, base):
    """(starts, counts), (n, R'): per point and neighbour row, the range of sorted points whose sweep cell
    covers [u − h, u + h], h the half-chord left after the gap to the row (per-point pruning)."""
    a = grid.sweep
    na, csa = grid.nc[a], grid.cs[a]
    rs2 = grid.rs * grid.rs
    usw = cells.u[a][:, None]
    if grid.per[a] and 2 * int(math.ceil(grid.rs / csa - 1e-12)) + 1 > na:
        return cells.lookup(grid, base, base + (na - 1), ok)
    h = (rs2 - gap2).clamp_(min=0.0).sqrt_()
    clo = torch.floor((usw - h) / csa).to(torch.long)
    chi = torch.floor((usw + h) / csa).to(torch.long)
    starts, counts = cells.lookup(grid, base + clo.clamp(min=0), base + chi.clamp(max=na - 1),
                                  ok & (clo <= na - 1) & (chi >= 0))
    if grid.per[a]:  # the part of [u - h, u + h] that wraps around the periodic sweep axis
        under = clo < 0
        wlo = torch.where(under, clo + na, torch.zeros_like(clo))
        whi = torch.where(under, torch.full_like(chi, na - 1), chi - na)
        st2, cnt2 = cells.lookup(grid, base + wlo, base + whi, ok & (under | (chi > na - 1)))
        starts = torch.cat([starts, st2], 1)
        counts = torch.cat([counts, cnt2], 1)
    return starts, counts


def _expand_and_filter(xs, perm, starts, counts, r, per, length):
    """Expand per-point ranges of sorted points to candidates, keep those closer than r.

    Args:
        xs: positions in sorted order (n, D).
        perm: sorted position -> original index (n,).
        starts, counts: (n, R) ranges [start, start + count) of sorted indices per point.
    """
    n, nr = starts.shape
    dev = xs.device
    cnt_all = counts.reshape(-1)
    cum = torch.cumsum(cnt_all, 0)
    cand_per_point = cum.view(n, nr)[:, -1].contiguous()  # inclusive, per point
    n_cand = int(cand_per_point[-1])
    # int32 arithmetic where it cannot overflow
    idt = torch.int32 if max(n_cand, n * nr) < 2 ** 31 - 1 else torch.long
    base_all = (starts.reshape(-1) - (cum - cnt_all)).to(idt)
    cnt_all = cnt_all.to(idt)
    # chunk boundaries at whole points, about _CHUNK candidates each
    bounds = [0]
    if n_cand > _CHUNK:
        targets = torch.arange(_CHUNK, n_cand, _CHUNK, device=dev)
        bounds += (torch.searchsorted(cand_per_point, targets) + 1).tolist()
    bounds.append(n)
    bounds = sorted(set(bounds))
    cum_host = [0] + cand_per_point[torch.tensor(bounds[1:], device=dev) - 1].tolist()
    cum_host = dict(zip(bounds, cum_host))
    cols = [xs[:, d].contiguous() for d in range(xs.shape[1])]
    r2 = r * r
    pieces_p, pieces_q = [], []
    for b0, b1 in zip(bounds[:-1], bounds[1:]):
        c0, c1 = cum_host[b0], cum_host[b1]
        tot = c1 - c0
        if tot == 0:
            continue
        seg = torch.repeat_interleave(torch.arange(b0 * nr, b1 * nr, device=dev, dtype=idt),
                                      cnt_all[b0 * nr:b1 * nr], output_size=tot)
        q = base_all.index_select(0, seg).add_(torch.arange(c0, c1, device=dev, dtype=idt))
        p = torch.div(seg, nr, rounding_mode="floor") if nr > 1 else seg
        d2 = None
        for d, col in enumerate(cols):
            dd = col.index_select(0, p) - col.index_select(0, q)
            if per[d]:
                dd = _wrap(dd, length[d])
            d2 = dd * dd if d2 is None else d2 + dd * dd
        keep = torch.nonzero((d2 < r2) & (p != q)).squeeze(1)
        pieces_p.append(p.index_select(0, keep)); pieces_q.append(q.index_select(0, keep))
    if not pieces_p:
        e = torch.empty(0, dtype=torch.long, device=dev)
        return e, e.clone()
    p = torch.cat(pieces_p)
    q = torch.cat(pieces_q)
    # pairs are grouped by p in ascending order: position inside the group from its degree
    deg = torch.bincount(p, minlength=n)
    local = torch.arange(p.numel(), device=dev) - (torch.cumsum(deg, 0) - deg).index_select(0, p)
    deg_orig = torch.empty_like(deg).index_copy_(0, perm, deg)
    return _sort_pairs(perm.index_select(0, p), perm.index_select(0, q), n, grouped=True,
                       local=local, deg=deg_orig)


# --------------------------------------------------------------------------------------
# torch_cluster backend
# --------------------------------------------------------------------------------------
def _tc_radius_graph(x, r, batch, cap):
    """radius_graph with its truncation detected: returns (target, source) and retries."""
    import torch_cluster

    while True:
        ei = torch_cluster.radius_graph(x, r, batch=batch, loop=False, max_num_neighbors=cap,
                                        num_workers=max(1, torch.get_num_threads()))
        tgt, src = ei[1], ei[0]   # flow source_to_target: row 0 = source j, row 1 = target i
        if tgt.numel() == 0 or int(torch.bincount(tgt, minlength=x.shape[0]).max()) < cap:
            return tgt, src
        cap *= 2


def _tc_pairs(x, r, scene, per, box_lo, length, max_num_neighbors):
    n, dim = x.shape
    dev = x.device
    if not bool(torch.isfinite(x).all()):
        raise ValueError("x contains non-finite values (nan or inf)")
    if scene is not None and int(scene.min()) < 0:
        raise ValueError("scene ids must be >= 0")
    cap = int(max_num_neighbors) if max_num_neighbors is not None else _TC_START_CAP
    if cap < 1:
        raise ValueError(f"max_num_neighbors must be >= 1, got {max_num_neighbors}")
    eps = torch.finfo(x.dtype).eps
    scale = float(x.abs().max()) + (max(length) if length else 0.0)
    rq = r * (1.0 + 1e-5) + 16.0 * eps * scale

    pts = x
    orig = torch.arange(n, device=dev)
    sc = scene
    if any(per):
        cols = []
        for d in range(dim):
            cols.append(torch.remainder(x[:, d] - box_lo[d], length[d]) + box_lo[d] if per[d] else x[:, d])
        pts = torch.stack(cols, 1)
        for d in range(dim):
            if not per[d]:
                continue
            ud = pts[:, d] - box_lo[d]
            low = ud < rq
            high = ud > length[d] - rq
            shift = torch.zeros(dim, dtype=x.dtype, device=dev)
            shift[d] = length[d]
            pts = torch.cat([pts, pts[low] + shift, pts[high] - shift])
            orig = torch.cat([orig, orig[low], orig[high]])
            if sc is not None:
                sc = torch.cat([sc, sc[low], sc[high]])
    # torch_cluster wants batch sorted
    order = None
    if sc is not None and sc.numel() > 1 and not bool((sc[1:] >= sc[:-1]).all()):
        sc, order = torch.sort(sc, stable=True)
        pts = pts[order]
    tgt, src = _tc_radius_graph(pts, rq, sc, cap)
    if order is not None:
        tgt, src = order[tgt], order[src]
    real = tgt < n  # only real targets: every pair appears once from each real end
    tgt, src = tgt[real], orig[src[real]]
    d2 = _sq_dist(x, tgt, src, per, length)
    keep = (d2 < r * r) & (tgt != src)
    tgt, src = tgt[keep], src[keep]
    # radius_graph emits edges grouped by target; check it (cheap) rather than assume it
    grouped = True
    if tgt.numel() > 1:
        n_groups = int((tgt[1:] != tgt[:-1]).sum()) + 1
        grouped = n_groups == int((torch.bincount(tgt, minlength=n) > 0).sum())
    return _sort_pairs(tgt, src, n, grouped=grouped, dedupe=any(per))


# --------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------
def _torch_cluster_available() -> bool:
    try:
        import torch_cluster  # noqa: F401
    except Exception:
        return False
    return True


def default_backend(device: Union[str, torch.device, None] = None) -> str:
    """The neighbour backend to use on ``device``.

    ``"cell"`` on CUDA (torch-cluster's CUDA radius search is brute force within each scene)
    and on CPU, where ``benchmarks/neighbors.py`` (2 shared cores, 100k particles, r = 2 s)
    measured it at 0.4-0.8x the time of the ``"torch_cluster"`` backend (which must also sort
    and filter) and, against a bare ``radius_graph`` call, 0.6x in 2D and 0.95-1.4x in 3D; it
    needs no compiled extension. Many small torch ops make it sensitive to OpenMP spin-waiting
    on an oversubscribed machine: use ``OMP_WAIT_POLICY=PASSIVE`` or one thread there.

    Args:
        device: a torch device or its name; None means CPU.

    Returns:
        ``"cell"`` or ``"torch_cluster"``.
    """
    return "cell"


def radius_pairs(x: torch.Tensor, r: float, scene: Optional[torch.Tensor] = None,
                 backend: str = "cell", *, periodic=None, box_min: BoxLike = None,
                 box_max: BoxLike = None, max_num_neighbors: Optional[int] = None):
    """All ordered pairs of particles closer than ``r`` within the same scene.

    Returns every ``(i, j)`` with ``|x_i − x_j| < r`` (strict; minimum image on periodic
    axes), ``i ≠ j`` and ``scene[i] == scene[j]``, both directions, sorted by ``i`` then
    ``j``. Both backends return identical tensors.

    Args:
        x: positions, shape ``(N, D)``, D in 1, 2, 3, float32 or float64, any device.
        r: cutoff radius (> 0).
        scene: scene id per particle, LongTensor ``(N,)`` of ids ≥ 0, in any order (ids need
            not be sorted or contiguous); None puts all particles in one scene.
        backend: ``"cell"`` (uniform grid, pure torch) or ``"torch_cluster"``.
        periodic: sequence of D bools; where true the axis is periodic with period
            ``box_max − box_min`` (must be ≥ 2 r). None: no periodic axis.
        box_min: domain minimum, length D (sequence or tensor). Required with periodic axes;
            positions on periodic axes may lie outside it (they are wrapped). Non-periodic
            axes take the grid extent from the positions, so particles outside the box are
            still found.
        box_max: domain maximum, length D.
        max_num_neighbors: ``"torch_cluster"`` only: the first per-particle cap tried
            (default 64). The result is never truncated: a cap that is reached is doubled and
            the query repeated. Ignored by ``"cell"``, which has no cap.

    Returns:
        ``(i, j)``: LongTensors of shape ``(E,)`` on ``x``'s device, sorted by ``i`` then
        ``j``. Use ``minimum_image(x[i] − x[j], ...)`` for the displacements ``x_ij``.

    Raises:
        ValueError: bad shapes or dtypes, ``r <= 0``, an unknown backend, periodic axes
            without a box or with a box shorter than ``2 r``, non-finite positions, negative
            scene ids.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown neighbour backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    r = _check_r(r)
    x, scene = _check_x_scene(x, scene)
    per, box_lo, length = _check_geometry(x.shape[1], r, periodic, box_min, box_max)
    if not any(per):
        length = None
    n = x.shape[0]
    if n < 2:
        e = torch.empty(0, dtype=torch.long, device=x.device)
        return e, e.clone()
    if backend == "cell":
        return _cell_pairs(x, r, scene, per, box_lo, length)
    if not _torch_cluster_available():
        raise ValueError("backend 'torch_cluster' needs the torch-cluster package (pip install torch-cluster)")
    return _tc_pairs(x, r, scene, per, box_lo, length, max_num_neighbors)


class NeighborList:
    """Verlet neighbour list: pairs within ``r``, reusing candidates built with ``r + skin``.

    The candidate list (all pairs closer than ``r + skin`` at build time) stays valid while no
    particle has moved more than ``skin / 2`` since the build; then :meth:`update` only
    filters it to ``|x_ij| < r`` with the current positions, which gives exactly the set
    :func:`radius_pairs` would return. It rebuilds when no list exists, when ``N`` or the
    scene ids changed, or when some particle moved more than ``skin / 2`` (one host sync per
    call for that check). ``skin = 0`` rebuilds on every call.

    Args:
        r: cutoff radius (> 0).
        skin: Verlet skin (≥ 0), in length units.
        backend: backend of the rebuilds (see :func:`radius_pairs`).
        periodic, box_min, box_max: as in :func:`radius_pairs`.

    Attributes:
        rebuilds: number of candidate-list builds so far.
    """

    def __init__(self, r: float, skin: float = 0.0, backend: str = "cell", periodic=None,
                 box_min: BoxLike = None, box_max: BoxLike = None):
        self.r = _check_r(r)
        try:
            self.skin = float(skin)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"skin must be a number >= 0, got {skin!r}") from exc
        if not (self.skin >= 0.0 and math.isfinite(self.skin)):
            raise ValueError(f"skin must be >= 0 and finite, got {skin}")
        if backend not in BACKENDS:
            raise ValueError(f"unknown neighbour backend {backend!r}; choose one of {', '.join(BACKENDS)}")
        self.backend = backend
        self.periodic, self.box_min, self.box_max = periodic, box_min, box_max
        self.rebuilds = 0
        self._x_ref = None
        self._scene = None
        self._cand = None

    def reset(self) -> None:
        """Forget the candidate list (the next :meth:`update` rebuilds)."""
        self._x_ref = self._scene = self._cand = None

    def update(self, x: torch.Tensor, scene: Optional[torch.Tensor] = None):
        """Pairs ``(i, j)`` with ``|x_i − x_j| < r`` for the current positions.

        Args:
            x: positions ``(N, D)``.
            scene: scene ids ``(N,)`` or None.

        Returns:
            ``(i, j)`` LongTensors ``(E,)``, sorted by ``i`` then ``j`` (as
            :func:`radius_pairs`).
        """
        x, scene = _check_x_scene(x, scene)
        ci, cj, _ = self.candidates(x, scene)
        if self.skin == 0.0:
            return ci, cj
        per, _, length = _check_geometry(x.shape[1], None, self.periodic, self.box_min, self.box_max)
        d2 = _sq_dist(x, ci, cj, per, length)
        keep = d2 < self.r * self.r
        return ci[keep], cj[keep]

    def candidates(self, x: torch.Tensor, scene: Optional[torch.Tensor] = None):
        """The candidate pairs (within ``r + skin`` at the last build), rebuilding when needed.

        Returns:
            ``(ci, cj, rebuilt)``: candidate LongTensors sorted by ``i`` then ``j`` and whether this
            call rebuilt them. With ``skin = 0`` they are exactly the pairs within ``r``. Callers
            that filter by distance themselves (the solver, which needs the displacements anyway)
            use this instead of :meth:`update`.
        """
        x, scene = _check_x_scene(x, scene)
        kw = dict(periodic=self.periodic, box_min=self.box_min, box_max=self.box_max)
        if self.skin == 0.0:
            self.rebuilds += 1
            ci, cj = radius_pairs(x, self.r, scene, self.backend, **kw)
            return ci, cj, True
        rebuilt = False
        if not self._valid(x, scene):
            self._cand = radius_pairs(x, self.r + self.skin, scene, self.backend, **kw)
            self._x_ref = x.clone()
            self._scene = None if scene is None else scene.clone()
            self.rebuilds += 1
            rebuilt = True
        return self._cand[0], self._cand[1], rebuilt

    def _valid(self, x, scene) -> bool:
        ref = self._x_ref
        if ref is None or ref.shape != x.shape or ref.device != x.device or ref.dtype != x.dtype:
            return False
        if (scene is None) != (self._scene is None):
            return False
        dx = minimum_image(x - ref, self.periodic, self.box_min, self.box_max)
        moved = (dx * dx).sum(1).max() > (0.5 * self.skin) ** 2
        if scene is not None:
            moved = moved | (scene != self._scene).any()
        return not bool(moved)
