"""Bonding-effects network (eq. 32), physics.md §D.3 U20."""
import pytest
import torch

from torchsph.bonding import blocking_factor, drag_coefficient
from torchsph.sph import make_pairs

from ..measure import report

DT = torch.float64
SUM_NO_SELF = {1: 0.333333, 2: 0.546133, 3: 0.681663}  # Σ_{j≠i} V0 W_ij, lattice, h = 2s


def lattice(n, s, dim):
    g = torch.meshgrid(*[torch.arange(n, dtype=DT)] * dim, indexing="ij")
    return (torch.stack([a.reshape(-1) for a in g], -1) + 0.5) * s


def pairs(x, h, dim, self_pairs=False):
    d = x[:, None] - x[None]
    r = d.norm(dim=-1)
    m = r < h
    if not self_pairs:
        m &= ~torch.eye(x.shape[0], dtype=torch.bool)
    i, j = m.nonzero(as_tuple=True)
    return make_pairs(i, j, x, x, x.shape[0], h, dim)


def interior(x, n, s, margin=2):
    return ((x > (margin - 0.01) * s) & (x < (n - margin + 0.01) * s)).all(-1)


@pytest.mark.parametrize("dim,n", [(1, 9), (2, 8), (3, 6)])
def test_u20_literal_lattice_values(dim, n):
    s = 0.1
    x = lattice(n, s, dim)
    p = pairs(x, 2 * s, dim)
    V0 = s ** dim
    a2 = torch.ones(x.shape[0], dtype=DT)
    B = blocking_factor(p, a2, V0, normalise=False)
    inn = interior(x, n, s)
    assert torch.allclose(B[inn], torch.full_like(B[inn], SUM_NO_SELF[dim]), atol=1e-6)
    Cd = drag_coefficient(p, a2, V0, 0.3, normalise=False)
    report("U20", part="literal", dim=dim, max_dev=(B[inn] - SUM_NO_SELF[dim]).abs().max())
    assert torch.allclose(Cd[inn], 0.3 + 0.7 * torch.full_like(B[inn], SUM_NO_SELF[dim]), atol=1e-6)
    # normalised: exactly 1 everywhere, including the free surface (corners, edges)
    Cdn = drag_coefficient(p, a2, V0, 0.3)
    assert torch.all(Cdn == 1.0)


def test_u20_limits_and_uniform():
    dim, n, s = 2, 8, 0.1
    x = lattice(n, s, dim)
    p = pairs(x, 2 * s, dim)
    V0 = s * s
    N = x.shape[0]
    for c0 in (0.0, 0.3, 0.85, 1.0):
        assert torch.all(drag_coefficient(p, torch.zeros(N, dtype=DT), V0, c0) == c0)
        assert torch.all(drag_coefficient(p, torch.ones(N, dtype=DT), V0, c0) == 1.0)
        a = 0.37
        Cd = drag_coefficient(p, torch.full((N,), a, dtype=DT), V0, c0)
        assert torch.allclose(Cd, torch.full_like(Cd, c0 + (1 - c0) * a), atol=1e-12, rtol=0)


def test_u20_fig10_example():
    dim, n, s = 3, 6, 0.1
    x = lattice(n, s, dim)
    p = pairs(x, 2 * s, dim)
    a2 = torch.full((x.shape[0],), 0.7, dtype=DT)
    Cd = drag_coefficient(p, a2, s ** 3, 0.3)
    assert torch.allclose(Cd, torch.full_like(Cd, 0.79), atol=1e-12)
    Cl = drag_coefficient(p, a2, s ** 3, 0.3, normalise=False)
    inn = interior(x, n, s)
    report("U20", part="fig10", Cd_normalised_dev=(Cd - 0.79).abs().max(), Cd_literal=Cl[inn].mean())
    assert torch.allclose(Cl[inn], torch.full_like(Cl[inn], 0.634), atol=1e-3)


def test_u20_bounds_compressed_random():
    dim, n, s = 2, 8, 0.1
    x = lattice(n, s, dim) * 0.9  # 10 % compressed
    p = pairs(x, 2 * s, dim)
    gen = torch.Generator().manual_seed(0)
    a2 = torch.rand(x.shape[0], generator=gen, dtype=DT)
    a2[::7] = 1.0
    c0 = torch.rand(x.shape[0], generator=gen, dtype=DT)  # per-particle C_d0
    a2c = a2.clone()
    for norm in (True, False):
        Cd = drag_coefficient(p, a2, s * s, c0, normalise=norm)
        assert torch.all(Cd >= c0) and torch.all(Cd <= 1.0)
    assert torch.equal(a2, a2c)
    # the literal sum exceeds 1 under compression with pure polymer: the clamp catches it
    Bl = blocking_factor(p, torch.ones_like(a2), s * s, normalise=False)
    assert Bl.max() > 0.546133
    Bc = blocking_factor(pairs(lattice(n, s, dim) * 0.6, 2 * s, dim), torch.ones_like(a2), s * s,
                         normalise=False)
    assert Bc.max() > 1.0
    Cd = drag_coefficient(pairs(lattice(n, s, dim) * 0.6, 2 * s, dim), torch.ones_like(a2), s * s,
                          0.3, normalise=False)
    assert Cd.max() == 1.0


def test_self_pairs_ignored_isolated_and_constant():
    dim, n, s = 2, 6, 0.1
    x = lattice(n, s, dim)
    gen = torch.Generator().manual_seed(2)
    a2 = torch.rand(x.shape[0], generator=gen, dtype=DT)
    c_no = drag_coefficient(pairs(x, 2 * s, dim), a2, s * s, 0.4)
    c_self = drag_coefficient(pairs(x, 2 * s, dim, self_pairs=True), a2, s * s, 0.4)
    assert torch.allclose(c_no, c_self, atol=1e-15)
    # an isolated particle (no neighbours) gets C_d0
    xi = torch.cat([x, torch.tensor([[5.0, 5.0]], dtype=DT)])
    ai = torch.cat([a2, torch.tensor([1.0], dtype=DT)])
    c_iso = drag_coefficient(pairs(xi, 2 * s, dim), ai, s * s, 0.4)
    assert c_iso[-1] == 0.4
    # dynamic=False: constant C_d0 (IMM)
    c_const = drag_coefficient(pairs(x, 2 * s, dim), a2, s * s, 0.4, dynamic=False)
    assert torch.all(c_const == 0.4) and c_const.shape == a2.shape
