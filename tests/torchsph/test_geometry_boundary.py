"""Unit tests of torchsph/geometry.py (sampling) and torchsph/boundary.py (volumes, kinematic motion).

Boundary volumes against physics.md §C (h = 2s, flat lattice walls):
* V_b = V0 gives φ = 1.0009 (2D) / 1.0000 (3D) at the first fluid row for any number of layers;
* Akinci ψ_b = 1/Σ_{b'} W_bb' gives V_b/V0 = 1.47 (2D) / 1.43 (3D) for one layer and 1.19 / 1.18 for
  2–3 layers (fluid-facing layer), over-estimating the wall φ by +7.5 % / +6.4 % (one layer) and
  +3.1 % / +2.6 % (2–3 layers).
Tolerances follow the digits physics.md gives (half a unit of the last digit).
"""
import math

import numpy as np
import pytest
import torch

from torchsph import geometry as geo
from torchsph.boundary import Motion, akinci_volumes
from torchsph.kernels import cubic_spline
from torchsph.neighbors import radius_pairs

from ..helpers import brute_pairs, lattice
from .scenes import boundary, make_sim

DT = torch.float64


# ------------------------------------------------------------------ geometry: lattices
def test_lattice_box_points_counts_and_anchor():
    s = 0.1
    for origin in ([0.0, 0.0], [0.013, -0.02]):
        pts = geo.lattice_box([0.0, 0.0], [0.8, 0.5], s, origin)
        # anchored at origin + (n + ½)s, every cell inside the box
        n = (pts - np.asarray(origin)) / s - 0.5
        np.testing.assert_allclose(n, np.round(n), atol=1e-9)
        assert (pts >= 0.5 * s - 1e-9 * s).all() and (pts[:, 0] <= 0.8 - 0.5 * s + 1e-9).all()
        assert (pts[:, 1] <= 0.5 - 0.5 * s + 1e-9).all()
    pts = geo.lattice_box([0.0, 0.0], [0.8, 0.5], s, [0.0, 0.0])
    assert len(pts) == 8 * 5
    assert len(geo.lattice_box([0, 0, 0], [0.3, 0.2, 0.4], s, [0, 0, 0])) == 3 * 2 * 4
    # nearest-neighbour spacing is s
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts))
    np.testing.assert_allclose(d.min(1), s, atol=1e-12)


@pytest.mark.parametrize("open_top", [True, False])
@pytest.mark.parametrize("layers", [1, 2, 3])
def test_container_walls_layers_and_gap(layers, open_top):
    s, nx, ny = 0.1, 6, 4
    lo, hi = np.zeros(2), np.array([nx * s, ny * s])
    w = geo.container_walls(lo, hi, s, layers, open_top)
    top = 0 if open_top else layers
    assert len(w) == (nx + 2 * layers) * (ny + layers + top) - nx * ny
    fl = geo.lattice_box(lo, hi, s, lo)
    inside = ((w > lo - 1e-9) & (w < hi + 1e-9)).all(1)
    assert not inside.any()
    # the first wall row is exactly one spacing from the first fluid row
    d = np.linalg.norm(w[:, None] - fl[None], axis=-1)
    np.testing.assert_allclose(d.min(), s, atol=1e-12)
    if open_top:
        assert w[:, 1].max() < hi[1]
    else:
        np.testing.assert_allclose(w[:, 1].max(), hi[1] + (layers - 0.5) * s, atol=1e-12)


def test_plate_rotated_lattice():
    s = 0.05
    c = np.array([1.0, 0.5])
    p = geo.plate(c, [1.0, 0.01], 30.0, s, 2)  # thinner than 2 layers: grown to 2 layers
    R = geo.rotation_matrix(math.radians(30.0), 2)
    local = (p - c) @ R  # back to plate coordinates
    assert len(p) == 20 * 2
    assert np.abs(local[:, 0]).max() <= 0.5 + 1e-12 and np.abs(local[:, 1]).max() <= s + 1e-12
    np.testing.assert_allclose(sorted(set(np.round(local[:, 1], 12))), [-0.5 * s, 0.5 * s], atol=1e-12)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p))
    np.testing.assert_allclose(d.min(1), s, atol=1e-12)


def test_rotation_matrix():
    R = geo.rotation_matrix(math.pi / 2, 2)
    np.testing.assert_allclose(R @ [1.0, 0.0], [0.0, 1.0], atol=1e-15)
    for axis in ((0, 0, 1), (1, 1, 0), (0.3, -0.2, 0.9)):
        Q = geo.rotation_matrix(0.7, 3, axis)
        np.testing.assert_allclose(Q @ Q.T, np.eye(3), atol=1e-14)
        assert abs(np.linalg.det(Q) - 1) < 1e-14
        k = np.asarray(axis, float) / np.linalg.norm(axis)
        np.testing.assert_allclose(Q @ k, k, atol=1e-14)  # the axis is fixed
    np.testing.assert_allclose(geo.rotation_matrix(0.7, 3)[:2, :2], geo.rotation_matrix(0.7, 2), atol=1e-15)


def test_sphere_fluid_and_shell():
    s, R = 0.05, 0.3
    c = np.array([0.51, 0.49])
    f = geo.sphere_fluid(c, R, s, [0.0, 0.0])
    box = geo.lattice_box(c - R - s, c + R + s, s, [0.0, 0.0])
    ref = box[np.linalg.norm(box - c, axis=1) <= R - 0.5 * s + 1e-9]
    assert len(f) == len(ref) > 0
    np.testing.assert_allclose(np.sort(f, axis=0), np.sort(ref, axis=0), atol=1e-12)
    sh = geo.sphere_shell(c, R, s, 2)
    d = np.linalg.norm(sh - c, axis=1)
    assert (d <= R + 1e-9).all() and (d > R - 2 * s).all()
    full = geo.sphere_shell(c, R, s, 2, solid=False)
    assert len(full) > len(sh) and np.linalg.norm(full - c, axis=1).min() < R - 2 * s


def test_polygon_fill_equals_box_and_polygon_wall():
    s = 0.05
    sq = [[0.0, 0.0], [0.4, 0.0], [0.4, 0.3], [0.0, 0.3]]
    a = geo.polygon_fill(sq, s, [0.0, 0.0])
    b = geo.lattice_box([0.0, 0.0], [0.4, 0.3], s, [0.0, 0.0])
    np.testing.assert_allclose(np.sort(a, axis=0), np.sort(b, axis=0), atol=1e-12)
    tri = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
    w = geo.polygon_wall(tri, s, 2)
    from matplotlib.path import Path

    assert Path(np.asarray(tri)).contains_points(w).all()
    assert (geo._seg_dist(w, np.asarray(tri)) < 2 * s).all()


def test_text_fill_inside_glyphs():
    pts = geo.text_fill("T", [0.0, 0.0], 0.5, 0.01, [0.0, 0.0])
    assert len(pts) > 100
    assert pts[:, 1].min() >= -1e-9 and pts[:, 1].max() <= 0.5 + 0.02
    # a "T": the top bar is wider than the stem
    top = pts[pts[:, 1] > 0.42]
    stem = pts[pts[:, 1] < 0.2]
    assert np.ptp(top[:, 0]) > 3 * np.ptp(stem[:, 0])


# ------------------------------------------------------------------ boundary volumes
AKINCI = {2: {1: (1.47, 0.075), 2: (1.19, 0.031), 3: (1.19, 0.031)},
          3: {1: (1.43, 0.064), 2: (1.18, 0.026), 3: (1.18, 0.026)}}
PHI_V0 = {2: 1.0009, 3: 1.0000}


def _flat_wall(dim, layers, s=0.1, n=10):
    """Wall layers at y = −(l + ½)s below a fluid half-space lattice y = (k + ½)s, k = 0..5."""
    xb = lattice([n] * (dim - 1) + [layers], s, dim)
    xb[:, -1] -= layers * s
    xf = lattice([n] * (dim - 1) + [6], s, dim)
    mid = lambda x: ((x[:, :-1] - 0.5 * n * s).abs() < 1.6 * s).all(1)  # noqa: E731  away from the lateral edges
    return xb, xf, mid


def _phi(xf, xb, Vb, dim, s):
    h = 2 * s
    ff = brute_pairs(xf, xf, h, dim)
    fb = brute_pairs(xf, xb, h, dim, same=False)
    V0 = s ** dim
    W0 = float(cubic_spline(torch.zeros((), dtype=DT), h, dim))
    phi = torch.full((xf.shape[0],), V0 * W0, dtype=DT).index_add_(0, ff.i, V0 * ff.W)
    Vb = Vb if isinstance(Vb, torch.Tensor) else torch.full((xb.shape[0],), Vb, dtype=DT)
    return phi.index_add_(0, fb.i, Vb[fb.j] * fb.W)


@pytest.mark.parametrize("layers", [1, 2, 3])
@pytest.mark.parametrize("dim", [2, 3])
def test_wall_volumes_flat_wall(dim, layers):
    s = 0.1
    V0 = s ** dim
    xb, xf, mid = _flat_wall(dim, layers, s, n=10 if dim == 2 else 8)
    body = torch.zeros(xb.shape[0], dtype=torch.long)
    psi = akinci_volumes(xb, body, 2 * s, dim, lambda x, r, g: radius_pairs(x, r, g))
    face = mid(xb) & (xb[:, -1] > -s)
    ratio, over = AKINCI[dim][layers]
    assert float((psi[face] / V0 - ratio).abs().max()) <= 0.005
    first = mid(xf) & (xf[:, -1] < s)
    phi_ak = _phi(xf, xb, psi, dim, s)[first]
    assert float((phi_ak - 1 - over).abs().max()) <= 5e-4, phi_ak
    phi_v0 = _phi(xf, xb, V0, dim, s)[first]
    assert float((phi_v0 - PHI_V0[dim]).abs().max()) <= 5e-5, phi_v0


def test_akinci_invariant_under_rigid_motion_and_per_body():
    s, dim = 0.1, 2
    pts = torch.tensor(geo.sphere_shell([0.0, 0.0], 0.5, s, 2), dtype=DT)
    one = torch.zeros(pts.shape[0], dtype=torch.long)
    pf = lambda x, r, g: radius_pairs(x, r, g)  # noqa: E731
    psi = akinci_volumes(pts, one, 2 * s, dim, pf)
    R = torch.tensor(geo.rotation_matrix(0.37, 2), dtype=DT)
    moved = pts @ R.T + torch.tensor([3.0, -1.0], dtype=DT)
    torch.testing.assert_close(akinci_volumes(moved, one, 2 * s, dim, pf), psi, rtol=1e-12, atol=0)
    # two overlapping bodies do not see each other
    both = torch.cat([pts, pts + 0.03])
    ids = torch.cat([one, one + 1])
    torch.testing.assert_close(akinci_volumes(both, ids, 2 * s, dim, pf), torch.cat([psi, psi]), rtol=1e-12, atol=0)


# ------------------------------------------------------------------ kinematic motion
def _fd_velocity(m, x0, t, eps=1e-6):
    xp, _ = m.evaluate(x0, t + eps)
    xm, _ = m.evaluate(x0, t - eps)
    return (xp - xm) / (2 * eps)


def test_translation_start_stop():
    x0 = torch.tensor([[0.0, 0.0], [1.0, 2.0]], dtype=DT)
    m = Motion(velocity=(0.5, -1.0), t_start=0.2, t_stop=1.0)
    u = torch.tensor([0.5, -1.0], dtype=DT)
    for t, tau, moving in ((0.0, 0.0, False), (0.1999, 0.0, False), (0.2, 0.0, True), (0.7, 0.5, True),
                           (1.0, 0.8, False), (3.0, 0.8, False)):
        x, v = m.evaluate(x0, t)
        torch.testing.assert_close(x, x0 + tau * u, rtol=0, atol=1e-15)
        torch.testing.assert_close(v, (u if moving else torch.zeros(2, dtype=DT)).expand_as(x0), rtol=0, atol=0)
    torch.testing.assert_close(_fd_velocity(m, x0, 0.5), u.expand_as(x0), rtol=0, atol=1e-9)


def test_rotation_2d_and_3d_analytic():
    x0 = torch.tensor([[1.0, 0.0], [0.0, 2.0], [1.5, 1.0]], dtype=DT)
    c = torch.tensor([0.5, 0.5], dtype=DT)
    om = 2.0
    m = Motion(center=(0.5, 0.5), omega=om, r_start=0.1, r_stop=2.0)
    t = 0.6
    th = om * (t - 0.1)
    Rm = torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=DT)
    x, v = m.evaluate(x0, t)
    torch.testing.assert_close(x, c + (x0 - c) @ Rm.T, rtol=0, atol=1e-14)
    rel = x - c
    torch.testing.assert_close(v, om * torch.stack([-rel[:, 1], rel[:, 0]], 1), rtol=0, atol=1e-14)
    torch.testing.assert_close(v, _fd_velocity(m, x0, t), rtol=0, atol=1e-8)
    # before start / after stop: at rest, angle frozen
    x, v = m.evaluate(x0, 0.05)
    torch.testing.assert_close(x, x0, rtol=0, atol=1e-15)
    assert float(v.abs().max()) == 0.0
    x, v = m.evaluate(x0, 5.0)
    x_stop, _ = m.evaluate(x0, 2.0 - 1e-12)
    torch.testing.assert_close(x, x_stop, rtol=0, atol=1e-10)
    assert float(v.abs().max()) == 0.0
    # 3D about an inclined axis: |x − c| preserved, the axis component unchanged, v = ω k × (x − c)
    x3 = torch.randn(5, 3, generator=torch.Generator().manual_seed(0), dtype=DT)
    c3 = torch.tensor([0.1, -0.2, 0.3], dtype=DT)
    k = torch.tensor([1.0, 1.0, 0.0], dtype=DT) / math.sqrt(2)
    m3 = Motion(center=tuple(c3.tolist()), omega=-1.5, axis=(1.0, 1.0, 0.0))
    x, v = m3.evaluate(x3, 0.8)
    torch.testing.assert_close((x - c3).norm(dim=1), (x3 - c3).norm(dim=1), rtol=1e-14, atol=0)
    torch.testing.assert_close((x - c3) @ k, (x3 - c3) @ k, rtol=0, atol=1e-14)
    torch.testing.assert_close(v, -1.5 * torch.cross(k.expand_as(x), x - c3, dim=1), rtol=0, atol=1e-14)
    torch.testing.assert_close(v, _fd_velocity(m3, x3, 0.8), rtol=0, atol=1e-8)


def test_translate_and_rotate_combined():
    """Rotation about the translated centre c + d(t); v = u + ω × (x − c − d)."""
    x0 = torch.tensor([[1.0, 0.0], [0.2, 0.7]], dtype=DT)
    m = Motion(velocity=(1.0, 0.5), center=(0.0, 0.0), omega=3.0)
    t = 0.4
    x, v = m.evaluate(x0, t)
    d = torch.tensor([1.0, 0.5], dtype=DT) * t
    th = 3.0 * t
    Rm = torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=DT)
    torch.testing.assert_close(x, d + x0 @ Rm.T, rtol=0, atol=1e-14)
    torch.testing.assert_close(v, _fd_velocity(m, x0, t), rtol=0, atol=1e-8)


def test_simulator_moves_boundaries_analytically():
    """Moving bodies in a running scene sit at the analytic x_b(t), v_b(t) after every step (never
    integrated), the static walls never move, and a rotating body keeps its Akinci volumes."""
    s = 0.02
    raw = {"dim": 2, "method": "dfsph_ev", "particle_radius": s / 2, "dt": 1e-3, "t_end": 1.0, "frame_dt": 0.1,
           "domain": {"min": [-0.2, -0.2], "max": [1.2, 1.0]},
           "boundaries": [{"shape": "box", "min": [0.0, 0.0], "max": [1.0, 0.6], "open_top": True},
                          {"shape": "polygon", "vertices": [[0.6, 0.3], [0.9, 0.3], [0.9, 0.34], [0.6, 0.34]],
                           "motion": {"rotate": {"center": [0.75, 0.32], "omega": 4.0, "start": 0.005, "stop": 0.02}}},
                          {"shape": "plate", "center": [0.3, 0.45], "size": [0.2, 0.04], "angle_deg": 10.0,
                           "motion": {"translate": {"velocity": [0.5, -0.25], "start": 0.0, "stop": 0.015}}}],
           "fluids": [{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.2]}]}
    sim = make_sim(raw)
    bd = boundary(sim)
    x0, vol0 = bd.x0.clone(), bd.volume.clone()
    body = bd.body.clone()
    assert set(bd.ptype[body == 0].tolist()) == {1} and set(bd.ptype[body > 0].tolist()) == {2}
    c = torch.tensor([0.75, 0.32], dtype=DT)
    u = torch.tensor([0.5, -0.25], dtype=DT)
    for n in range(1, 26):
        sim.step(1e-3)
        t = sim.state.t
        assert abs(t - n * 1e-3) < 1e-12
        torch.testing.assert_close(bd.x[body == 0], x0[body == 0], rtol=0, atol=0)
        th = 4.0 * (min(max(t - 0.005, 0.0), 0.015))
        Rm = torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=DT)
        xr = c + (x0[body == 1] - c) @ Rm.T
        torch.testing.assert_close(bd.x[body == 1], xr, rtol=0, atol=1e-12)
        spin = 4.0 if 0.005 <= t < 0.02 else 0.0
        vr = spin * torch.stack([-(xr - c)[:, 1], (xr - c)[:, 0]], 1)
        torch.testing.assert_close(bd.v[body == 1], vr, rtol=0, atol=1e-9)
        tau = min(t, 0.015)
        torch.testing.assert_close(bd.x[body == 2], x0[body == 2] + tau * u, rtol=0, atol=1e-12)
        vt = u if t < 0.015 else torch.zeros(2, dtype=DT)
        torch.testing.assert_close(bd.v[body == 2], vt.expand_as(bd.v[body == 2]), rtol=0, atol=1e-12)
    torch.testing.assert_close(bd.volume, vol0, rtol=0, atol=0)
    assert sim.status() == ["ok"]
