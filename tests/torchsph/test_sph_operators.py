"""Unit tests of the edge operators of torchsph/sph.py (physics.md §1.2) on polynomial fields and pair sums.

On an interior square/cubic lattice (h = 2s) every odd lattice moment vanishes and the second moments
are isotropic, which makes the difference-form operators exact up to quadratic fields:
* interpolate:  Σ_{j≠i} V0 f_j W_ij = f_i (φ − V0 W0) + ½ m2 ∇²f  (m2 = Σ V0 W r_x², a lattice constant);
* gradient_diff: Σ V0 (f_j − f_i) ⊗ ∇W_ij = g ∇f                  (G = g I, physics.md U3);
* divergence_rel: Σ V0 (u_i − u_j)·∇W_ij = −g ∇·u;
* laplacian_morris: = (m_M/2) ∇²f with the lattice constant m_M = Morris(y²) = 1.9607 (2D), 1.9831 (3D);
* divergence_symmetric: Σ V0 (σ_i + σ_j)·∇W_ij = g ∇·σ (the 2σ_i Σ∇W term vanishes on the lattice).
Round-off tolerance 1e-12 relative to the field's scale. On jittered periodic sets the pair sums are
checked for antisymmetry: Σ_i V0 (operator)_i = 0 for the symmetric divergence and both Laplacians, and
Σ_i x_i × V0 (Monaghan)_i = 0 (central pair forces; Morris does not conserve angular momentum).
"""
import math

import pytest
import torch

from torchsph.kernels import cubic_spline, cubic_spline_grad
from torchsph.sph import (divergence_rel, divergence_symmetric, gradient_diff, interpolate, laplacian_monaghan,
                          laplacian_morris, make_pairs, rowdot, scatter_sum)

from ..helpers import brute_pairs, lattice, make_wrap

DT = torch.float64
G_LAT = {2: 1.013099, 3: 1.020042}
MORRIS = {2: 1.9607, 3: 1.9831}


def _block(dim, n=None, s=0.1):
    """A lattice block, its pairs (no self pairs) and the interior mask (support fully inside)."""
    n = n or (9 if dim == 2 else 7)
    x = lattice([n] * dim, s, dim)
    p = brute_pairs(x, x, 2 * s, dim)
    inner = ((x > 2.4 * s) & (x < (n - 2.4) * s)).all(1)
    assert int(inner.sum()) > 0
    return x, p, inner, s


def _poly(x, seed):
    """A random quadratic scalar field f = c + b·x + xᵀQx, with ∇f and ∇²f."""
    g = torch.Generator().manual_seed(seed)
    D = x.shape[1]
    c = torch.randn((), generator=g, dtype=DT)
    b = torch.randn(D, generator=g, dtype=DT)
    Q = torch.randn(D, D, generator=g, dtype=DT)
    Q = 0.5 * (Q + Q.T)
    f = c + x @ b + torch.einsum("na,ab,nb->n", x, Q, x)
    grad = b + 2 * x @ Q
    lap = 2 * torch.diagonal(Q).sum()
    return f, grad, lap


@pytest.mark.parametrize("dim", [2, 3])
def test_interpolate_and_gradient_of_quadratic_fields(dim):
    x, p, inner, s = _block(dim)
    V0 = s ** dim
    h = 2 * s
    W0 = float(cubic_spline(torch.zeros((), dtype=DT), h, dim))
    phi = V0 * W0 + scatter_sum(V0 * p.W, p.i, p.n)
    # second moment of the kernel on the lattice (a constant of the interior)
    m2 = scatter_sum(V0 * p.W * p.x_ij[:, 0] ** 2, p.i, p.n)[inner]
    torch.testing.assert_close(m2, m2[0].expand_as(m2), rtol=1e-12, atol=0)
    f, grad, lap = _poly(x, 1)
    got = interpolate(p, f, V0)
    ref = f * (phi - V0 * W0) + 0.5 * m2[0] * lap
    scale = float(f.abs().max())
    assert float((got - ref)[inner].abs().max()) <= 1e-12 * scale
    # constant field: interpolation is the volume ratio without self
    torch.testing.assert_close(interpolate(p, torch.ones_like(f), V0), phi - V0 * W0, rtol=1e-14, atol=0)
    # gradient: exact ×g for quadratic fields; exactly 0 for a constant field anywhere (difference form)
    L = gradient_diff(p, f.unsqueeze(1), f.unsqueeze(1), V0)[:, 0]
    assert float((L - G_LAT[dim] * grad)[inner].abs().max()) <= 1e-6 * float(grad.abs().max())
    G = -scatter_sum(V0 * p.x_ij.unsqueeze(2) * p.gradW.unsqueeze(1), p.i, p.n)[inner][0]
    assert float((L - grad @ G.T)[inner].abs().max()) <= 1e-12 * float(grad.abs().max())
    c = torch.full((x.shape[0], 1), 3.7, dtype=DT)
    assert float(gradient_diff(p, c, c, V0).abs().max()) == 0.0


@pytest.mark.parametrize("dim", [2, 3])
def test_divergence_rel_of_quadratic_velocity(dim):
    x, p, inner, s = _block(dim)
    V0 = s ** dim
    comps = [_poly(x, 10 + a) for a in range(dim)]
    u = torch.stack([c[0] for c in comps], 1)
    div = sum(c[1][:, a] for a, c in enumerate(comps))
    D = divergence_rel(p, u, u, V0)
    assert float((D + G_LAT[dim] * div)[inner].abs().max()) <= 1e-6 * float(div.abs().max())
    # uniform translation: no volume change anywhere, also on a jittered set
    xj = x + 0.2 * s * torch.rand(x.shape, generator=torch.Generator().manual_seed(2), dtype=DT)
    pj = brute_pairs(xj, xj, 2 * s, dim)
    U = torch.tensor([0.3, -1.1, 0.4][:dim], dtype=DT).expand_as(x)
    assert float(divergence_rel(pj, U, U, V0).abs().max()) <= 1e-13


@pytest.mark.parametrize("dim", [2, 3])
def test_morris_laplacian_of_quadratic_fields(dim):
    x, p, inner, s = _block(dim)
    V0 = s ** dim
    # lattice constant from the operator on y² (the physics.md U4 regression value, 2 × 0.980)
    y2 = (x[:, 1] ** 2).unsqueeze(1)
    mM = laplacian_morris(p, y2, y2, V0)[inner][0, 0]
    assert abs(float(mM) - MORRIS[dim]) <= 1e-3
    fields = [_poly(x, 20 + a) for a in range(3)]
    f = torch.stack([c[0] for c in fields], 1)
    lap = torch.stack([c[2] for c in fields])
    got = laplacian_morris(p, f, f, V0)
    ref = (float(mM) / 2.0) * lap.expand_as(f)
    assert float((got - ref)[inner].abs().max()) <= 1e-12 * float(f.abs().max()) / s ** 2
    # linear fields: exactly zero in the interior (odd moments vanish)
    lin = x @ torch.tensor([0.5, -2.0, 1.0][:dim], dtype=DT) + 4.0
    assert float(laplacian_morris(p, lin, lin, V0)[inner].abs().max()) <= 1e-12 * float(lin.abs().max()) / s ** 2


@pytest.mark.parametrize("dim", [2, 3])
def test_monaghan_laplacian_linear_zero_and_shear_regression(dim):
    x, p, inner, s = _block(dim)
    V0 = s ** dim
    A = torch.randn(dim, dim, generator=torch.Generator().manual_seed(3), dtype=DT)
    v = x @ A.T + 1.0
    assert float(laplacian_monaghan(p, v, v, V0, dim)[inner].abs().max()) <= 1e-12 * float(v.abs().max()) / s ** 2
    # v = (y², 0[, 0]): the regression value of physics.md U4 (Monaghan ≈ 35 % / 30 % low for shear)
    w = torch.zeros_like(x)
    w[:, 0] = x[:, 1] ** 2
    lap = laplacian_monaghan(p, w, w, V0, dim)[inner]
    ref = {2: 1.2981, 3: 1.3962}[dim]
    assert float((lap[:, 0] - ref).abs().max()) <= 1e-3
    assert float(lap[:, 1:].abs().max()) <= 1e-10


def _jittered_periodic(dim, n, s=0.05, seed=0):
    x = lattice([n] * dim, s, dim)
    x = x + 0.3 * s * (2 * torch.rand(x.shape, generator=torch.Generator().manual_seed(seed), dtype=DT) - 1)
    wrap = make_wrap([n * s] * dim, [True] * dim)
    return x, brute_pairs(x, x, 2 * s, dim, wrap), s


@pytest.mark.parametrize("dim", [2, 3])
def test_pair_sums_conserve_momentum(dim):
    x, p, s = _jittered_periodic(dim, 8 if dim == 2 else 5)
    V0 = s ** dim
    g = torch.Generator().manual_seed(4)
    N = x.shape[0]
    v = torch.randn(N, dim, generator=g, dtype=DT)
    sig = torch.randn(N, dim, dim, generator=g, dtype=DT)
    for name, out in (("morris", laplacian_morris(p, v, v, V0)), ("monaghan", laplacian_monaghan(p, v, v, V0, dim)),
                      ("symmetric div", divergence_symmetric(p, sig, sig, V0))):
        tot = (V0 * out).sum(0)
        assert float(tot.abs().max()) <= 1e-12 * float((V0 * out).abs().sum()), name
    # angular momentum: Monaghan is a central pair force, Morris is not (physics.md §1.2)
    # (periodic images: use the pair displacement, Σ_pairs x_ij × F_ij / 2 = Σ_i x_i × F_i)
    if dim == 2:
        def torque(op_edge):
            return float((p.x_ij[:, 0] * op_edge[:, 1] - p.x_ij[:, 1] * op_edge[:, 0]).sum())

        vx = rowdot(v[p.i] - v[p.j], p.x_ij)
        mon_edge = (2 * (dim + 2) * V0 * V0 * vx / (p.r ** 2 + 0.01 * p.h ** 2)).unsqueeze(1) * p.gradW
        mor_w = 2 * V0 * V0 * rowdot(p.x_ij, p.gradW) / (p.r ** 2 + 0.01 * p.h ** 2)
        mor_edge = mor_w.unsqueeze(1) * (v[p.i] - v[p.j])
        # the edge forms are the operators' own terms
        torch.testing.assert_close(scatter_sum(mon_edge, p.i, N), V0 * laplacian_monaghan(p, v, v, V0, dim),
                                   rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(scatter_sum(mor_edge, p.i, N), V0 * laplacian_morris(p, v, v, V0),
                                   rtol=1e-12, atol=1e-12)
        scale = float((p.r.unsqueeze(1) * mon_edge.abs()).sum())
        assert abs(torque(mon_edge)) <= 1e-12 * scale
        assert abs(torque(mor_edge)) > 1e-6 * float((p.r.unsqueeze(1) * mor_edge.abs()).sum())


@pytest.mark.parametrize("dim", [2, 3])
def test_symmetric_divergence_of_linear_stress(dim):
    x, p, inner, s = _block(dim)
    V0 = s ** dim
    g = torch.Generator().manual_seed(6)
    S0 = torch.randn(dim, dim, generator=g, dtype=DT)
    T = torch.randn(dim, dim, dim, generator=g, dtype=DT)  # σ_ab = S0_ab + T_abc x_c
    sig = S0 + torch.einsum("abc,nc->nab", T, x)
    div = torch.einsum("abb->a", T)
    out = divergence_symmetric(p, sig, sig, V0)
    assert float((out - G_LAT[dim] * div)[inner].abs().max()) <= 1e-6 * float(div.abs().max())


def test_make_pairs_geometry_cutoff_and_wrap():
    s, dim = 0.1, 2
    x = lattice([6, 6], s, dim)
    wrap = make_wrap([0.6, 0.6], [True, True])
    d = wrap(x[:, None] - x[None])
    i, j = ((d.norm(dim=-1) < 3 * s) & ~torch.eye(x.shape[0], dtype=torch.bool)).nonzero(as_tuple=True)
    p = make_pairs(i, j, x, x, x.shape[0], 2 * s, dim, wrap=wrap, cutoff=2 * s)
    assert bool((p.r < 2 * s).all()) and p.num_edges < i.numel()
    ref = brute_pairs(x, x, 2 * s, dim, wrap)
    assert p.num_edges == ref.num_edges
    torch.testing.assert_close(p.x_ij, wrap(x[p.i] - x[p.j]), rtol=0, atol=0)
    torch.testing.assert_close(p.W, cubic_spline(p.r, 2 * s, dim), rtol=1e-14, atol=0)
    torch.testing.assert_close(p.gradW, cubic_spline_grad(p.x_ij, p.r, 2 * s, dim), rtol=1e-13, atol=1e-13)
    # pairs at r = 2s that round-off lets in (0.1·k is inexact: r = 0.19999999999999996 < h) carry
    # W, ∇W ≈ 0 (of order round-off³, round-off²)
    edge = p.r > 2 * s * (1 - 1e-12)
    assert int(edge.sum()) > 0
    assert float(p.W[edge].abs().max()) <= 1e-20 * float(p.W.max())
    assert float(p.gradW[edge].abs().max()) <= 1e-20 * float(p.gradW.abs().max())
    # with an exactly representable spacing every particle of the periodic lattice has 8 neighbours
    x = lattice([6, 6], 0.125, dim)
    p = brute_pairs(x, x, 0.25, dim, make_wrap([0.75, 0.75], [True, True]))
    assert bool((torch.bincount(p.i, minlength=x.shape[0]) == 8).all())
    assert math.isclose(float(rowdot(torch.tensor([[1.0, 2.0]]), torch.tensor([[3.0, 4.0]]))), 11.0)
