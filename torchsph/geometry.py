"""Particle sampling of shapes (fluid bodies and boundary bodies).

All lattices have spacing ``s = 2r`` and are anchored at a common ``origin`` (the domain's
minimum corner), points at ``origin + (n + ½) s``, so fluid blocks and lattice walls line up
and the first wall row sits exactly one spacing from the first fluid row (physics.md §C).
Functions return float64 numpy arrays of shape (P, D); conversion to tensors happens in
:mod:`torchsph.scene`.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["lattice_box", "container_walls", "plate", "sphere_fluid", "sphere_shell", "polygon_fill",
           "polygon_wall", "text_fill", "rotation_matrix"]

_TOL = 1e-9


def _grid_axis(lo: float, hi: float, s: float, origin: float) -> np.ndarray:
    """Lattice coordinates origin + (n + ½)s lying in [lo + s/2, hi − s/2] (with tolerance)."""
    n0 = math.ceil((lo - origin) / s - 0.5 - _TOL * 1e3)
    n1 = math.floor((hi - origin) / s - 0.5 + _TOL * 1e3)
    n = np.arange(n0, n1 + 1)
    c = origin + (n + 0.5) * s
    keep = (c >= lo + 0.5 * s - 1e-6 * s) & (c <= hi - 0.5 * s + 1e-6 * s)
    return c[keep]


def _grid(lo, hi, s, origin) -> np.ndarray:
    axes = [_grid_axis(lo[a], hi[a], s, origin[a]) for a in range(len(lo))]
    if any(len(ax) == 0 for ax in axes):
        return np.zeros((0, len(lo)))
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=-1)


def lattice_box(lo, hi, s: float, origin) -> np.ndarray:
    """Fluid block: lattice points whose cells lie inside the box [lo, hi]."""
    return _grid(np.asarray(lo, float), np.asarray(hi, float), s, np.asarray(origin, float))


def container_walls(lo, hi, s: float, layers: int, open_top: bool, up_axis: int = 1) -> np.ndarray:
    """Walls of a box container with the fluid inside [lo, hi]: ``layers`` lattice layers outside
    every face (the face at +``up_axis`` left open when ``open_top``), corners filled.

    The lattice is anchored at ``lo`` so the walls are aligned with the box faces.
    """
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    outer_lo = lo - layers * s
    outer_hi = hi + layers * s
    if open_top:
        outer_hi[up_axis] = hi[up_axis]
    pts = _grid(outer_lo, outer_hi, s, lo)
    inside = np.all((pts > lo - 1e-6 * s) & (pts < hi + 1e-6 * s), axis=1)
    return pts[~inside]


def rotation_matrix(angle_rad: float, dim: int, axis=None) -> np.ndarray:
    """Rotation by ``angle_rad`` (2D: counter-clockwise; 3D: about ``axis`` by Rodrigues)."""
    c, s_ = math.cos(angle_rad), math.sin(angle_rad)
    if dim == 2:
        return np.array([[c, -s_], [s_, c]])
    k = np.asarray(axis if axis is not None else (0.0, 0.0, 1.0), float)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s_ * K + (1 - c) * (K @ K)


def plate(center, size, angle_deg: float, s: float, layers: int, axis=None) -> np.ndarray:
    """Inclined plate: a lattice in plate coordinates (size[0] along, size[1] thick, [size[2] deep]),
    at least ``layers`` layers thick, rotated by ``angle_deg`` about ``center``."""
    center = np.asarray(center, float)
    size = np.asarray(size, float).copy()
    dim = len(center)
    size[1] = max(size[1], layers * s)
    nx = [max(1, int(round(size[a] / s))) for a in range(dim)]
    axes = [(np.arange(n) + 0.5) * s - 0.5 * n * s for n in nx]
    mesh = np.meshgrid(*axes, indexing="ij")
    local = np.stack([m.reshape(-1) for m in mesh], axis=-1)
    R = rotation_matrix(math.radians(angle_deg), dim, axis)
    return local @ R.T + center


def sphere_fluid(center, radius: float, s: float, origin) -> np.ndarray:
    """Fluid disc/ball: lattice points (anchored at ``origin``) inside the sphere."""
    center = np.asarray(center, float)
    pts = _grid(center - radius, center + radius, s, np.asarray(origin, float))
    return pts[np.linalg.norm(pts - center, axis=1) <= radius - 0.5 * s + 1e-9]


def sphere_shell(center, radius: float, s: float, layers: int, solid: bool = True) -> np.ndarray:
    """Boundary disc/ball: lattice points (anchored at the centre) in the outer ``layers`` shells,
    or filled when ``solid`` is false... (a solid obstacle needs only its shell)."""
    center = np.asarray(center, float)
    pts = _grid(center - radius, center + radius, s, center - radius)
    d = np.linalg.norm(pts - center, axis=1)
    keep = d <= radius + 1e-9
    if solid:
        keep &= d > radius - layers * s
    return pts[keep]


def _seg_dist(pts: np.ndarray, verts: np.ndarray) -> np.ndarray:
    a = verts
    b = np.roll(verts, -1, axis=0)
    ab = b - a
    t = ((pts[:, None, :] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300)[None]
    t = np.clip(t, 0.0, 1.0)
    proj = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(pts[:, None, :] - proj, axis=-1).min(axis=1)


def _inside_path(pts: np.ndarray, path) -> np.ndarray:
    return path.contains_points(pts)


def polygon_fill(vertices, s: float, origin) -> np.ndarray:
    """Lattice points (anchored at ``origin``) inside a 2D polygon."""
    from matplotlib.path import Path as MPath

    v = np.asarray(vertices, float)
    pts = _grid(v.min(0), v.max(0), s, np.asarray(origin, float))
    return pts[_inside_path(pts, MPath(v))] if len(pts) else pts


def polygon_wall(vertices, s: float, layers: int) -> np.ndarray:
    """Boundary polygon (solid body such as a fan blade): lattice points inside the polygon within
    ``layers``·s of its outline, anchored at the polygon's first vertex."""
    from matplotlib.path import Path as MPath

    v = np.asarray(vertices, float)
    pts = _grid(v.min(0) - s, v.max(0) + s, s, v[0])
    if not len(pts):
        return pts
    inside = _inside_path(pts, MPath(v))
    near = _seg_dist(pts, v) < layers * s
    out = pts[inside & near]
    if len(out) == 0:  # thinner than one spacing: sample the outline
        perim = []
        for a, b in zip(v, np.roll(v, -1, axis=0)):
            n = max(1, int(math.ceil(np.linalg.norm(b - a) / s)))
            perim.append(a[None] + (np.arange(n)[:, None] / n) * (b - a)[None])
        out = np.concatenate(perim)
    return out


def text_fill(text: str, origin, height: float, s: float, lattice_origin) -> np.ndarray:
    """Lattice points inside the glyph outlines of ``text`` (matplotlib's TextPath, DejaVu Sans),
    the text's baseline starting at ``origin`` and its cap height about ``height``."""
    from matplotlib.font_manager import FontProperties
    from matplotlib.textpath import TextPath

    tp = TextPath((0, 0), text, size=1.0, prop=FontProperties(family="DejaVu Sans", weight="bold"))
    verts = tp.vertices
    scale = height / max(verts[:, 1].max() - min(0.0, verts[:, 1].min()), 1e-9)
    from matplotlib.path import Path as MPath

    path = MPath(verts * scale + np.asarray(origin, float), tp.codes)
    ext = path.get_extents()
    pts = _grid(np.array([ext.x0, ext.y0]), np.array([ext.x1, ext.y1]), s, np.asarray(lattice_origin, float))
    if not len(pts):
        return pts
    # Each glyph is a compound path with holes; polygons() gives closed rings: even-odd rule.
    rings = path.to_polygons()
    count = np.zeros(len(pts), dtype=int)
    for ring in rings:
        count += MPath(ring).contains_points(pts)
    return pts[count % 2 == 1]
