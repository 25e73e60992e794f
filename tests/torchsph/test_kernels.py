"""Kernel and SPH operator tests, physics.md §D.1 (U1–U4)."""
import math

import numpy as np
import pytest
import torch

from torchsph.kernels import cubic_spline, cubic_spline_dw, cubic_spline_grad
from torchsph.scene import lattice_volume
from torchsph.sph import gradient_diff, interpolate, laplacian_monaghan, laplacian_morris, make_pairs

from ..measure import report

H = 1.0


def _radial_integral(fn, dim, n=200001):
    r = torch.linspace(0, H, n, dtype=torch.float64)
    area = {1: 2.0, 2: 2 * math.pi * r, 3: 4 * math.pi * r ** 2}[dim]
    y = fn(r) * area
    return torch.trapezoid(y, r).item()


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_u1_normalisation_and_moment(dim):
    n = _radial_integral(lambda r: cubic_spline(r, H, dim), dim)
    # ∫ x ⊗ ∇W dV = −I: per axis ∫ x_a ∂_a W dV = (1/d) ∫ r W'(r) dV
    m = _radial_integral(lambda r: r * cubic_spline_dw(r, H, dim), dim) / dim
    report("U1", dim=dim, norm_err=abs(n - 1.0), moment_err=abs(m + 1.0))
    assert abs(n - 1.0) < 1e-8
    assert abs(m + 1.0) < 1e-8


def test_u1_continuity_and_support():
    q = torch.tensor([0.5], dtype=torch.float64)
    for dim in (1, 2, 3):
        from torchsph.kernels import kernel_norm

        lam = kernel_norm(H, dim)
        eps = 1e-12
        assert abs(cubic_spline(q - eps, H, dim).item() / lam - 0.25) < 1e-9
        assert abs(cubic_spline(q + eps, H, dim).item() / lam - 0.25) < 1e-9
        assert abs(cubic_spline_dw(q - eps, H, dim).item() * H / lam + 1.5) < 1e-9
        assert abs(cubic_spline_dw(q + eps, H, dim).item() * H / lam + 1.5) < 1e-9
        one = torch.tensor([1.0, 1.5], dtype=torch.float64)
        assert cubic_spline(one, H, dim).abs().max().item() == 0.0
        assert cubic_spline_dw(one, H, dim).abs().max().item() == 0.0


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_u2_gradient_matches_finite_difference(dim):
    g = torch.Generator().manual_seed(dim)
    x = (torch.rand(200, dim, generator=g, dtype=torch.float64) * 2 - 1) * 0.95 * H / math.sqrt(dim)
    r = x.norm(dim=1)
    grad = cubic_spline_grad(x, r, H, dim)
    step = 1e-6 * H
    fd = torch.zeros_like(x)
    for a in range(dim):
        e = torch.zeros(dim, dtype=torch.float64)
        e[a] = step
        fd[:, a] = (cubic_spline((x + e).norm(dim=1), H, dim) - cubic_spline((x - e).norm(dim=1), H, dim)) / (2 * step)
    rel = (grad - fd).norm(dim=1) / fd.norm(dim=1).clamp_min(1e-12)
    report("U2", dim=dim, fd_rel_err_max=rel.max())
    assert rel.max().item() < 1e-6
    torch.testing.assert_close(cubic_spline_grad(-x, r, H, dim), -grad, rtol=0, atol=0)
    z = torch.zeros(1, dim, dtype=torch.float64)
    assert cubic_spline_grad(z, z.norm(dim=1), H, dim).abs().max().item() == 0.0


def _lattice(dim, s, n):
    ax = np.arange(-n, n + 1) * s
    mesh = np.meshgrid(*([ax] * dim), indexing="ij")
    return torch.from_numpy(np.stack([m.reshape(-1) for m in mesh], 1))


def _pairs_to_origin(x, h, dim):
    """Pairs (centre particle 0 = origin, every other lattice point) for interior sums."""
    c = int(torch.argmin(x.norm(dim=1)))
    j = torch.arange(x.shape[0])
    j = j[j != c]
    i = torch.zeros_like(j)
    return make_pairs(i, j, x[c:c + 1], x, 1, h, dim), c


@pytest.mark.parametrize("dim,phi_ref,self_ref,others_ref,g_ref,nb_ref", [
    (1, 1.000000, 0.666667, 0.333333, 1.000000, 3),
    (2, 1.000862, 0.454728, 0.546133, 1.013099, 9),
    (3, 0.999972, 0.318310, 0.681663, 1.020042, 27),
])
def test_u3_lattice_sums(dim, phi_ref, self_ref, others_ref, g_ref, nb_ref):
    s, h = 1.0, 2.0
    V0 = s ** dim
    x = _lattice(dim, s, 3)
    p, c = _pairs_to_origin(x, h, dim)
    W0 = cubic_spline(torch.zeros((), dtype=torch.float64), h, dim).item()
    others = (V0 * p.W).sum().item()
    assert abs(V0 * W0 - self_ref) < 1e-6
    assert abs(others - others_ref) < 1e-6
    assert abs(V0 * W0 + others - phi_ref) < 1e-6
    assert int((p.r < h).sum()) + 1 == nb_ref
    G = -(V0 * p.x_ij.unsqueeze(2) * p.gradW.unsqueeze(1)).sum(0)  # Σ V (x_j − x_i) ⊗ ∇W
    report("U3", dim=dim, max_dev_from_table=max(abs(V0 * W0 - self_ref), abs(others - others_ref),
                                                 abs(V0 * W0 + others - phi_ref),
                                                 float((G - g_ref * torch.eye(dim, dtype=torch.float64)).abs().max())))
    torch.testing.assert_close(G, g_ref * torch.eye(dim, dtype=torch.float64), rtol=0, atol=1e-6)
    # calibrated V0 makes the interior φ exactly 1 (physics.md §0)
    assert abs(lattice_volume(s, h, dim) * (W0 + p.W.sum().item()) - 1.0) < 1e-12


@pytest.mark.parametrize("dim", [2, 3])
def test_u4_interpolation_and_gradient_of_linear_fields(dim):
    s, h = 1.0, 2.0
    V0 = s ** dim
    x = _lattice(dim, s, 3)
    p, c = _pairs_to_origin(x, h, dim)
    g = torch.Generator().manual_seed(0)
    A = torch.randn(dim, dim, generator=g, dtype=torch.float64)
    b = torch.randn(dim, generator=g, dtype=torch.float64)
    f = x @ A.T + b
    W0 = cubic_spline(torch.zeros((), dtype=torch.float64), h, dim)
    phi = V0 * W0 + (V0 * p.W).sum()
    interp = interpolate(p, f, V0)[0] + V0 * W0 * f[c]
    torch.testing.assert_close(interp, f[c] * phi, rtol=0, atol=1e-12)
    L = gradient_diff(p, f[c:c + 1], f, V0)[0]
    gref = {2: 1.013099, 3: 1.020042}[dim]
    torch.testing.assert_close(L, A * gref, rtol=0, atol=1e-5 * A.abs().max().item())
    # exactly A·G with the lattice's own G
    G = -(V0 * p.x_ij.unsqueeze(2) * p.gradW.unsqueeze(1)).sum(0)
    report("U4", part="linear", dim=dim, interp_err=(interp - f[c] * phi).abs().max(), grad_err=(L - A @ G).abs().max())
    torch.testing.assert_close(L, A @ G, rtol=0, atol=1e-12)


@pytest.mark.parametrize("dim,morris_ref,monaghan_ref", [(2, 1.9607, 1.2981), (3, 1.9831, 1.3962)])
def test_u4_laplacians_of_quadratic_shear(dim, morris_ref, monaghan_ref):
    s, h = 1.0, 2.0
    V0 = s ** dim
    x = _lattice(dim, s, 3)
    p, c = _pairs_to_origin(x, h, dim)
    v = torch.zeros_like(x)
    v[:, 0] = x[:, 1] ** 2
    mo = laplacian_morris(p, v[c:c + 1], v, V0)[0, 0].item()
    mn = laplacian_monaghan(p, v[c:c + 1], v, V0, dim)[0, 0].item()
    report("U4", part="laplacian", dim=dim, morris=mo, monaghan=mn)
    assert abs(mo - morris_ref) < 1e-3
    assert abs(mn - monaghan_ref) < 1e-3
    assert abs(mo - 2.0) / 2.0 < 0.03


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_fused_kernel_matches_separate(dim):
    from torchsph.kernels import cubic_spline_and_grad

    g = torch.Generator().manual_seed(7)
    x = (torch.rand(500, dim, generator=g, dtype=torch.float64) * 2 - 1) * 1.5 * H  # inside and outside the support
    x[0] = 0.0
    r = x.norm(dim=1)
    W, gW = cubic_spline_and_grad(x, r, H, dim)
    torch.testing.assert_close(W, cubic_spline(r, H, dim), rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(gW, cubic_spline_grad(x, r, H, dim), rtol=1e-13, atol=1e-13)
