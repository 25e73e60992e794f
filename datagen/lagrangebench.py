"""LagrangeBench layout of a torchsph dataset: pure functions behind metadata ``version`` 2.

LagrangeBench 0.2.0 (``lagrangebench.data.H5Dataset``, ``case_setup.case_builder``, its
jax-md cell-list neighbour search and ``evaluate.metrics``) reads a dataset unmodified when

* every trajectory of every split has the same particle count (its default neighbour
  backend ``vmap``s over a batch of samples), and nothing but real particles sits within one
  connectivity radius of a real particle;
* ``bounds[:, 0] == 0`` and ``bounds`` is the container, with every real particle inside
  (its cell list covers ``[0, bounds[:, 1])``; its wall-distance features are measured from
  ``bounds``; with any periodic axis it wraps *every* axis with period ``bounds[:, 1]``);
* ``metadata.json`` has ``dx`` (its kinetic-energy metric weighs particles by ``dx**dim``);
* ``vel_*``/``acc_*`` are statistics of the displacements it computes itself, i.e. with the
  minimum image on periodic axes.

What version 2 changed against version 1 (also recorded in ``metadata.json`` under
``layout_changes``, and per trajectory in the group attrs ``coordinate_offset`` and
``num_padding``):

* **coordinates**: positions and ``bounds`` are in the *container frame*: scene coordinates
  minus ``coordinate_offset``, the lower corner of the container (see :func:`frame`), so
  ``bounds[:, 0] == 0``; scene position = stored position + ``coordinate_offset``.
  ``bounds`` per axis: periodic axis — the scene's domain (the period); otherwise the outer
  extent of the walls of the static ``box`` boundaries (``min − layers·2r``,
  ``max + layers·2r``), except the open top of an open box and axes without such a wall,
  where the domain is the only guaranteed bound (torchsph stops a scene whose particle
  leaves its domain). In a dataset with a periodic axis, the upper bound of every other axis
  is raised by ``2R`` (R: connectivity radius), because LagrangeBench then wraps that axis
  too and the walls at both ends must stay more than R apart across the wrap. (Its
  wall-distance feature is clipped at R: with two wall layers, fluid sits at least ~2.5
  spacings inside a walled bound, so the feature varies for wall particles and near the
  domain bound of open sides only — as on LagrangeBench's own datasets, whose bounds also
  enclose their three wall layers.)
* **padding**: every trajectory is padded to ``num_particles_max`` with trailing rows of
  ``particle_type`` −1 (velocity and α 0, fixed in time). Padding slot k of every trajectory
  sits at the same place (:func:`padding_positions`): layers of a square lattice of spacing
  ``2R`` beyond the upper bound of the last axis, the first layer ``2R`` beyond it, within
  ``[R, bounds[b, 1] − R]`` on the other axes. So a padding particle is at least 2R from
  every other padding particle and from every real particle, and outside every container.
  LagrangeBench treats type −1 as kinematic (no loss, ground truth in rollouts); its cell
  list drops them (their cell hash is past the last cell), so they get no edge at all.
  Padding needs room outside the box, so a dataset with a periodic axis must have one
  particle count for all trajectories (refused otherwise, with a one-line error).
* **emitters** (a scene with an inflow emitter, ``torchsph.emitter``; not a v1 → v2 change): LagrangeBench
  has one static ``particle_type`` per trajectory, so the rows of an emitter's slots that are ever placed
  are fluid (type 0) for the whole trajectory, and the slots never placed are dropped (they become
  padding). While a slot is not placed yet (``frame_particle_type`` −1 in that frame, kept as an extra
  dataset of the group, int8 (T, N)) its row is *parked* at a padding slot of its own (slots k, k + 1, …
  after the trajectory's k padding rows: 2R from everything, outside the container, so it gets no
  edge), at rest, with the α it is emitted with. Statistics (``vel``/``acc``/α) use only the frames in
  which a row is placed (:func:`placed_rows`); ``datagen validate`` checks the bounds and α on placed
  rows only. The callers pass padding positions for ``num_particles_max`` + the parked rows
  (:func:`padding_count`).
* **dx** = 2r, the initial particle spacing.
* **statistics**: ``vel = x[t+1] − x[t]`` with the minimum image on periodic axes (period
  ``bounds[:, 1]``); ``acc`` the difference of those; fluid particles of the train split.
* **connectivity radius**: ``default_connectivity_radius`` = 3 r = 1.5 spacings by default
  (it was 4 r = 2 spacings, which put the 2-spacing lattice neighbours of walls and initial
  blocks exactly on the cutoff). 1.5 spacings keeps the 8 (2D) / 18 (3D) nearest lattice
  neighbours with 6 % margin over √2 and leaves the next shell (√3 in 3D, 2 in 2D) out with
  at least 13 % margin; LagrangeBench's own datasets use 1.45. :func:`check_connectivity_factor`
  refuses factors within 1 % of a lattice distance.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import DatagenError

__all__ = ["LAYOUT_VERSION", "PAD_TYPE", "LAYOUT_CHANGES", "check_connectivity_factor", "frame",
           "padding_positions", "layout_metadata", "minimum_image", "real_count", "shift_positions",
           "frame_of_metadata", "placed_rows", "padding_count"]

LAYOUT_VERSION = 2
PAD_TYPE = -1
LAYOUT_CHANGES = {
    "2": {
        "coordinates": "positions and bounds in the container frame: stored = scene - coordinate_offset, "
                       "bounds[:, 0] = 0 (v1: scene coordinates, bounds = the scene's domain)",
        "bounds": "periodic axis: the domain; else the outer wall extent of the static box boundaries, the "
                  "domain on open sides; +2R on non-periodic axes of a dataset with a periodic axis",
        "padding": "trajectories padded to num_particles_max with trailing particle_type -1 rows at "
                   "the slots of padding.placement (v1: one count per trajectory, no padding)",
        "dx": "added: the particle spacing 2r",
        "statistics": "vel/acc from minimum-image displacements on periodic axes (v1: raw differences)",
        "default_connectivity_radius": "3 r by default (v1: 4 r, lattice neighbours on the cutoff)",
    }
}
_LATTICE_TOL = 0.01


def check_connectivity_factor(factor: float, dim: int) -> None:
    """Refuse a connectivity radius (in particle radii r) within 1 % of a lattice-neighbour distance.

    Lattice distances are sqrt(i² + j² [+ k²]) spacings of 2r; walls and initial blocks sit on
    that lattice, so a cutoff on one of them makes edges depend on rounding.
    """
    c = float(factor) / 2.0  # in spacings
    top = int(math.ceil((c * (1 + _LATTICE_TOL)) ** 2))
    for n in range(1, top + 1):
        if not _sum_of_squares(n, dim):
            continue
        d = math.sqrt(n)
        if abs(c - d) <= _LATTICE_TOL * d:
            raise DatagenError(
                f"connectivity_radius = {factor:g} r puts lattice neighbours ({d:.4g} spacings = {2 * d:.4g} r) "
                f"within 1 % of the cutoff; choose e.g. 3.0 (1.5 spacings; LagrangeBench uses about 2.9)")


def _sum_of_squares(n: int, dim: int) -> bool:
    """Whether n is a sum of ``dim`` squares of integers (zeros allowed)."""
    if dim == 0:
        return n == 0
    return any(_sum_of_squares(n - i * i, dim - 1) for i in range(math.isqrt(n) + 1))


def frame(scenes: list[dict], radius: float) -> dict:
    """The container frame of a set of resolved scene configs (all scenes a dataset may hold).

    Returns {"offset": (D,) scene coordinates of the frame origin, "bounds": [[0, L_a]] per
    axis, "periodic": [bool] per axis}. See the module docstring for the rule.
    """
    if not scenes:
        raise DatagenError("no scene to take the dataset bounds from")
    dim = int(scenes[0]["dim"])
    per = [any(bool(sc["periodic"][a]) for sc in scenes) for a in range(dim)]
    lo = np.full(dim, np.inf)
    hi = np.full(dim, -np.inf)
    for sc in scenes:
        s = 2.0 * float(sc["particle_radius"])
        dmin = np.asarray(sc["domain"]["min"], float)
        dmax = np.asarray(sc["domain"]["max"], float)
        boxes = [b for b in sc["boundaries"] if b["shape"] == "box" and not b.get("motion")]
        for a in range(dim):
            if per[a]:
                lo[a], hi[a] = min(lo[a], dmin[a]), max(hi[a], dmax[a])
                continue
            if not boxes:
                lo[a], hi[a] = min(lo[a], dmin[a]), max(hi[a], dmax[a])
                continue
            for b in boxes:
                t = int(b["layers"]) * s
                lo[a] = min(lo[a], float(b["min"][a]) - t)
                top_open = bool(b.get("open_top")) and a == 1
                hi[a] = max(hi[a], dmax[a] if top_open else float(b["max"][a]) + t)
    if any(per):
        for a in range(dim):
            if not per[a]:
                hi[a] += 2.0 * radius
    return {"offset": [float(x) for x in lo], "bounds": [[0.0, float(h - l)] for l, h in zip(lo, hi)],
            "periodic": per}


def frame_of_metadata(meta: dict) -> dict:
    """The frame recorded in a version-2 ``metadata.json`` (DatagenError for an older layout)."""
    if int(meta.get("version", 1)) < LAYOUT_VERSION or "coordinate_offset" not in meta:
        raise DatagenError(f"dataset {meta.get('name', '')!r} has layout version {meta.get('version', 1)} "
                           f"(no coordinate_offset); regenerate it with this datagen")
    return {"offset": [float(x) for x in meta["coordinate_offset"]],
            "bounds": [[float(a), float(b)] for a, b in meta["bounds"]],
            "periodic": [bool(p) for p in meta["periodic_boundary_conditions"]]}


def padding_positions(count: int, bounds, periodic, radius: float) -> np.ndarray:
    """Positions (count, D) of padding slots 0 … count−1 (the same slots for every trajectory).

    Layers of a lattice of spacing 2R beyond the upper bound of the last axis (first layer at
    ``bounds[-1, 1] + 2R``), each layer filling ``R + 2R·k < bounds[b, 1]`` on the other axes.
    """
    b = np.asarray(bounds, float)
    dim = b.shape[0]
    if count <= 0:
        return np.zeros((0, dim))
    if any(periodic):
        raise DatagenError("padding needs room outside the box, and LagrangeBench wraps every axis of a "
                           "dataset with a periodic axis: give all its trajectories one particle count")
    g = 2.0 * radius
    n_in = [max(1, int(math.floor((b[a, 1] - b[a, 0]) / g))) for a in range(dim - 1)]
    per_layer = int(np.prod(n_in)) if n_in else 1
    k = np.arange(count)
    layer, rest = k // per_layer, k % per_layer
    out = np.zeros((count, dim))
    out[:, dim - 1] = b[dim - 1, 1] + g * (layer + 1)
    for a in range(dim - 2, -1, -1):
        out[:, a] = b[a, 0] + radius + g * (rest % n_in[a])
        rest = rest // n_in[a]
    return out


def layout_metadata(fr: dict, radius: float, particle_radius: float) -> dict:
    """The metadata keys of layout version 2 (merged into the dataset's base metadata)."""
    dim = len(fr["bounds"])
    last = dim - 1
    return {
        "version": LAYOUT_VERSION,
        "bounds": fr["bounds"],
        "periodic_boundary_conditions": fr["periodic"],
        "coordinate_offset": fr["offset"],
        "dx": 2.0 * float(particle_radius),
        "padding": {
            "particle_type": PAD_TYPE,
            "placement": (f"trailing rows; slot k at the k-th point of a lattice of spacing 2R = {2 * radius:g} "
                          f"beyond bounds[{last}, 1] (first layer at bounds[{last}, 1] + 2R), "
                          f"from R inside bounds[b, 0] on the other axes; same slots in every trajectory"),
            "spacing": 2.0 * float(radius),
        },
        "layout_changes": LAYOUT_CHANGES,
    }


def minimum_image(d: np.ndarray, periodic, bounds) -> np.ndarray:
    """Displacements ``d (..., D)`` folded into [−L/2, L/2) on periodic axes (L = bounds extent)."""
    d = np.asarray(d, np.float64)
    if not any(periodic):
        return d
    b = np.asarray(bounds, float)
    L = b[:, 1] - b[:, 0]
    out = d.copy()
    for a, p in enumerate(periodic):
        if p:
            out[..., a] = d[..., a] - L[a] * np.floor(d[..., a] / L[a] + 0.5)
    return out


def real_count(particle_type) -> int:
    """Number of real (non-padding) particles: the leading rows; padding rows must be trailing."""
    pt = np.asarray(particle_type)
    pad = pt == PAD_TYPE
    n = int(pt.shape[0] - pad.sum())
    if pad[:n].any():
        raise DatagenError("padding rows (particle_type -1) are not all at the end of the trajectory")
    return n


def shift_positions(x: np.ndarray, shift) -> np.ndarray:
    """``x + shift`` in float64, stored as float32; an all-zero shift returns ``x`` bit for bit."""
    shift = np.asarray(shift, np.float64)
    if not shift.any():
        return np.asarray(x, np.float32)
    return (np.asarray(x, np.float64) + shift).astype(np.float32)


def placed_rows(group) -> np.ndarray | None:
    """(T, N) bool: which rows of a trajectory group are placed in each frame (its ``frame_particle_type`` is not
    −1), or None for a group without an emitter (every real row in every frame)."""
    if "frame_particle_type" not in group:
        return None
    return np.asarray(group["frame_particle_type"][()]) != PAD_TYPE


def padding_count(groups, num_particles: int) -> int:
    """How many padding positions the trajectories of ``groups`` need at most: their padding rows plus the rows
    parked while an emitter has not placed them (module docstring, emitters)."""
    need = 0
    for g in groups:
        placed = placed_rows(g)
        if placed is None:
            need = max(need, num_particles - real_count(g["particle_type"][()]))
            continue
        ever = placed.any(0)
        parked = int((~placed[:, ever]).any(0).sum())
        need = max(need, num_particles - int(ever.sum()) + parked)
    return need
